"""Checking the store: batches, their files, and the runs they hold.

A batch's ``runs`` file is its manifest (forage.store.schema). A **copy** of a run is its row in
one runs file together with the data files that row names; a run written twice (two sweeps, a
rerun after a repair) has two copies, and readers take the first complete one in the order of
the runs files' paths, so a run reads once, the same way every time. A copy's files are those of
the tables its batch holds (``Batch.tables``: those its runs rows name a file of; a batch written
before the nest table holds the other four), so such a copy is complete without a nest file.

The status words, one set for ``Copy.kind``, ``Scan.status``, ``run_status``, ``status`` and
``verify`` (``STATUSES``; docs/reliability.md, "Status words"). A copy is **corrupt** when a file
fails one of the checks its writing makes possible (page checksums, the SHA-256 of each data file
recorded in the runs row, the runs file's own SHA-256 in its footer, the batch named in every
file's metadata), **lost** when it was finished and a file its row names is gone, **incomplete**
when its parts disagree (row counts, config hash), **complete** otherwise; a copy written before
the hashes were recorded is complete but **unchecked**, and forage.store.maintenance's
``upgrade`` records them. Data files that no runs file names are **leftovers** of a batch that
never finished (killed before its runs file): no run of theirs is visible, and the runs they
hold are **incomplete** (a batch that never finished) unless a copy says more. A run of which
the store holds nothing is **missing**. One rule for a writer still running: its leftovers are
not yet anything (its runs file may yet come), so they make no run incomplete, are not orphaned
and are not removed. A run's status is that of its best copy (``Scan.best``); ``run_status`` and
``status`` answer whether a run needs rerunning, so they fold **unchecked** into complete and
**lost** into incomplete (their public values: complete, corrupt, incomplete, missing).

Every file is checked once per process: a batch's runs file and each data file are remembered
with the signature (inode, size, mtime) they had when checked, and re-checked only when it changes.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .. import identity
from .schema import (FILE_COLUMNS, FIRST_TABLES, HASH_COLUMNS, HASHED, META_KEY, SCHEMA_VERSION, SELF_HASH_KEY, STORED,
                     batch_path, experiment_of, experiments, files)
from .writing import batch_alive, batch_writer, self_hash_problem

# The status words (the module docstring): of a copy (Copy.kind) and of a run (Scan.status).
COMPLETE, UNCHECKED, CORRUPT, LOST, INCOMPLETE, MISSING = "complete", "unchecked", "corrupt", "lost", "incomplete", "missing"
STATUSES = (COMPLETE, UNCHECKED, CORRUPT, LOST, INCOMPLETE, MISSING)
SOUND = (COMPLETE, UNCHECKED)


def error_text(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:160] if text else ''}"


def _file_meta(md) -> dict:
    raw = (md.metadata or {}).get(META_KEY)
    try:
        meta = json.loads(raw) if raw else {}
    except ValueError:
        return {}
    return meta if isinstance(meta, dict) else {}


def _schema_problem(table: str, schema: pa.Schema) -> Optional[str]:
    """What in a file's columns the table's schema does not allow (older files may lack columns)."""
    want = STORED[table]
    for fld in schema:
        i = want.get_field_index(fld.name)
        if i < 0:
            return f"column {fld.name!r} is not in the {table} schema"
        if not fld.type.equals(want.field(i).type):
            return f"column {fld.name} is {fld.type}, the {table} schema says {want.field(i).type}"
    return None


def _parquet(data: bytes) -> pq.ParquetFile:
    """The Parquet file in ``data`` (its footer parsed), read with page checksum verification."""
    return pq.ParquetFile(pa.BufferReader(data), page_checksum_verification=True)


def _bytes(path: Path):
    """(bytes, None), (None, None) for no file, or (None, why)."""
    try:
        return path.read_bytes(), None
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, f"unreadable ({error_text(e)})"


def _signature(path: Path):
    try:
        s = os.stat(path)
    except OSError:
        return None
    return s.st_ino, s.st_size, s.st_mtime_ns


def _identity(meta: dict, table: str, experiment: str, batch: str, run_ids: list) -> Optional[str]:
    """What in a file's metadata names another batch, run or table (None: its own)."""
    single = run_ids[0] if len(run_ids) == 1 else None
    got = meta.get("config_hash")
    if got is not None and got != single:  # the per-run layout: the file of one run
        return f"its metadata has config hash {got}, not {single} (a file of another run)"
    for key, want in (("batch", batch), ("run_id", single), ("experiment", experiment), ("table", table)):
        if key in meta and meta[key] != want:
            return f"its metadata says {key} {meta[key]}, not {want} (a file of another run, batch or table)"
    return None


