"""The results store: the only Parquet reader and writer of forage.

Layout under ``root``: five hive-partitioned datasets, one file per run per table::

    <root>/<table>/experiment=<name>/<run_id>.parquet     table in runs, robots, events,
                                                           trajectories, objects

``experiment`` lives in the folder names only (pyarrow refuses to merge a field that is both a
partition key and a file column), so ``pandas.read_parquet(f"{root}/robots")`` returns every run
with an ``experiment`` column, and DuckDB's ``read_parquet('<root>/robots/**/*.parquet',
hive_partitioning=true)`` reads the same rows.

Writes are atomic: each file goes to a dot-prefixed temporary name in its folder (readers skip
names starting with '.' or '_'), ``.<file>.<host>.<pid>.<random>.tmp``, is fsynced, then
``os.replace``d. ``write_run`` first removes the run's ``runs`` file, writes the other tables,
and writes ``runs`` last; it holds the expected row count of every other table. A temporary
file whose writer is gone (dead process on this host, or older than ``STALE_AFTER`` seconds) is
an orphan; ``clean_orphans`` removes it, and never the file of a writer still running, so two
sweeps can write into one store at once.

Integrity: every file is written with Parquet page checksums (CRC32 per page). The SHA-256 of
the bytes of each other table's file, computed while they are written, is kept in the run's
``runs`` row (``sha256_robots`` ...), and the ``runs`` file holds the SHA-256 of its own bytes
in its footer (key ``forage_sha256``, computed with those 64 hex digits set to '0'). Every file's
metadata names its run, experiment and table. A run is **corrupt** when a file fails one of
these checks, **incomplete** when it is not finished or its parts disagree (row counts, config
hash), **complete** otherwise (``run_problems``); a run written before the hashes were recorded
is complete but **unchecked**, and ``upgrade`` records them.

``read`` uses the explicit schema (a file written before a column existed reads it as nulls),
verifies page checksums and by default returns only complete runs, warning about the rest (or
raising with ``strict=True``), so one damaged file neither breaks a read of the whole dataset
nor slips into it. ``python -m forage.store verify <root>`` reports incomplete, missing, corrupt
and orphaned runs and exits 1 if there are any; ``verify --repair`` moves their files into
``<root>/_quarantine/``; ``upgrade`` records the hashes of an older store; ``clean`` removes
orphaned temporary files.
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

log = logging.getLogger(__name__)

# Bump when a column is added to STORED; readers fill the columns an older file lacks with nulls.
# 2: the sha256_* columns of runs.
SCHEMA_VERSION = 2
TABLES = ("runs", "robots", "events", "trajectories", "objects")
HASHED = TABLES[1:]  # the tables whose SHA-256 the runs row records
HASH_COLUMNS = {t: f"sha256_{t}" for t in HASHED}

_f, _i, _s, _b = pa.float64(), pa.int64(), pa.string(), pa.bool_()
SCHEMAS = {
    "runs": pa.schema([
        ("run_id", _s), ("algorithm", _s), ("seed", _i), ("config", _s), ("config_hash", _s),
        ("schema_version", _i), ("forage_version", _s), ("created_at", _s), ("wall_s", _f),
        ("n_steps", _i), ("dt", _f), ("delivered_1", _i), ("delivered_2", _i),
        ("n_robots", _i), ("rows_robots", _i), ("rows_events", _i), ("rows_trajectories", _i),
        ("rows_objects", _i), ("git_revision", _s), ("git_dirty", _b), ("versions", _s), ("command", _s),
    ]),
    "robots": pa.schema([
        ("run_id", _s), ("algorithm", _s), ("seed", _i), ("robot", _i),
        ("capability_1", _f), ("capability_2", _f), ("p1_initial", _f), ("p1_final", _f),
        ("pobj1_initial", _f), ("pobj1_final", _f), ("pobj2_initial", _f), ("pobj2_final", _f),
        ("trips", _i), ("successes", _i), ("failures", _i),
    ]),
    "events": pa.schema([
        ("run_id", _s), ("seed", _i), ("robot", _i), ("seq", _i), ("step", _i), ("t", _f),
        ("kind", _s), ("object_type", _i), ("object", _i), ("p1", _f), ("pobj1", _f), ("pobj2", _f),
        ("x", _f), ("y", _f),
    ]),
    "trajectories": pa.schema([
        ("run_id", _s), ("seed", _i), ("robot", _i), ("step", _i), ("t", _f), ("x", _f), ("y", _f),
        ("phase", _s), ("carrying", _i), ("p1", _f), ("pobj1", _f), ("pobj2", _f),
    ]),
    "objects": pa.schema([
        ("run_id", _s), ("seed", _i), ("object", _i), ("object_type", _i), ("step", _i), ("t", _f),
        ("x", _f), ("y", _f), ("kind", _s),
    ]),
}
# SCHEMAS holds the columns a caller of write_run supplies; write_run appends to the runs row the
# SHA-256 of each other table's file as written, so a stored runs file has STORED["runs"].
STORED = dict(SCHEMAS, runs=pa.schema(list(SCHEMAS["runs"]) + [pa.field(c, _s) for c in HASH_COLUMNS.values()]))
PARTITIONING = ds.partitioning(pa.schema([("experiment", pa.string())]), flavor="hive")
META_KEY = b"forage"
SELF_HASH_KEY = b"forage_sha256"
_ZEROS = b"0" * 64
# Provenance kept in the runs file only: the other files of a run are then a function of the
# config, the code and the libraries, so two sweeps writing one run write the same bytes and
# the hashes in whichever runs file lands last hold for whichever copy of a file survives.
_RUNS_ONLY = ("command",)
QUARANTINE = "_quarantine"
STALE_AFTER = 3600.0  # s: a temporary file this old has no live writer, wherever it was written
_HOST = socket.gethostname().replace(".", "-") or "host"
_FORMAT = ds.ParquetFileFormat(
    default_fragment_scan_options=ds.ParquetFragmentScanOptions(page_checksum_verification=True))


class StoreError(RuntimeError):
    """The store cannot be written or read; the message names the path and the cause."""


def run_path(root, table: str, experiment: str, run_id: str) -> Path:
    return Path(root) / table / f"experiment={experiment}" / f"{run_id}.parquet"


def _table(name: str, columns: dict, metadata: dict) -> pa.Table:
    schema = STORED[name]
    arrays = []
    for fld in schema:
        v = columns[fld.name]
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            arrays.append(pa.array(v, type=fld.type, from_pandas=True))  # NaN -> null
        else:
            arrays.append(pa.array(v, type=fld.type))
    return pa.Table.from_arrays(arrays, schema=schema.with_metadata(metadata))


# ---------------------------------------------------------------------------------------------
# Writing: atomic files, hashed as written, runs written last; temporaries of dead writers cleaned.


def _tmp_path(path: Path) -> Path:
    return path.parent / f".{path.name}.{_HOST}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_file(path: Path, write) -> None:
    """Call ``write(fh)`` on a temporary file next to ``path``, fsync it and rename it to ``path``.

    Raises:
        OSError: from the file system (the temporary file is removed first).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


