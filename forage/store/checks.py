"""Checking a run: integrity of its files (corrupt) and agreement of its parts (incomplete).

A run is **corrupt** when a file fails one of the checks its writing makes possible (page
checksums, the SHA-256 of each file recorded in the ``runs`` row, the ``runs`` file's own SHA-256
in its footer, the run named in every file's metadata), **incomplete** when it is not finished or
its parts disagree (row counts, config hash), **complete** otherwise (``run_problems``); a run
written before the hashes were recorded is complete but **unchecked**, and
forage.store.maintenance's ``upgrade`` records them. ``run_status`` remembers, per process, the
runs found complete, and re-checks a run only when one of its files changed.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.parquet as pq

from .schema import HASH_COLUMNS, HASHED, META_KEY, SCHEMA_VERSION, SELF_HASH_KEY, STORED, TABLES, run_path
from .writing import _self_hash_problem


def _err(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:160] if text else ''}"


def _file_meta(md) -> dict:
    raw = (md.metadata or {}).get(META_KEY)
    try:
        meta = json.loads(raw) if raw else {}
    except ValueError:
        return {}
    return meta if isinstance(meta, dict) else {}


def _hash_config(config_json: str, n: int = 12) -> str:
    """forage.config.config_hash of a stored ``config`` JSON (the run_id it must be stored under)."""
    text = json.dumps(json.loads(config_json), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]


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


@dataclass
class _Checked:
    """What checking one run found."""

    corrupt: dict = field(default_factory=dict)    # table -> "<table> file <path>: <what failed>"
    problems: list = field(default_factory=list)   # why the run is not complete, its files being sound
    finished: bool = False                         # the runs file exists
    checked: bool = False                          # every file's SHA-256 is recorded
    sha256: dict = field(default_factory=dict)     # table -> SHA-256 of the bytes checked
    runs_table: Optional[pa.Table] = None

    def bad(self, table: str, path: Path, what: str) -> None:
        prev = self.corrupt.get(table)
        self.corrupt[table] = f"{prev}; {what}" if prev else f"{table} file {path}: {what}"

    def reasons(self) -> list[str]:
        return list(self.corrupt.values()) + self.problems

    @property
    def kind(self) -> str:
        """corrupt, missing (finished, then lost files), incomplete, unchecked or complete."""
        if self.corrupt:
            return "corrupt"
        if self.problems:
            lost = self.finished and any(p.endswith(" missing") for p in self.problems)
            return "missing" if lost else "incomplete"
        return "complete" if self.checked else "unchecked"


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
        return None, f"unreadable ({_err(e)})"


def _check(root, experiment: str, run_id: str, expect: Optional[str] = None, full: bool = False) -> _Checked:
    """Check one run's files: see ``run_problems``; ``full`` also decodes every page of every
    file and re-hashes the stored config (``verify``)."""
    expect = expect or run_id
    c = _Checked()
    path = run_path(root, "runs", experiment, run_id)
    data, why = _bytes(path)
    row = None
    if why:
        c.finished = True
        c.bad("runs", path, why)
    elif data is None:
        c.problems.append("no runs file (never finished)")
    else:
        c.finished = True
        row = _check_runs_file(c, path, data, experiment, run_id, expect, full)
    for t in HASHED:
        f = run_path(root, t, experiment, run_id)
        data, why = _bytes(f)
        if why:
            c.bad(t, f, why)
            continue
        if data is None:
            if row is not None:
                c.problems.append(f"{t} missing")
            continue
        c.sha256[t] = sha = hashlib.sha256(data).hexdigest()
        recorded = row.get(HASH_COLUMNS[t]) if row is not None else None
        if recorded is not None and sha != recorded:
            c.bad(t, f, f"SHA-256 {sha[:12]} differs from the one in the runs row ({recorded[:12]})")
        try:
            pf = _parquet(data)
        except Exception as e:  # truncated, not Parquet
            c.bad(t, f, f"footer unreadable ({_err(e)})")
            continue
        md = pf.metadata
        if row is not None and md.num_rows != row.get(f"rows_{t}"):
            c.problems.append(f"{t} has {md.num_rows} rows, runs says {row.get(f'rows_{t}')}")
        _check_identity(c, t, f, _file_meta(md), experiment, run_id, expect)
        if full:
            try:
                tbl = pf.read(use_threads=False)
            except Exception as e:
                c.bad(t, f, f"pages fail to decode ({_err(e)})")
                continue
            what = _schema_problem(t, tbl.schema)
            if what:
                c.bad(t, f, what)
    c.checked = row is not None and all(row.get(col) for col in HASH_COLUMNS.values())
    return c


def _check_identity(c: _Checked, table: str, path: Path, meta: dict, experiment: str, run_id: str, expect: str) -> None:
    """A file's metadata must name its own run (files of older stores name only the config hash)."""
    got = meta.get("config_hash", expect)
    if got != expect:
        c.bad(table, path, f"its metadata has config hash {got}, not {expect} (a file of another run)")
    for key, want in (("run_id", run_id), ("experiment", experiment), ("table", table)):
        if key in meta and meta[key] != want:
            c.bad(table, path, f"its metadata says {key} {meta[key]}, not {want} (a file of another run or table)")