# ---------------------------------------------------------------------------------------------
# A batch: its runs file.


@dataclass
class Batch:
    """A batch's runs file, checked: its rows if it is sound, else what failed."""

    path: Path
    experiment: str
    name: str
    table: Optional[pa.Table] = None             # the runs rows; None if the file is damaged
    corrupt: Optional[str] = None                # "runs file <path>: <what failed>"
    run_ids: list = field(default_factory=list)   # the runs it names (recovered from its files if damaged)
    layouts: dict = field(default_factory=dict)   # (root, table) -> table_files, computed once
    _rows: Optional[list] = None
    _row_checks: Optional[tuple] = None
    copies: dict = field(default_factory=dict)    # (root, tables) -> (data files' signatures, [Copy], all sound)
    _ids: Optional[frozenset] = None
    _tables: Optional[tuple] = None

    @property
    def tables(self) -> tuple:
        """The data tables the batch holds: those its runs rows name a file of; a batch whose rows
        name none (the per-run layout) holds FIRST_TABLES. Every table if its runs file is damaged."""
        if self._tables is None:
            t = self.table
            if t is None:
                return HASHED
            named = tuple(x for x in HASHED if FILE_COLUMNS[x] in t.schema.names
                          and t.column(FILE_COLUMNS[x]).null_count < t.num_rows)
            self._tables = named or FIRST_TABLES
        return self._tables

    @property
    def id_set(self) -> frozenset:
        if self._ids is None:
            self._ids = frozenset(self.run_ids)
        return self._ids

    @property
    def rows(self) -> list:
        """The runs rows as dicts (built at the first use: reads work on the columns)."""
        if self.table is None:
            return []
        if self._rows is None:
            self._rows = self.table.to_pylist()
        return self._rows

    def row_checks(self) -> tuple[list, list]:
        """Per row: the problems of the row itself (config hash, schema version), and whether it
        records every file's SHA-256; computed once, on the columns."""
        if self._row_checks is None:
            t, n = self.table, self.table.num_rows
            col = lambda c, typ: t.column(c) if c in t.schema.names else pa.nulls(n, typ)
            hashes, versions = col("config_hash", pa.string()), col("schema_version", pa.int64())
            problems = [[] for _ in range(n)]
            bad_hash = pc.fill_null(pc.not_equal(hashes, t.column("run_id")), True)
            for i in np.flatnonzero(bad_hash.to_numpy(zero_copy_only=False)):
                problems[i].append(f"config hash {hashes[i].as_py()} != {self.run_ids[i]}")
            newer = pc.fill_null(pc.greater(versions, SCHEMA_VERSION), False)
            for i in np.flatnonzero(newer.to_numpy(zero_copy_only=False)):
                problems[i].append(f"schema_version {versions[i].as_py()} is newer than this forage's "
                                   f"({SCHEMA_VERSION}): upgrade forage")
            recorded = np.ones(n, bool)
            for c in (HASH_COLUMNS[x] for x in self.tables):
                h = col(c, pa.string())
                recorded &= pc.fill_null(pc.greater(pc.utf8_length(h), 0), False).to_numpy(zero_copy_only=False)
            self._row_checks = (problems, recorded.tolist())
        return self._row_checks

    @property
    def per_run(self) -> bool:
        """A batch of the per-run layout: named by its one run's id."""
        return batch_writer(self.name) is None