class _HashingFile:
    """A file open for writing that hashes every byte written through it (the hash is of the
    bytes handed to the file system, not of the file read back)."""

    def __init__(self, fh):
        self._fh = fh
        self.sha256 = hashlib.sha256()

    def write(self, data) -> int:
        self.sha256.update(data)
        return self._fh.write(data)

    def flush(self) -> None:
        self._fh.flush()

    def fileno(self) -> int:
        return self._fh.fileno()

    @property
    def closed(self) -> bool:
        return self._fh.closed


def write_atomic(table: pa.Table, path: Path) -> str:
    """Write ``table`` to ``path``, with page checksums, so that a reader sees either nothing or
    the whole file. Returns the SHA-256 (hex) of the bytes written.

    Raises:
        OSError: from the file system (the temporary file is removed first).
    """
    digest = []

    def write(fh):
        sink = _HashingFile(fh)
        pq.write_table(table, sink, write_page_checksum=True)
        digest.append(sink.sha256.hexdigest())

    _write_file(path, write)
    return digest[0]


def _self_hash_at(data: bytes, value: bytes) -> Optional[int]:
    """Offset of ``value`` as the footer's ``forage_sha256`` value in ``data``, or None."""
    key = data.rfind(SELF_HASH_KEY)
    if key < 0:
        return None
    start = key + len(SELF_HASH_KEY)
    at = data.find(value, start, start + 8 + len(value))  # thrift: field header, length, value
    return at if at >= 0 else None