def _check_runs_file(c: _Checked, path: Path, data: bytes, experiment: str, run_id: str, expect: str,
                     full: bool) -> Optional[dict]:
    """Check the runs file's bytes; its row if the file is sound, else None."""
    try:
        pf = _parquet(data)
    except Exception as e:  # truncated, not Parquet
        c.bad("runs", path, f"footer unreadable ({_err(e)})")
        return None
    md = pf.metadata
    recorded = (md.metadata or {}).get(SELF_HASH_KEY)
    if recorded is not None:
        what = _self_hash_problem(data, recorded)
        if what:
            c.bad("runs", path, what)
    elif any(col in md.schema.names for col in HASH_COLUMNS.values()):
        c.bad("runs", path, "no forage_sha256 entry in its footer")
    try:
        tbl = pf.read(use_threads=False)
    except Exception as e:
        c.bad("runs", path, f"pages fail to decode ({_err(e)})")
        return None
    what = _schema_problem("runs", tbl.schema)
    if what:
        c.bad("runs", path, what)
    _check_identity(c, "runs", path, _file_meta(md), experiment, run_id, expect)
    if "runs" in c.corrupt:
        return None  # its row, and the hashes in it, cannot be trusted
    if tbl.num_rows != 1:
        c.problems.append(f"runs file has {tbl.num_rows} rows, not 1")
        return None
    c.runs_table = tbl
    row = tbl.to_pylist()[0]
    if row.get("config_hash") != expect:
        c.problems.append(f"config hash {row.get('config_hash')} != {expect}")
    version = row.get("schema_version") or 0
    if version > SCHEMA_VERSION:
        c.problems.append(f"schema_version {version} is newer than this forage's ({SCHEMA_VERSION}): upgrade forage")
    if full:
        try:
            matches = _hash_config(row["config"]) == run_id
        except (KeyError, TypeError, ValueError):
            matches = False
        if not matches:
            c.problems.append("stored config does not hash to the run id")
    return row


def run_problems(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> list[str]:
    """Why a run is not complete; an empty list when it is.

    Complete: the ``runs`` file is sound (its footer's SHA-256 of its own bytes, its page
    checksums) with one row whose ``config_hash`` is ``config_hash`` (default: ``run_id``, which
    runs.execute makes the config hash) and whose schema_version this code can read, and every
    other table has a file whose bytes have the SHA-256 the row records, whose row count is the
    one the row records and whose metadata names this run. A run of an older store (no hashes
    recorded) is checked on everything else. ``verify`` also decodes every page and re-hashes the
    stored config. Damaged files are named as ``<table> file <path>: <what failed>``.
    """
    return _check(root, experiment, run_id, config_hash).reasons()


# (root, experiment, run_id) -> stat signature of the run's files when it was last found complete;
# an unchanged signature (inode, size, mtime of every file) means still complete.
_complete: dict = {}


def _signature(root, experiment: str, run_id: str):
    try:
        st = [os.stat(run_path(root, t, experiment, run_id)) for t in TABLES]
    except OSError:
        return None
    return tuple((s.st_ino, s.st_size, s.st_mtime_ns) for s in st)


def _cached(root, experiment: str, run_id: str) -> Optional[_Checked]:
    """_check with a cache of the runs found complete: None if the run is complete and unchanged
    since then (read re-checks only changed files)."""
    key = (str(Path(root).resolve()), experiment, run_id)
    sig = _signature(root, experiment, run_id)
    if sig is not None and _complete.get(key) == sig:
        return None
    c = _check(root, experiment, run_id)
    if c.reasons():
        _complete.pop(key, None)
        return c
    if sig is not None and sig == _signature(root, experiment, run_id):
        if len(_complete) > 100_000:
            _complete.clear()
        _complete[key] = sig
    return None


def run_status(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> str:
    """'complete', 'missing' (no file of the run), 'corrupt' (a file fails its checks) or
    'incomplete' (see ``run_problems``). A sound run of an older store is 'complete'."""
    if not any(run_path(root, t, experiment, run_id).exists() for t in TABLES):
        return "missing"
    c = _check(root, experiment, run_id, config_hash) if config_hash not in (None, run_id) else \
        _cached(root, experiment, run_id)
    if c is None or not c.reasons():
        return "complete"
    return "corrupt" if c.corrupt else "incomplete"