def _load_batch(path: Path) -> Batch:
    exp, name = experiment_of(path), path.stem
    b = Batch(path, exp, name)
    data, why = _bytes(path)
    if data is None:
        b.corrupt = f"runs file {path}: {why or 'gone'}"
        return _recover_ids(b)
    what = []
    try:
        pf = _parquet(data)
        md = pf.metadata
        recorded = (md.metadata or {}).get(SELF_HASH_KEY)
        if recorded is not None:
            w = self_hash_problem(data, recorded)
            if w:
                what.append(w)
        elif any(col in md.schema.names for col in HASH_COLUMNS.values()):
            what.append("no forage_sha256 entry in its footer")
        tbl = pf.read(use_threads=False)
    except Exception as e:  # truncated, not Parquet, pages that fail to decode
        what.append(f"unreadable ({error_text(e)})")
        tbl = None
    if tbl is not None:
        w = _schema_problem("runs", tbl.schema)
        if w:
            what.append(w)
        ids = tbl.column("run_id").to_pylist() if "run_id" in tbl.schema.names else []
        w = _identity(_file_meta(md), "runs", exp, name, ids if b.per_run else [])
        if w:
            what.append(w)
        if b.per_run and ids != [name]:
            what.append(f"it holds run(s) {', '.join(map(str, ids[:3]))}, not {name}")
    if what:
        b.corrupt = f"runs file {path}: {'; '.join(what)}"
        return _recover_ids(b)
    b.table = tbl
    b.run_ids = tbl.column("run_id").to_pylist()
    return b


def _recover_ids(b: Batch) -> Batch:
    """The runs a damaged runs file named, as far as they can be known: the run id of a per-run
    batch, else the run ids in the batch's readable data files."""
    if b.per_run:
        b.run_ids = [b.name]
        return b
    root = b.path.parents[2]
    for t in HASHED:
        try:
            b.run_ids = sorted(set(pq.read_table(batch_path(root, t, b.experiment, b.name), columns=["run_id"])
                                   .column("run_id").to_pylist()))
            return b
        except Exception:
            continue
    return b


_batches: dict = {}   # str(path) -> (signature, Batch)


def batch(path: Path, full: bool = False) -> Batch:
    """The batch whose runs file is ``path``, checked once per process while the file is unchanged."""
    if full:
        return _load_batch(path)
    key, sig = str(path), _signature(path)
    hit = _batches.get(key)
    if hit is not None and sig is not None and hit[0] == sig:
        return hit[1]
    b = _load_batch(path)
    if sig is not None and sig == _signature(path):
        if len(_batches) > 200_000:
            _batches.clear()
        _batches[key] = (sig, b)
    return b


# ---------------------------------------------------------------------------------------------
# A data file, checked against the rows that name it.


@dataclass
class FileCheck:
    missing: bool = False
    corrupt: list = field(default_factory=list)    # what failed (the file is damaged)
    problems: list = field(default_factory=list)   # sound, but disagreeing with its rows
    sha256: Optional[str] = None


_data: dict = {}   # (str(path), signature, sha, rows, batch, runs) -> FileCheck


