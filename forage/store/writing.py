"""Writing the store: atomic files, hashed as written, the runs file sealed and written last.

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
metadata names its run, experiment and table. forage.store.checks checks all of this.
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

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .schema import (HASH_COLUMNS, HASHED, META_KEY, SCHEMA_VERSION, SELF_HASH_KEY, STORED, TABLES, _ZEROS,
                     StoreError, run_path)

# Provenance kept in the runs file only: the other files of a run are then a function of the
# config, the code and the libraries, so two sweeps writing one run write the same bytes and
# the hashes in whichever runs file lands last hold for whichever copy of a file survives.
_RUNS_ONLY = ("command",)
STALE_AFTER = 3600.0  # s: a temporary file this old has no live writer, wherever it was written
_HOST = socket.gethostname().replace(".", "-") or "host"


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
