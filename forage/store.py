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
and writes ``runs`` last; it holds the expected row count of every other table. A run is
complete exactly when its ``runs`` file is readable, its config hash matches its name, and every
table has a readable file with the expected row count and the same config hash in its metadata
(``run_problems``). A temporary file whose writer is gone (dead process on this host, or older
than ``STALE_AFTER`` seconds) is an orphan; ``clean_orphans`` removes it, and never the file of a
writer still running, so two sweeps can write into one store at once.

``read`` uses the explicit schema (a file written before a column existed reads it as nulls)
and by default returns only complete runs, warning about the rest, so one truncated or half
written file does not break a read of the whole dataset. ``python -m forage.store verify <root>``
reports incomplete, missing, corrupt and orphaned runs and exits 1 if there are any;
``python -m forage.store clean <root>`` removes orphaned temporary files.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

log = logging.getLogger(__name__)

# Bump when a column is added to SCHEMAS; readers fill the columns an older file lacks with nulls.
SCHEMA_VERSION = 1
TABLES = ("runs", "robots", "events", "trajectories", "objects")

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
PARTITIONING = ds.partitioning(pa.schema([("experiment", pa.string())]), flavor="hive")
META_KEY = b"forage"
STALE_AFTER = 3600.0  # s: a temporary file this old has no live writer, wherever it was written
_HOST = socket.gethostname().replace(".", "-") or "host"


class StoreError(RuntimeError):
    """The store cannot be written or read; the message names the path and the cause."""


def run_path(root, table: str, experiment: str, run_id: str) -> Path:
    return Path(root) / table / f"experiment={experiment}" / f"{run_id}.parquet"


def _table(name: str, columns: dict, metadata: dict) -> pa.Table:
    schema = SCHEMAS[name]
    arrays = []
    for fld in schema:
        v = columns[fld.name]
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            arrays.append(pa.array(v, type=fld.type, from_pandas=True))  # NaN -> null
        else:
            arrays.append(pa.array(v, type=fld.type))
    return pa.Table.from_arrays(arrays, schema=schema.with_metadata(metadata))


# ---------------------------------------------------------------------------------------------
# Writing: atomic files, runs written last, temporary files of dead writers cleaned up.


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