def _check_data(path: Path, table: str, experiment: str, name: str, sha: Optional[str], rows: int,
                run_ids: list, full: bool) -> FileCheck:
    data, why = _bytes(path)
    if why:
        return FileCheck(corrupt=[why])
    if data is None:
        return FileCheck(missing=True, problems=[f"{table} missing"])
    fc = FileCheck(sha256=hashlib.sha256(data).hexdigest())
    if sha is not None and fc.sha256 != sha:
        fc.corrupt.append(f"SHA-256 {fc.sha256[:12]} differs from the one in the runs row ({sha[:12]})")
    try:
        pf = _parquet(data)
    except Exception as e:  # truncated, not Parquet
        fc.corrupt.append(f"footer unreadable ({error_text(e)})")
        return fc
    md = pf.metadata
    w = _identity(_file_meta(md), table, experiment, name, run_ids)
    if w:
        fc.corrupt.append(w)
    if full:
        try:
            w = _schema_problem(table, pf.read(use_threads=False).schema)
        except Exception as e:
            w = f"pages fail to decode ({error_text(e)})"
        if w:
            fc.corrupt.append(w)
    if md.num_rows != rows:
        fc.problems.append(f"{table} has {md.num_rows} rows, runs says {rows}")
    return fc


def check_data(path: Path, table: str, experiment: str, name: str, sha: Optional[str], rows: int, run_ids: list,
               full: bool = False) -> FileCheck:
    """Check a data file against its batch's runs rows, once per process while it is unchanged."""
    if full:
        return _check_data(path, table, experiment, name, sha, rows, run_ids, True)
    sig = _signature(path)
    key = (str(path), sig, sha, rows, name, tuple(run_ids) if len(run_ids) == 1 else len(run_ids))
    hit = _data.get(key)
    if hit is not None:
        return hit
    c = _check_data(path, table, experiment, name, sha, rows, run_ids, False)
    if sig is not None and sig == _signature(path):
        if len(_data) > 200_000:
            _data.clear()
        _data[key] = c
    return c


# ---------------------------------------------------------------------------------------------
# Copies of runs.


@dataclass
class Copy:
    """One copy of a run: its row in a batch's runs file and the data files the row names."""

    experiment: str
    run_id: str
    batch: Batch
    index: int = -1                                 # of its row in its batch's runs table (-1: none)
    files: dict = field(default_factory=dict)       # table -> Path
    corrupt: dict = field(default_factory=dict)     # table -> "<table> file <path>: <what failed>"
    problems: list = field(default_factory=list)    # why the copy is not complete, its files being sound
    sha256: dict = field(default_factory=dict)      # table -> SHA-256 of the bytes checked
    checked: bool = False                           # every file's SHA-256 is recorded

    @property
    def row(self) -> Optional[dict]:
        """Its runs row as a dict (None when its runs file is damaged)."""
        return self.batch.rows[self.index] if self.index >= 0 else None

    def reasons(self) -> list[str]:
        return list(self.corrupt.values()) + self.problems

    @property
    def kind(self) -> str:
        """corrupt, lost (finished, then a file gone), incomplete, unchecked or complete."""
        if self.corrupt:
            return CORRUPT
        if self.problems:
            return LOST if any(p.endswith(" missing") for p in self.problems) else INCOMPLETE
        return COMPLETE if self.checked else UNCHECKED

    @property
    def sound(self) -> bool:
        return self.kind in SOUND


def file_of(root, b: Batch, row: dict, table: str) -> Path:
    """The data file of ``table`` a runs row names (per-run layout: the batch's own file)."""
    rel = row.get(FILE_COLUMNS[table])
    return Path(root) / rel if rel else batch_path(root, table, b.experiment, b.name)


@dataclass
class _Named:
    """A data file as the rows of its batch's runs file name it."""

    sha256: Optional[str]   # the one SHA-256 they record (None: none, or they disagree)
    shas: int               # how many different SHA-256s they record
    rows: int               # the rows they say it holds
    run_ids: list