def _sealed(table: pa.Table) -> bytes:
    """The Parquet bytes of ``table`` (whose metadata has ``forage_sha256`` = 64 zeros) with the
    zeros in the footer replaced by the SHA-256 of those bytes. Same length, so nothing moves;
    the copy of the metadata inside the footer's Arrow schema keeps the zeros."""
    buf = io.BytesIO()
    pq.write_table(table, buf, write_page_checksum=True)
    data = buf.getvalue()
    at = _self_hash_at(data, _ZEROS)
    if at is None:
        raise StoreError("runs file: pyarrow did not write the forage_sha256 footer entry")
    return data[:at] + hashlib.sha256(data).hexdigest().encode() + data[at + len(_ZEROS):]


def _self_hash_problem(data: bytes, recorded: bytes) -> Optional[str]:
    """None if ``data`` hashes (with its footer's hash read as zeros) to ``recorded``."""
    at = _self_hash_at(data, recorded) if len(recorded) == len(_ZEROS) else None
    if at is None:
        return "its footer's forage_sha256 entry is damaged"
    actual = hashlib.sha256(data[:at] + _ZEROS + data[at + len(_ZEROS):]).hexdigest()
    if actual.encode() != recorded:
        return f"SHA-256 {actual[:12]} differs from the one in its footer ({recorded[:12].decode(errors='replace')})"
    return None


def _write_runs(table: pa.Table, path: Path) -> None:
    data = _sealed(table)
    _write_file(path, lambda fh: fh.write(data))


def check_writable(root) -> None:
    """Create ``root`` if needed and write, fsync and remove a probe file in it.

    Raises:
        StoreError: naming the root and the cause (not a directory, read-only, full, ...).
    """
    root = Path(root)
    probe = _tmp_path(root / "probe")
    try:
        root.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as fh:
            fh.write(b"forage")
            fh.flush()
            os.fsync(fh.fileno())
        probe.unlink()
    except OSError as e:
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass
        raise StoreError(f"store root {root} is not writable: {e.strerror or e} ({type(e).__name__})") from e


def _metadata(provenance: dict, table: str) -> dict:
    keep = {k: v for k, v in provenance.items() if table == "runs" or k not in _RUNS_ONLY}
    meta = {META_KEY: json.dumps(dict(keep, table=table), sort_keys=True).encode()}
    if table == "runs":
        meta[SELF_HASH_KEY] = _ZEROS
    return meta


def write_run(root, experiment: str, run_id: str, tables: dict, provenance: dict) -> None:
    """Write one run: remove its ``runs`` file, write every other table, then ``runs``.

    Every file gets page checksums and the run's identity in its metadata (``forage`` key:
    ``provenance`` with run_id, experiment, table, schema_version); the ``runs`` row gets the
    SHA-256 of each other file as written (``sha256_<table>``, whatever ``tables`` holds there)
    and the ``runs`` file the SHA-256 of its own bytes. On failure the files this call wrote are
    removed again, so the run is left absent or incomplete (never complete with a mix of old and
    new files).

    Args:
        tables: table name -> dict of columns (numpy arrays or lists), all five tables.
        provenance: JSON-able mapping stored in every file's metadata under ``forage``
            (``command`` in the runs file's only).
    Raises:
        StoreError: the file system refused a write; names the file and the cause.
    """
    prov = dict(provenance, schema_version=SCHEMA_VERSION, run_id=run_id, experiment=experiment)
    built = {name: _table(name, tables[name], _metadata(prov, name)) for name in HASHED}
    runs_columns = dict(tables["runs"], **{c: [None] for c in HASH_COLUMNS.values()})
    _table("runs", runs_columns, {})  # a bad runs row fails here, before anything is touched
    written: list[Path] = []
    path = run_path(root, "runs", experiment, run_id)
    try:
        path.unlink(missing_ok=True)  # the run is incomplete until its runs file is back
        for name in HASHED:
            path = run_path(root, name, experiment, run_id)
            runs_columns[HASH_COLUMNS[name]] = [write_atomic(built[name], path)]
            written.append(path)
        path = run_path(root, "runs", experiment, run_id)
        _write_runs(_table("runs", runs_columns, _metadata(prov, "runs")), path)
    except BaseException as e:
        for p in written:
            p.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise StoreError(f"cannot write {path}: {e.strerror or e} ({type(e).__name__})") from e
        raise


