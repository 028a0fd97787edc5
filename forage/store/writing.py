"""Writing the store: atomic files, hashed as written, a batch's runs file sealed and written last.

Writes are atomic: each file goes to a dot-prefixed temporary name in its folder (readers skip
names starting with '.' or '_'), ``.<file>.<host>.<pid>.<random>.tmp``, is fsynced, then
``os.replace``d. ``write_batch`` writes, per experiment of the batch, one file per data table
holding every run's rows (sorted by run id, in row groups of ``ROW_GROUP`` rows whose run_id
statistics let a filter skip them), then the ``runs`` file: the manifest, one row per run with
its row counts and the path and SHA-256 of each file. Until that file is in place, no run of the
batch exists for a reader; a batch killed before it leaves data files that no runs row names
(leftovers, which ``verify`` reports and ``repair`` or ``compact`` moves away). A batch's files
are new names (``b<UTC time>-<host>-<pid>-<random>``), so two sweeps writing into one store, or
one run written twice, never touch each other's files. A temporary file whose writer is gone
(dead process on this host, or older than ``STALE_AFTER`` seconds) is an orphan;
``clean_orphans`` removes it, and never the file of a writer still running.

Integrity: every file is written with Parquet page checksums (CRC32 per page). The SHA-256 of
the bytes of each data file, computed while it is written, is kept in the runs rows
(``sha256_robots`` ...), and the ``runs`` file holds the SHA-256 of its own bytes in its footer
(key ``forage_sha256``, computed with those 64 hex digits set to '0'). Every file's metadata
names its batch, experiment and table. forage.store.checks checks all of this.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import socket
import time
import uuid
from pathlib import Path
from typing import Optional

from datetime import datetime, timezone

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .schema import (FILE_COLUMNS, FIRST_TABLES, HASH_COLUMNS, HASHED, META_KEY, OPTIONAL, SCHEMA_VERSION, SELF_HASH_KEY,
                     STORED, TABLES, ZEROS, StoreError, batch_path, file_schema, relative)

# Provenance kept in the runs file only (the command that wrote the batch).
_RUNS_ONLY = ("command",)
# Provenance of one run, kept in its runs row (the config) and not in a batch file's metadata.
_PER_RUN = ("config", "config_hash", "run_id")
STALE_AFTER = 3600.0  # s: a temporary file this old has no live writer, wherever it was written
HOST = socket.gethostname().replace(".", "-").replace("_", "-") or "host"
# Rows per row group of a data file: a run_id filter reads the groups whose statistics admit it
# (a Set II trajectory of 20 robots is 3,620 rows; 65,536 rows are 2-4 MB of columns).
ROW_GROUP = 65_536
WRITING: set = set()  # the batches this process is writing now


def arrow_table(name: str, columns: dict, metadata: dict, schema: Optional[pa.Schema] = None) -> pa.Table:
    """The columns of ``schema`` (default STORED[name]) from ``columns``; an OPTIONAL column
    ``columns`` lacks is nulls."""
    schema = STORED[name] if schema is None else schema
    optional = OPTIONAL.get(name, ())
    arrays = []
    for fld in schema:
        v = columns.get(fld.name) if fld.name in optional else columns[fld.name]
        if v is None:
            arrays.append(pa.nulls(len(columns[schema[0].name]), fld.type))
        else:  # NaN -> null (a row read back through pandas has NaN for a null integer)
            arrays.append(pa.array(v, type=fld.type, from_pandas=True))
    return pa.Table.from_arrays(arrays, schema=schema.with_metadata(metadata))


def _tmp_path(path: Path) -> Path:
    return path.parent / f".{path.name}.{HOST}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"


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
        pq.write_table(table, sink, write_page_checksum=True, row_group_size=ROW_GROUP)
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
    at = _self_hash_at(data, ZEROS)
    if at is None:
        raise StoreError("runs file: pyarrow did not write the forage_sha256 footer entry")
    return data[:at] + hashlib.sha256(data).hexdigest().encode() + data[at + len(ZEROS):]


def self_hash_problem(data: bytes, recorded: bytes) -> Optional[str]:
    """None if ``data`` hashes (with its footer's hash read as zeros) to ``recorded``."""
    at = _self_hash_at(data, recorded) if len(recorded) == len(ZEROS) else None
    if at is None:
        return "its footer's forage_sha256 entry is damaged"
    actual = hashlib.sha256(data[:at] + ZEROS + data[at + len(ZEROS):]).hexdigest()
    if actual.encode() != recorded:
        return f"SHA-256 {actual[:12]} differs from the one in its footer ({recorded[:12].decode(errors='replace')})"
    return None


def write_runs(table: pa.Table, path: Path) -> None:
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
        meta[SELF_HASH_KEY] = ZEROS
    return meta


def new_batch_name() -> str:
    """``b<UTC time>-<host>-<pid>-<random>``: unique, sortable by time, naming its writer."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    return f"b{stamp}-{HOST}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def batch_writer(name: str):
    """(host, pid) of a batch's writer from its name, or None (a run id: the per-run layout)."""
    parts = name.rsplit("-", 2)
    if len(parts) != 3 or not name.startswith("b") or not parts[1].isdigit():
        return None
    host = parts[0].split("-", 1)
    return (host[1], int(parts[1])) if len(host) == 2 else None


class Run:
    """One run to write: its experiment, run id, six tables (column dicts: the columns of SCHEMAS,
    the OPTIONAL ones if the run has them) and provenance (the runs row's ``config`` is the run's;
    the rest is the batch's)."""

    __slots__ = ("experiment", "run_id", "tables", "provenance")

    def __init__(self, experiment: str, run_id: str, tables: dict, provenance: dict):
        self.experiment, self.run_id, self.tables, self.provenance = experiment, run_id, tables, provenance


def write_batch(root, runs: list, name: Optional[str] = None) -> str:
    """Write ``runs`` (``Run``) as one batch: per experiment, one file per data table, then the runs
    file (the manifest). Returns the batch name.

    Rows are sorted by run id (a run id given twice is written once, the first). Every file gets page
    checksums and its batch, experiment, table and the batch's provenance (``forage`` key, without
    the per-run config) in its metadata; each runs row gets the path and the SHA-256 of each data
    file as written, and the runs file the SHA-256 of its own bytes. A file has the OPTIONAL
    columns some run of its experiment in the batch supplies (nulls for the runs that do not: a
    batch shares its algorithm, so all or none do), and no others: a batch without them writes
    the files it wrote before they existed. On failure the files this call wrote are removed
    again, and whatever was left (a kill) is named by no runs row: no run of the batch is then
    visible.

    The batch holds the data tables its runs supply, the same for each of them: forage's runs
    (``records.tables``) supply all of TABLES; a writer that supplies no nest table writes a batch
    like those written before it existed (schema version 3), complete without it.

    Raises:
        StoreError: a run lacks one of runs and FIRST_TABLES, or has other tables than another
            run (nothing is written); the file system refused a write (names the file and the cause).
    """
    name = name or new_batch_name()
    by_exp: dict = {}
    held = None   # the data tables the batch holds: those its runs supply
    for r in runs:
        lacking = [t for t in ("runs",) + FIRST_TABLES if t not in r.tables]
        if lacking:
            raise StoreError(f"run {r.experiment}/{r.run_id}: no {', '.join(lacking)} table")
        mine = tuple(t for t in HASHED if t in r.tables)
        if held is not None and mine != held:
            raise StoreError(f"run {r.experiment}/{r.run_id} has the tables {', '.join(mine)}, another run of its "
                             f"batch {', '.join(held)}: a batch's runs have the same tables")
        held = mine
        by_exp.setdefault(r.experiment, {}).setdefault(r.run_id, r)
    absent = {f"rows_{t}" for t in HASHED if t not in (held or HASHED)}
    planned = []
    for experiment in sorted(by_exp):
        group = [by_exp[experiment][rid] for rid in sorted(by_exp[experiment])]
        schemas = {t: file_schema(t, [c for c in OPTIONAL.get(t, ()) if any(c in r.tables[t] for r in group)])
                   for t in held}
        prov = {k: v for k, v in group[0].provenance.items() if k not in _PER_RUN}
        prov.update(schema_version=SCHEMA_VERSION, batch=name, experiment=experiment, runs=len(group))
        built = {t: pa.concat_tables([arrow_table(t, r.tables[t], {}, schemas[t]) for r in group]).replace_schema_metadata(
            _metadata(prov, t)) for t in held}
        rows = {c: [] for c in STORED["runs"].names}
        for r in group:
            for c in SCHEMAS_RUNS:
                rows[c].append(None if c in absent else r.tables["runs"][c][0])
        for t in held:
            rows[FILE_COLUMNS[t]] = [relative(root, batch_path(root, t, experiment, name))] * len(group)
            rows[HASH_COLUMNS[t]] = ["0" * 64] * len(group)
        rows.update({c: [None] * len(group) for c in rows if not rows[c]})   # of the tables it does not hold
        arrow_table("runs", rows, {})  # a bad runs row fails here, before anything is touched
        planned.append((experiment, prov, built, rows))
    WRITING.add(name)
    try:
        for experiment, prov, built, rows in planned:
            write_tables(root, experiment, name, built, rows, prov)
    except BaseException:
        for experiment, *_ in planned:  # an earlier experiment's runs vanish too: all of the batch or none
            remove_batch(root, experiment, name)
        raise
    finally:
        WRITING.discard(name)
    return name


def write_tables(root, experiment: str, name: str, built: dict, rows: dict, prov: dict) -> None:
    """Write the data files of one batch of one experiment (``built``: table -> pa.Table, rows sorted
    by run id, for each table the batch holds), then its runs file from the column dict ``rows``
    (file paths and hashes filled in). On failure the files this call wrote are removed.

    Raises:
        StoreError: the file system refused a write; names the file and the cause.
    """
    written: list[Path] = []
    path = Path(root)
    n = len(rows["run_id"])
    try:
        for t in built:
            path = batch_path(root, t, experiment, name)
            rows[FILE_COLUMNS[t]] = [relative(root, path)] * n
            rows[HASH_COLUMNS[t]] = [write_atomic(built[t], path)] * n
            written.append(path)
        path = batch_path(root, "runs", experiment, name)
        write_runs(arrow_table("runs", rows, _metadata(prov, "runs")), path)
    except BaseException as e:
        for p in written:
            p.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise StoreError(f"cannot write {path}: {e.strerror or e} ({type(e).__name__})") from e
        raise


def remove_batch(root, experiment: str, name: str) -> list[Path]:
    """Remove a batch's files, its runs file first (its runs vanish before their rows do); the
    removed paths."""
    gone = []
    for t in TABLES:
        p = batch_path(root, t, experiment, name)
        try:
            p.unlink()
            gone.append(p)
        except OSError:  # not there (or its folder is not a folder): nothing to remove
            pass
        if t == "runs":
            _fsync_dir(p.parent)
    return gone


SCHEMAS_RUNS = [c for c in STORED["runs"].names if c not in HASH_COLUMNS.values() and c not in FILE_COLUMNS.values()]


def write_run(root, experiment: str, run_id: str, tables: dict, provenance: dict) -> str:
    """Write one run as a batch of its own (``write_batch``); returns the batch name."""
    return write_batch(root, [Run(experiment, run_id, tables, provenance)])


def _parse_tmp(p: Path):
    """(host, pid) of a temporary file's writer, or None for a name not made by _tmp_path."""
    parts = p.name[1:].rsplit(".", 4)
    if len(parts) != 5 or parts[4] != "tmp" or not parts[2].isdigit():
        return None
    return parts[1], int(parts[2])


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host is running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def writer_alive(p: Path, now: float) -> bool:
    try:
        age = now - p.stat().st_mtime
    except FileNotFoundError:
        return True  # gone meanwhile: renamed by its writer or removed by another cleaner
    who = _parse_tmp(p)
    if who is not None and who[0] == HOST:
        return who[1] == os.getpid() or pid_alive(who[1])
    return age < STALE_AFTER


def batch_alive(path: Path, now: Optional[float] = None) -> bool:
    """Whether the writer of the batch file ``path`` may still be running (its pid on this host is
    alive, or, elsewhere, the file is younger than ``STALE_AFTER``): its runs file may yet come."""
    now = time.time() if now is None else now
    who = batch_writer(path.stem)
    if who is None:
        return False
    if who[0] == HOST:
        return path.stem in WRITING if who[1] == os.getpid() else pid_alive(who[1])
    try:
        return now - path.stat().st_mtime < STALE_AFTER
    except FileNotFoundError:
        return False


def temporaries(root) -> list[Path]:
    """Every temporary file in the store, including those of writers still running."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [p for t in TABLES for p in (root / t).glob("experiment=*/.*.tmp")]
    return sorted(found + list(root.glob(".probe.*.tmp")))


def leftovers(root) -> list[Path]:
    """Data files of batches that never finished (no runs file of their name in their experiment)
    whose writer is no longer running: a kill between a batch's data files and its runs file."""
    root, now = Path(root), time.time()
    out = []
    for folder in sorted({d.name for t in TABLES if (root / t).is_dir() for d in (root / t).glob("experiment=*")}):
        finished = {f.stem for f in (root / "runs" / folder).glob("*.parquet")}
        for t in HASHED:
            out += [f for f in sorted((root / t / folder).glob("*.parquet"))
                    if not f.name.startswith((".", "_")) and f.stem not in finished and not batch_alive(f, now)]
    return out


def orphans(root) -> list[Path]:
    """Temporary files left by interrupted writes and leftovers of batches that never finished
    (their writer is no longer running); no visible run has a row in them."""
    now = time.time()
    return [p for p in temporaries(root) if not writer_alive(p, now)] + leftovers(root)


def clean_orphans(root) -> list[Path]:
    """Remove the orphaned temporary files and leftovers; return them."""
    found = orphans(root)
    for p in found:
        p.unlink(missing_ok=True)
    return found