def table_files(root, b: Batch, table: str) -> tuple[list, dict]:
    """(the file of ``table`` each row of ``b`` names, file -> _Named), computed once per batch, on
    the columns (a batch written by forage names one file per table)."""
    key = (str(root), table)
    hit = b.layouts.get(key)
    if hit is not None:
        return hit
    t, n = b.table, b.table.num_rows
    col = lambda c: t.column(c) if c in t.schema.names else pa.nulls(n, pa.string() if c != f"rows_{table}" else pa.int64())
    rels, shas, rows = col(FILE_COLUMNS[table]), col(HASH_COLUMNS[table]), col(f"rows_{table}")
    if len(pc.unique(rels)) == 1:
        rel = rels[0].as_py() if n else None
        f = Path(root) / rel if rel else batch_path(root, table, b.experiment, b.name)
        found = pc.unique(shas).to_pylist()
        total = pc.sum(pc.fill_null(rows, 0)).as_py() or 0
        per_row, out = [f] * n, {f: _Named(found[0] if len(found) == 1 else None, len(found), total, b.run_ids)}
    else:
        paths: dict = {}
        per_row, named = [], {}
        for rid, rel, sha, k in zip(b.run_ids, rels.to_pylist(), shas.to_pylist(), rows.to_pylist()):
            f = paths.get(rel)
            if f is None:
                f = paths[rel] = Path(root) / rel if rel else batch_path(root, table, b.experiment, b.name)
            per_row.append(f)
            got = named.setdefault(f, [set(), 0, []])
            got[0].add(sha)
            got[1] += int(k or 0)
            got[2].append(rid)
        out = {f: _Named(next(iter(sh)) if len(sh) == 1 else None, len(sh), k, ids) for f, (sh, k, ids) in named.items()}
    b.layouts[key] = (per_row, out)
    return per_row, out


def _copies(root, b: Batch, want: Optional[set], full: bool, tables: Iterable[str] = HASHED) -> tuple[list, bool]:
    """The copies of ``want`` (None: all) ``b`` holds, checked, and whether all are sound. Each file
    is checked once (for the batch, not for each run); the copies of a batch are built only when
    asked for (a ``_Lazy`` list: a read of a sound batch needs none). Without ``full``, the checks
    of a batch are kept with the signatures of its data files and reused while they are unchanged.
    Of ``tables``, those the batch holds are checked (a batch without a table is complete without it)."""
    tables = tuple(t for t in tables if t in b.tables)
    if full or b.table is None:
        checks = _file_checks(root, b, full, tables)
        cps = _build(root, b, want, full, tables, checks)
        return cps, all(c.sound for c in cps)
    sig = tuple(_signature(f) for t in tables for f in table_files(root, b, t)[1])
    key = (str(root), tables)
    hit = b.copies.get(key)
    if hit is None or hit[0] != sig or None in sig:
        checks = _file_checks(root, b, False, tables)
        problems, _ = b.row_checks()
        sound = not any(fc.corrupt or fc.problems for by in checks.values() for fc in by.values()) and not any(problems)
        hit = b.copies[key] = (sig, _Lazy(len(b.run_ids), lambda: _build(root, b, None, False, tables, checks)), sound)
    if want is None:
        return hit[1], hit[2]
    cps = [c for c in hit[1] if c.run_id in want]
    return cps, hit[2] or all(c.sound for c in cps)


class _Lazy:
    """A list built at its first use, whose length is known before."""

    def __init__(self, n: int, build):
        self._n, self._build, self._items = n, build, None

    def _list(self) -> list:
        if self._items is None:
            self._items = self._build()
        return self._items

    def __len__(self) -> int:
        return self._n

    def __iter__(self):
        return iter(self._list())

    def __getitem__(self, i):
        return self._list()[i]


def _file_checks(root, b: Batch, full: bool, tables: tuple) -> dict:
    """table -> file -> FileCheck, each data file of the batch checked once."""
    out: dict = {}
    if b.corrupt:
        return out
    for t in tables:
        _, named = table_files(root, b, t)
        out[t] = {}
        for f, n in named.items():
            fc = check_data(f, t, b.experiment, b.name, n.sha256, n.rows, n.run_ids, full)
            out[t][f] = FileCheck(problems=[f"the runs rows naming {f} record {n.shas} SHA-256s"]) if n.shas > 1 else fc
    return out