def _parse_tmp(p: Path):
    """(host, pid) of a temporary file's writer, or None for a name not made by _tmp_path."""
    parts = p.name[1:].rsplit(".", 4)
    if len(parts) != 5 or parts[4] != "tmp" or not parts[2].isdigit():
        return None
    return parts[1], int(parts[2])


def _writer_alive(p: Path, now: float) -> bool:
    try:
        age = now - p.stat().st_mtime
    except FileNotFoundError:
        return True  # gone meanwhile: renamed by its writer or removed by another cleaner
    who = _parse_tmp(p)
    if who is not None and who[0] == _HOST:
        if who[1] == os.getpid():
            return True
        try:
            os.kill(who[1], 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return age < STALE_AFTER


def temporaries(root) -> list[Path]:
    """Every temporary file in the store, including those of writers still running."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [p for t in TABLES for p in (root / t).glob("experiment=*/.*.tmp")]
    return sorted(found + list(root.glob(".probe.*.tmp")))


def orphans(root) -> list[Path]:
    """Temporary files left by interrupted writes (their writer is no longer running)."""
    now = time.time()
    return [p for p in temporaries(root) if not _writer_alive(p, now)]


def clean_orphans(root) -> list[Path]:
    """Remove the orphaned temporary files; return them."""
    found = orphans(root)
    for p in found:
        p.unlink(missing_ok=True)
    return found


# ---------------------------------------------------------------------------------------------
# Checking a run: integrity of its files (corrupt) and agreement of its parts (incomplete).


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


def _run_files(root, table: str) -> list[Path]:
    base = Path(root) / table
    return sorted(base.glob("experiment=*/*.parquet")) if base.is_dir() else []


def _key(f: Path) -> tuple[str, str]:
    return f.parent.name.split("=", 1)[1], f.stem


def _run_ids(root) -> list[tuple[str, str]]:
    return sorted({_key(f) for t in TABLES for f in _run_files(root, t)})


# ---------------------------------------------------------------------------------------------
# Reading.


def read(root, table: str, filters=None, columns: Optional[list] = None, complete_only: bool = True,
         strict: bool = False):
    """Read a table of the store as a pandas DataFrame with the explicit schema.

    Files written under an older, narrower schema read with the missing columns as nulls
    instead of silently dropping columns that newer files have. Page checksums are verified.

    Args:
        root: the store root.
        table: one of TABLES.
        filters: [(column, op, value)] with op in ==, =, !=, <, <=, >, >=, in, not in; all must
            hold (or a list of such lists, any of which must hold: pyarrow's DNF form). Filters
            on ``experiment`` and ``run_id`` also skip the other files unopened.
        columns: columns to return (default all, plus ``experiment``).
        complete_only: return only complete runs (``run_problems``); the runs left out are named
            in a warning. With False, every sound file is read (a file failing its own checks is
            left out and warned about).
        strict: raise instead of leaving anything out (a publication run).
    Raises:
        StoreError: a bad table, column or filter; with ``strict``, a run left out; a file that
            cannot be read for another reason. The message names the file.
    """
    if table not in SCHEMAS:
        raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    path = Path(root) / table
    schema = STORED[table].append(pa.field("experiment", pa.string()))
    dnf = _dnf(filters, schema.names)
    unknown = [c for c in columns or () if c not in schema.names]
    if unknown:
        raise StoreError(f"table {table} has no column {', '.join(map(repr, unknown))}; columns: {', '.join(schema.names)}")
    keep, left_out = [], []
    by_name = _by_name(dnf)
    for f in _run_files(root, table):
        if not _selected(_key(f), by_name):
            continue
        if complete_only:
            c = _cached(root, *_key(f))
            why = c.reasons() if c is not None else []
        else:
            why = [r for t, r in _check(root, *_key(f)).corrupt.items() if t == table]
        (left_out.append(f"{f} ({'; '.join(why)})") if why else keep.append(f))
    _leave_out(root, table, left_out, strict, complete_only)
    tbl = None
    while keep:
        dataset = ds.dataset([str(f) for f in keep], format=_FORMAT, schema=schema,
                             partitioning=PARTITIONING, partition_base_dir=str(path))
        try:
            # A file holds one run of one experiment (its name says which, its checks make sure), so
            # conditions on experiment and run_id alone were applied in choosing the files.
            rows = dnf if dnf and any(c not in ("experiment", "run_id") for conj in dnf for c, _, _ in conj) else None
            tbl = dataset.to_table(columns=columns, filter=pq.filters_to_expression(rows) if rows else None)
            break
        except (pa.ArrowException, OSError) as e:
            bad = {f: why for f in keep if (why := _undecodable(f))}
            if not bad:
                raise StoreError(f"cannot read {path}: {_err(e)}") from e
            _leave_out(root, table, [f"{f} ({table} file {f}: {why})" for f, why in bad.items()], strict, False)
            keep = [f for f in keep if f not in bad]
    if tbl is None:
        empty = schema.empty_table()
        return (empty if columns is None else empty.select(columns)).to_pandas()
    return tbl.to_pandas()


def _leave_out(root, table: str, left_out: list, strict: bool, complete_only: bool) -> None:
    if not left_out:
        return
    more = f" and {len(left_out) - 5} more" if len(left_out) > 5 else ""
    what = "incomplete, corrupt or unreadable" if complete_only else "corrupt or unreadable"
    if strict:
        raise StoreError(f"store {root}: {len(left_out)} {what} run(s) in {table} (strict read): "
                         f"{', '.join(left_out[:5])}{more}; check with: python -m forage.store verify {root}")
    log.warning("store %s: %d %s run(s) left out of %s: %s%s", root, len(left_out), what, table,
                ", ".join(left_out[:5]), more)


def _undecodable(f: Path) -> Optional[str]:
    try:
        pq.ParquetFile(f, page_checksum_verification=True).read(use_threads=False)
        return None
    except Exception as e:
        return f"pages fail to decode ({_err(e)})"


_FILTER_OPS = ("==", "=", "!=", "<", "<=", ">", ">=", "in", "not in")


def _dnf(filters, names: list[str]) -> Optional[list[list[tuple]]]:
    """``filters`` as checked conjunctions for ``pyarrow.parquet.filters_to_expression``.

    A scalar (or string) value of ``in`` / ``not in`` is taken as a one-element list.
    """
    if filters is None or len(filters) == 0:
        return None
    flat = isinstance(filters[0], (tuple, list)) and len(filters[0]) > 0 and isinstance(filters[0][0], str)
    out = []
    for conj in [filters] if flat else filters:
        if not isinstance(conj, (list, tuple)) or not conj:
            raise StoreError(f"filters {filters!r}: expected [(column, op, value), ...] or a list of such lists")
        checked = []
        for pred in conj:
            if not isinstance(pred, (list, tuple)) or len(pred) != 3:
                raise StoreError(f"filter {pred!r}: expected (column, op, value)")
            col, op, val = pred
            if op not in _FILTER_OPS:
                raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown operator; valid: {', '.join(_FILTER_OPS)}")
            if col not in names:
                raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown column; columns: {', '.join(names)}")
            if op in ("in", "not in"):
                val = [val] if isinstance(val, str) or not hasattr(val, "__iter__") else list(val)
            checked.append((col, op, val))
        out.append(checked)
    return out


def _by_name(dnf):
    """The ``experiment`` and ``run_id`` conditions of ``dnf``, ``in`` lists as sets (a file's name is
    tested against them once per file: a list of thousands of run ids would be scanned each time)."""
    if dnf is None:
        return None
    return [[(c, o, frozenset(v) if o in ("in", "not in") else v) for c, o, v in conj if c in ("experiment", "run_id")]
            for conj in dnf]


def _selected(key: tuple[str, str], dnf) -> bool:
    """False if the ``experiment`` and ``run_id`` filters rule the file out by its name."""
    return dnf is None or any(_allowed(key, conj) for conj in dnf)


def _allowed(key: tuple[str, str], conj: list[tuple]) -> bool:
    for col, op, val in conj:
        if col not in ("experiment", "run_id"):
            continue
        mine = key[0] if col == "experiment" else key[1]
        if ((op in ("==", "=") and mine != val) or (op == "!=" and mine == val)
                or (op == "in" and mine not in val) or (op == "not in" and mine in val)):
            return False
    return True


# ---------------------------------------------------------------------------------------------
# Verification, repair, upgrade.


def verify(root) -> dict:
    """Check every run in the store, reading and decoding every file in full.

    Returns:
        {"complete", "unchecked", "incomplete", "missing", "corrupt", "orphaned"}: lists of runs
        as ``<experiment>/<run_id>``, the non-complete ones followed by the reasons in
        parentheses. corrupt: a file fails a check (SHA-256, page checksum, footer, schema, or
        its metadata names another run), the file and the check are named; missing: a finished
        run lost table files; incomplete: never finished (no runs file), or row counts or config
        hashes disagree; unchecked: sound, but written before the hashes were recorded (see
        ``upgrade``); orphaned: temporary files (paths) of writers no longer running (those of
        running writers are not listed).
    """
    return _verify(root)[0]


def _verify(root):
    root = Path(root)
    report = {"complete": [], "unchecked": [], "incomplete": [], "missing": [], "corrupt": [],
              "orphaned": [str(p) for p in orphans(root)]}
    checks = {}
    for exp, rid in _run_ids(root):
        c = checks[exp, rid] = _check(root, exp, rid, full=True)
        reasons = c.reasons() or ["no SHA-256 recorded: written before forage recorded them"]
        report[c.kind].append(f"{exp}/{rid}" if c.kind == "complete" else f"{exp}/{rid} ({'; '.join(reasons)})")
    return report, checks


def repair(root) -> tuple[Optional[Path], list[tuple[Path, Path]]]:
    """Move the files of corrupt, incomplete and missing runs, and orphaned temporary files, into
    ``<root>/_quarantine/<UTC time>-<pid>/`` (same relative paths; nothing is deleted), so that
    rerunning the sweep redoes exactly those runs. A run with a live writer's temporary file is
    left alone. Returns the quarantine folder (None if nothing moved) and the (from, to) moves.
    """
    return _repair(Path(root), *_verify(root))


def _repair(root: Path, report: dict, checks: dict):
    now = time.time()
    busy = {(p.parent.name.split("=", 1)[-1], p.name[1:].split(".parquet.", 1)[0])
            for p in temporaries(root) if _writer_alive(p, now)}
    dest = root / QUARANTINE / f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}-{os.getpid()}"
    todo, notes = [], []
    for (exp, rid), c in checks.items():
        if c.kind in ("corrupt", "incomplete", "missing"):
            if (exp, rid) in busy:
                log.warning("run %s/%s is being written (a live temporary file): left in place", exp, rid)
                continue
            todo += [p for p in (run_path(root, t, exp, rid) for t in TABLES) if p.exists()]  # runs first
            notes.append(f"{c.kind}: {exp}/{rid} ({'; '.join(c.reasons())})")
    todo += [Path(p) for p in report["orphaned"]]
    notes += [f"orphaned: {p}" for p in report["orphaned"]]
    moved = []
    for src in todo:
        dst = dest / src.relative_to(root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(src, dst)
        except FileNotFoundError:  # gone meanwhile (cleaned, or replaced by a writer)
            continue
        moved.append((src, dst))
    if not moved:
        return None, []
    (dest / "verify.txt").write_text("".join(f"{n}\n" for n in notes))
    return dest, moved


def upgrade(root) -> dict:
    """Record the SHA-256 of every file of the runs written before forage recorded them.

    A run is upgraded only if its files pass every other check of ``verify`` (footer, every page
    decodes, schema, row counts, config hashes): its runs file is rewritten, atomically, with the
    hashes of the bytes just checked and its own SHA-256; the other files are not touched.

    Returns:
        {"upgraded", "already", "refused"}: runs as ``<experiment>/<run_id>`` (refused ones with
        the reasons, as ``verify`` gives them).
    """
    root = Path(root)
    out = {"upgraded": [], "already": [], "refused": []}
    for exp, rid in _run_ids(root):
        c = _check(root, exp, rid, full=True)
        if c.kind == "complete":
            out["already"].append(f"{exp}/{rid}")
            continue
        if c.kind != "unchecked":
            out["refused"].append(f"{exp}/{rid} ({'; '.join(c.reasons())})")
            continue
        old = c.runs_table
        columns = {f.name: old.column(f.name).to_pylist() if f.name in old.schema.names else [None]
                   for f in STORED["runs"]}
        columns.update({HASH_COLUMNS[t]: [c.sha256[t]] for t in HASHED})
        meta = json.loads((old.schema.metadata or {}).get(META_KEY) or b"{}")
        meta["hashes_recorded_at"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        _write_runs(_table("runs", columns, {META_KEY: json.dumps(meta, sort_keys=True).encode(),
                                             SELF_HASH_KEY: _ZEROS}), run_path(root, "runs", exp, rid))
        out["upgraded"].append(f"{exp}/{rid}")
    return out


def main(argv: Optional[Iterable[str]] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m forage.store", description="Inspect a forage results store.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("verify", help="report corrupt, incomplete, missing and orphaned runs; exit 1 if any")
    v.add_argument("root")
    v.add_argument("--repair", action="store_true",
                   help=f"move the files of those runs into <root>/{QUARANTINE}/ so that a rerun redoes them")
    c = sub.add_parser("clean", help="remove orphaned temporary files (of writers no longer running)")
    c.add_argument("root")
    u = sub.add_parser("upgrade", help="record the SHA-256 of the files of runs written before forage recorded them")
    u.add_argument("root")
    args = ap.parse_args(list(argv) if argv is not None else None)
    if not Path(args.root).is_dir():
        print(f"no store at {args.root}", file=sys.stderr)
        return 1
    if args.cmd == "clean":
        removed = clean_orphans(args.root)
        print(f"removed {len(removed)} orphaned temporary files")
        for p in removed:
            print(f"removed: {p}")
        return 0
    if args.cmd == "upgrade":
        res = upgrade(args.root)
        print(f"{len(res['upgraded'])} run(s) upgraded, {len(res['already'])} already checked, "
              f"{len(res['refused'])} refused")
        for item in res["upgraded"]:
            print(f"upgraded: {item}")
        for item in res["refused"]:
            print(f"refused: {item}")
        if res["refused"]:
            print(f"refused runs fail a check: `python -m forage.store verify --repair {args.root}` moves them "
                  f"aside, then rerun their sweeps")
        return 1 if res["refused"] else 0
    rep, checks = _verify(args.root)
    _print_report(rep, args.root)
    bad = any(rep[k] for k in ("incomplete", "missing", "corrupt", "orphaned"))
    if not args.repair:
        if rep["incomplete"] or rep["missing"] or rep["corrupt"]:
            print(f"rerun the sweep to redo these runs (complete runs are skipped); `python -m forage.store verify "
                  f"--repair {args.root}` first moves their files aside; `clean` removes orphaned temporary files")
        return 1 if bad else 0
    dest, moved = _repair(Path(args.root), rep, checks)
    for src, dst in moved:
        print(f"moved: {src} -> {dst}")
    if moved:
        runs_moved = {(s.parent.name, s.stem) for s, _ in moved if s.suffix == ".parquet"}
        print(f"moved {len(moved)} file(s) of {len(runs_moved)} run(s) to {dest}; rerun the sweep to redo them")
    after = verify(args.root)
    left = [f"{k}: {item}" for k in ("incomplete", "missing", "corrupt", "orphaned") for item in after[k]]
    for line in left:
        print(f"still {line}")
    return 1 if left else 0


def _print_report(rep: dict, root) -> None:
    print(f"{len(rep['complete'])} complete, {len(rep['incomplete'])} incomplete, {len(rep['missing'])} missing, "
          f"{len(rep['corrupt'])} corrupt, {len(rep['orphaned'])} orphaned temporary files, "
          f"{len(rep['unchecked'])} unchecked")
    for k in ("corrupt", "incomplete", "missing", "orphaned"):
        for item in rep[k]:
            print(f"{k}: {item}")
    if rep["unchecked"]:
        print(f"unchecked: {len(rep['unchecked'])} run(s) have no SHA-256 recorded (written before forage recorded "
              f"them); `python -m forage.store upgrade {root}` records them")


if __name__ == "__main__":
    raise SystemExit(main())