def write_atomic(table: pa.Table, path: Path) -> None:
    """Write ``table`` to ``path`` so that a reader sees either nothing or the whole file.

    Raises:
        OSError: from the file system (the temporary file is removed first).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    try:
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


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


def write_run(root, experiment: str, run_id: str, tables: dict, provenance: dict) -> None:
    """Write one run: remove its ``runs`` file, write every other table, then ``runs``.

    On failure the files this call wrote are removed again, so the run is left absent or
    incomplete (never complete with a mix of old and new files).

    Args:
        tables: table name -> dict of columns (numpy arrays or lists), all five tables.
        provenance: JSON-able mapping stored in every file's metadata under ``forage``.
    Raises:
        StoreError: the file system refused a write; names the file and the cause.
    """
    meta = {META_KEY: json.dumps(dict(provenance, schema_version=SCHEMA_VERSION), sort_keys=True).encode()}
    built = {name: _table(name, tables[name], meta) for name in TABLES}
    written: list[Path] = []
    path = run_path(root, "runs", experiment, run_id)
    try:
        path.unlink(missing_ok=True)  # the run is incomplete until its runs file is back
        for name in TABLES[1:] + TABLES[:1]:
            path = run_path(root, name, experiment, run_id)
            write_atomic(built[name], path)
            written.append(path)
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
# Completeness of a run.


def _footer(path: Path):
    """(FileMetaData, None) or (None, reason)."""
    try:
        return pq.read_metadata(path), None
    except FileNotFoundError:
        return None, "missing"
    except Exception as e:  # truncated, not Parquet, unreadable
        return None, f"unreadable ({type(e).__name__}: {e})"


def _file_meta(md) -> dict:
    raw = (md.metadata or {}).get(META_KEY)
    try:
        return json.loads(raw) if raw else {}
    except ValueError:
        return {}


def _hash_config(config_json: str, n: int = 12) -> str:
    """forage.config.config_hash of a stored ``config`` JSON (the run_id it must be stored under)."""
    text = json.dumps(json.loads(config_json), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def run_problems(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> list[str]:
    """Why a run is not complete; an empty list when it is.

    Complete: the ``runs`` file is readable with one row whose ``config_hash`` is ``config_hash``
    (default: ``run_id``, which runs.execute makes the config hash) and whose schema_version this
    code can read, and every other table has a readable file with the row count the ``runs`` row
    records and (where its metadata records one) the same config hash in its metadata.
    ``verify`` also checks that the stored config hashes to the run id.
    """
    expect = config_hash or run_id
    runs_file = run_path(root, "runs", experiment, run_id)
    try:
        pf = pq.ParquetFile(runs_file)
        rows = pf.read(columns=[c for c in _RUN_CHECK if c in pf.schema_arrow.names]).to_pylist()
    except FileNotFoundError:
        return ["no runs file (never finished)"]
    except Exception as e:  # truncated, not Parquet, unreadable
        return [f"runs file unreadable ({type(e).__name__}: {e})"]
    if len(rows) != 1:
        return [f"runs file has {len(rows)} rows, not 1"]
    row = rows[0]
    problems = []
    if row.get("config_hash") != expect:
        problems.append(f"config hash {row.get('config_hash')} != {expect}")
    version = row.get("schema_version") or 0
    if version > SCHEMA_VERSION:
        problems.append(f"schema_version {version} is newer than this forage's ({SCHEMA_VERSION}): upgrade forage")
    for t in TABLES[1:]:
        tmd, why = _footer(run_path(root, t, experiment, run_id))
        if tmd is None:
            problems.append(f"{t} {why}")
            continue
        want = row.get(f"rows_{t}")
        if tmd.num_rows != want:
            problems.append(f"{t} has {tmd.num_rows} rows, runs says {want}")
        got = _file_meta(tmd).get("config_hash", expect)
        if got != expect:
            problems.append(f"{t} metadata config hash {got} != {expect}")
    return problems


_RUN_CHECK = ["config_hash", "schema_version"] + [f"rows_{t}" for t in TABLES[1:]]
# (root, experiment, run_id) -> stat signature of the run's files when it was last found complete;
# an unchanged signature (inode, size, mtime of every file) means still complete.
_complete: dict = {}


def _signature(root, experiment: str, run_id: str):
    try:
        st = [os.stat(run_path(root, t, experiment, run_id)) for t in TABLES]
    except OSError:
        return None
    return tuple((s.st_ino, s.st_size, s.st_mtime_ns) for s in st)


def _is_complete(root, experiment: str, run_id: str) -> list[str]:
    """run_problems with a cache of the runs found complete (read re-checks only changed files)."""
    key = (str(Path(root).resolve()), experiment, run_id)
    sig = _signature(root, experiment, run_id)
    if sig is not None and _complete.get(key) == sig:
        return []
    problems = run_problems(root, experiment, run_id)
    if problems:
        _complete.pop(key, None)
    elif sig is not None and sig == _signature(root, experiment, run_id):
        if len(_complete) > 100_000:
            _complete.clear()
        _complete[key] = sig
    return problems


def run_status(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> str:
    """'complete', 'missing' (no file of the run) or 'incomplete' (see ``run_problems``)."""
    if not any(run_path(root, t, experiment, run_id).exists() for t in TABLES):
        return "missing"
    return "incomplete" if run_problems(root, experiment, run_id, config_hash) else "complete"


def _run_files(root, table: str) -> list[Path]:
    base = Path(root) / table
    return sorted(base.glob("experiment=*/*.parquet")) if base.is_dir() else []


def _key(f: Path) -> tuple[str, str]:
    return f.parent.name.split("=", 1)[1], f.stem


# ---------------------------------------------------------------------------------------------
# Reading.


def read(root, table: str, filters=None, columns: Optional[list] = None, complete_only: bool = True):
    """Read a table of the store as a pandas DataFrame with the explicit schema.

    Files written under an older, narrower schema read with the missing columns as nulls
    instead of silently dropping columns that newer files have.

    Args:
        root: the store root.
        table: one of TABLES.
        filters: [(column, op, value)] with op in ==, !=, <, <=, >, >=, in; all must hold.
            Filters on ``experiment`` and ``run_id`` (==, in) also skip the other files unopened.
        columns: columns to return (default all, plus ``experiment``).
        complete_only: return only complete runs (``run_problems``); the runs left out are named
            in a warning. With False, every readable file is read (unreadable ones warned about).
    Raises:
        StoreError: a file passed the checks but could not be read; names the file.
    """
    if table not in SCHEMAS:
        raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    path = Path(root) / table
    schema = SCHEMAS[table].append(pa.field("experiment", pa.string()))
    files = [f for f in _run_files(root, table) if _selected(_key(f), filters)]
    keep, skipped = [], []
    for f in files:
        why = _is_complete(root, *_key(f)) if complete_only else [r for r in _footer(f)[1:] if r]
        if why:
            skipped.append(f"{f} ({'; '.join(why)})")
        else:
            keep.append(f)
    if skipped:
        log.warning("store %s: %d %s run(s) left out of %s: %s%s", root, len(skipped),
                    "incomplete or unreadable" if complete_only else "unreadable", table,
                    ", ".join(skipped[:5]), f" and {len(skipped) - 5} more" if len(skipped) > 5 else "")
    if not keep:
        empty = schema.empty_table()
        return (empty if columns is None else empty.select(columns)).to_pandas()
    dataset = ds.dataset([str(f) for f in keep], format="parquet", schema=schema,
                         partitioning=PARTITIONING, partition_base_dir=str(path))
    try:
        tbl = dataset.to_table(columns=columns, filter=_filters_to_expression(filters))
    except (pa.ArrowException, OSError) as e:
        bad = next((f for f in keep if _unreadable(f)), None)
        raise StoreError(f"cannot read {bad or path}: {e}") from e
    return tbl.to_pandas()


def _unreadable(f: Path) -> bool:
    try:
        pq.read_table(f)
        return False
    except Exception:
        return True


def _selected(key: tuple[str, str], filters) -> bool:
    """False if an ``experiment`` or ``run_id`` filter rules the file out by its name."""
    for col, op, val in filters or ():
        if col not in ("experiment", "run_id") or op not in ("==", "=", "in"):
            continue
        mine = key[0] if col == "experiment" else key[1]
        allowed = list(val) if op == "in" and not isinstance(val, str) and hasattr(val, "__iter__") else [val]
        if mine not in allowed:
            return False
    return True


_OPS = {
    "==": lambda f, v: f == v, "=": lambda f, v: f == v, "!=": lambda f, v: f != v,
    "<": lambda f, v: f < v, "<=": lambda f, v: f <= v, ">": lambda f, v: f > v, ">=": lambda f, v: f >= v,
    "in": lambda f, v: f.isin([v] if isinstance(v, str) or not hasattr(v, "__iter__") else list(v)),
}


def _filters_to_expression(filters):
    if not filters:
        return None
    expr = None
    for col, op, val in filters:
        if op not in _OPS:
            raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown operator; valid: {', '.join(_OPS)}")
        e = _OPS[op](ds.field(col), val)
        expr = e if expr is None else expr & e
    return expr


# ---------------------------------------------------------------------------------------------
# Verification.


def verify(root) -> dict:
    """Check every run in the store, reading every file in full.

    Returns:
        {"complete", "incomplete", "missing", "corrupt", "orphaned"}: lists of runs as
        ``<experiment>/<run_id>``, the non-complete ones followed by the reason in parentheses.
        incomplete: never finished (no runs file), or row counts or hashes disagree; missing: a
        finished run lost table files; corrupt: a file cannot be read; orphaned: temporary files
        (paths) of writers no longer running (those of running writers are not listed).
    """
    root = Path(root)
    report = {"complete": [], "incomplete": [], "missing": [], "corrupt": [],
              "orphaned": [str(p) for p in orphans(root)]}
    ids = sorted({_key(f) for t in TABLES for f in _run_files(root, t)})
    for exp, rid in ids:
        bad = []
        for t in TABLES:
            f = run_path(root, t, exp, rid)
            if f.exists() and _unreadable(f):
                bad.append(t)
        if bad:
            report["corrupt"].append(f"{exp}/{rid} (unreadable: {', '.join(bad)})")
            continue
        problems = run_problems(root, exp, rid)
        if not problems and not _config_matches(root, exp, rid):
            problems = ["stored config does not hash to the run id"]
        if problems:
            finished = run_path(root, "runs", exp, rid).exists()
            kind = "missing" if finished and any(p.endswith(" missing") for p in problems) else "incomplete"
            report[kind].append(f"{exp}/{rid} ({'; '.join(problems)})")
        else:
            report["complete"].append(f"{exp}/{rid}")
    return report


def _config_matches(root, experiment: str, run_id: str) -> bool:
    row = pq.read_table(run_path(root, "runs", experiment, run_id), columns=["config"]).to_pylist()[0]
    try:
        return _hash_config(row["config"]) == run_id
    except (TypeError, ValueError):
        return False


def main(argv: Optional[Iterable[str]] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m forage.store", description="Inspect a forage results store.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("verify", help="report incomplete, missing, corrupt and orphaned runs; exit 1 if any")
    v.add_argument("root")
    c = sub.add_parser("clean", help="remove orphaned temporary files (of writers no longer running)")
    c.add_argument("root")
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
    rep = verify(args.root)
    print(f"{len(rep['complete'])} complete, {len(rep['incomplete'])} incomplete, {len(rep['missing'])} missing, "
          f"{len(rep['corrupt'])} corrupt, {len(rep['orphaned'])} orphaned temporary files")
    for k in ("incomplete", "missing", "corrupt", "orphaned"):
        for item in rep[k]:
            print(f"{k}: {item}")
    if rep["incomplete"] or rep["missing"] or rep["corrupt"]:
        print("rerun the sweep to redo these runs (complete runs are skipped); "
              "`python -m forage.store clean` removes orphaned temporary files")
    return 1 if any(rep[k] for k in rep if k != "complete") else 0


if __name__ == "__main__":
    raise SystemExit(main())