def _build(root, b: Batch, want: Optional[set], full: bool, tables: tuple, checks: dict) -> list[Copy]:
    if b.corrupt:
        return [Copy(b.experiment, rid, b, corrupt={"runs": b.corrupt}) for rid in b.run_ids
                if want is None or rid in want]
    out = [Copy(b.experiment, rid, b, index=i) for i, rid in enumerate(b.run_ids) if want is None or rid in want]
    for t in tables:
        per_row, _ = table_files(root, b, t)
        for c in out:
            f = c.files[t] = per_row[c.index]
            fc = checks[t][f]
            if fc.sha256:
                c.sha256[t] = fc.sha256
            if fc.corrupt:
                c.corrupt[t] = f"{t} file {f}: {'; '.join(fc.corrupt)}"
            if fc.problems:
                c.problems += fc.problems
    problems, recorded = b.row_checks()
    for c in out:
        if problems[c.index]:
            c.problems += problems[c.index]
        if full:
            _check_config(c)
        c.checked = recorded[c.index]
    return out


def _check_config(c: Copy) -> None:
    """``verify``: the stored config must hash to the run id."""
    try:
        matches = identity.run_id(json.loads(c.row["config"])) == c.run_id
    except (KeyError, TypeError, ValueError):
        matches = False
    if not matches:
        c.problems.append("stored config does not hash to the run id")


@dataclass
class Leftover:
    """A data file no runs file names: the rest of a batch that never finished."""

    path: Path
    table: str
    experiment: str
    alive: bool            # its writer may still be running (its runs file may yet come)
    run_ids: list          # the runs it holds (per-run layout: its name)


@dataclass
class Scan:
    """What the store holds: every copy of every run found, and the leftovers."""

    groups: list = field(default_factory=list)      # (Batch, its copies found, all of them sound), in runs-file order
    leftovers: list = field(default_factory=list)
    batches: list = field(default_factory=list)     # every Batch, in runs-file order
    _by_key: Optional[dict] = None

    @property
    def copies(self) -> dict:
        """(experiment, run_id) -> [Copy], in runs-file order (built at the first use)."""
        if self._by_key is None:
            self._by_key = {}
            for b, cps, _ in self.groups:
                for c in cps:
                    self._by_key.setdefault((b.experiment, c.run_id), []).append(c)
        return self._by_key

    def best(self, key) -> Optional[Copy]:
        """The copy readers take: the first sound one, else the first damaged, else the first."""
        cps = self.copies.get(key) or []
        for rank in (SOUND, (CORRUPT,), (LOST,), (INCOMPLETE,)):
            for c in cps:
                if c.kind in rank:
                    return c
        return None

    def status(self, key) -> str:
        """Whether a run needs rerunning: complete (unchecked too), corrupt, incomplete (lost
        files too; nothing but a dead writer's leftovers) or missing (nothing of the run, or
        only a live writer's leftovers)."""
        c = self.best(key)
        if c is None:
            return INCOMPLETE if any(key[1] in lo.run_ids and key[0] == lo.experiment and not lo.alive
                                     for lo in self.leftovers) else MISSING
        return COMPLETE if c.sound else (CORRUPT if c.kind == CORRUPT else INCOMPLETE)


def scan(root, experiment: Optional[Iterable[str]] = None, run_ids: Optional[Iterable[str]] = None,
         full: bool = False, tables: Iterable[str] = HASHED, leftovers: bool = True) -> Scan:
    """Every batch of the experiments (default all) and the copies of ``run_ids`` (default all)
    they hold, each file checked (``full``: every page decoded and every config re-hashed)."""
    root = Path(root)
    exps = experiments(root) if experiment is None else sorted(set(experiment))
    want = set(run_ids) if run_ids is not None else None
    out = Scan()
    for exp in exps:
        named: set = set()
        for f in files(root, "runs", exp):
            b = batch(f, full)
            out.batches.append(b)
            named |= {batch_path(root, t, exp, b.name) for t in HASHED}
            named |= {f for t in b.tables for f in table_files(root, b, t)[1]} if b.table is not None else set()
            cps, sound = _copies(root, b, want, full, tables)
            if cps:
                out.groups.append((b, cps, sound))
        if not leftovers:
            continue
        for t in HASHED:
            for f in files(root, t, exp):
                if f not in named:
                    ids = [f.stem] if batch_writer(f.stem) is None else _ids_in(f)
                    if want is None or want & set(ids):
                        out.leftovers.append(Leftover(f, t, exp, batch_alive(f), ids))
    return out


def _ids_in(f: Path) -> list:
    try:
        return sorted(set(pq.read_table(f, columns=["run_id"]).column("run_id").to_pylist()))
    except Exception:
        return []


def run_path(root, table: str, experiment: str, run_id: str) -> Path:
    """The file holding a run's rows of ``table``: the one its best copy's runs row names (for
    ``runs``, its batch's runs file); for a run the store does not hold, where a batch of its own
    in the per-run layout would put it."""
    c = scan(root, [experiment], [run_id]).best((experiment, run_id))
    if c is None:
        return batch_path(root, table, experiment, run_id)
    if table == "runs":
        return c.batch.path
    return c.files.get(table) or (file_of(root, c.batch, c.row, table) if c.row is not None
                                  else batch_path(root, table, experiment, c.batch.name))


def run_problems(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> list[str]:
    """Why a run is not complete; an empty list when it is.

    Complete: some runs file of the experiment is sound (its footer's SHA-256 of its own bytes, its
    page checksums, its metadata naming its batch) with a row for the run whose ``config_hash`` is
    ``config_hash`` (default: ``run_id``, which runs.execute makes the config hash) and whose
    schema_version this code can read, and every data file that row names has the SHA-256 the row
    records, the row count its rows record and metadata naming its batch. A run of an older store
    (no hashes recorded) is checked on everything else. ``verify`` also decodes every page and
    re-hashes the stored config. Damaged files are named as ``<table> file <path>: <what failed>``.
    """
    s = scan(root, [experiment], [run_id])
    key = (experiment, run_id)
    c = s.best(key)
    if c is not None and config_hash not in (None, run_id) and c.row is not None \
            and c.row.get("config_hash") != config_hash:
        return [f"config hash {c.row.get('config_hash')} != {config_hash}"]
    if c is None:
        dead = [lo for lo in s.leftovers if not lo.alive]
        if dead:
            return [f"no runs file (never finished): {dead[0].path}"]
        return ["its batch is still being written"] if s.leftovers else ["not in the store"]
    return c.reasons()


def run_status(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> str:
    """'complete', 'missing' (nothing of the run in the store, or only leftovers of a writer still
    running), 'corrupt' (a file of its best copy fails its checks) or 'incomplete' (see
    ``run_problems``; a lost file, or a batch that never finished): ``Scan.status``. A sound run of
    an older store is 'complete'."""
    got = scan(root, [experiment], [run_id]).status((experiment, run_id))
    if got == COMPLETE and config_hash not in (None, run_id):
        return COMPLETE if not run_problems(root, experiment, run_id, config_hash) else INCOMPLETE
    return got


def status(root, experiment: Optional[Iterable[str]] = None) -> dict:
    """(experiment, run_id) -> 'complete', 'corrupt' or 'incomplete' for every run the store holds
    any part of (leftovers of live writers left out): one scan of the manifest."""
    s = scan(root, [experiment] if isinstance(experiment, str) else experiment)
    out = {key: s.status(key) for key in s.copies}
    for lo in s.leftovers:
        for rid in lo.run_ids:
            if not lo.alive and (lo.experiment, rid) not in out:
                out[lo.experiment, rid] = INCOMPLETE
    return dict(sorted(out.items()))
