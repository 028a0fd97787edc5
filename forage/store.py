"""The results store: the only Parquet reader and writer of forage.

Layout under ``root``: five hive-partitioned datasets, one file per run per table::

    <root>/<table>/experiment=<name>/<run_id>.parquet     table in runs, robots, events,
                                                           trajectories, objects

``experiment`` lives in the folder names only (pyarrow refuses to merge a field that is both a
partition key and a file column), so ``pandas.read_parquet(f"{root}/robots")`` returns every run
with an ``experiment`` column, and DuckDB's ``read_parquet('<root>/robots/**/*.parquet',
hive_partitioning=true)`` reads the same rows.

Writes are atomic: each file goes to a dot-prefixed temporary name in its folder (readers skip
names starting with '.' or '_'), is fsynced, then ``os.replace``d. The ``runs`` file is written
last and holds the expected row count of every other table, so a run is complete exactly when
its ``runs`` file exists and every table has a readable file with that many rows.
"""
from __future__ import annotations

import json
import os
import sys
import uuid
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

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


class StoreError(RuntimeError):
    pass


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


def write_atomic(table: pa.Table, path: Path) -> None:
    """Write ``table`` to ``path`` so that a reader sees either nothing or the whole file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def write_run(root, experiment: str, run_id: str, tables: dict, provenance: dict) -> None:
    """Write one run: every table but ``runs`` first, then ``runs`` (the completion mark).

    Args:
        tables: table name -> dict of columns (numpy arrays or lists), all five tables.
        provenance: JSON-able mapping stored in every file's metadata under ``forage``.
    """
    meta = {b"forage": json.dumps(provenance, sort_keys=True).encode()}
    built = {name: _table(name, tables[name], meta) for name in TABLES}
    for name in TABLES[1:] + TABLES[:1]:
        write_atomic(built[name], run_path(root, name, experiment, run_id))


def read(root, table: str, filters=None, columns: Optional[list] = None):
    """Read a table of the store as a pandas DataFrame with the explicit schema.

    Files written under an older, narrower schema read with the missing columns as nulls
    instead of silently dropping columns that newer files have.
    """
    import pandas as pd

    path = Path(root) / table
    schema = SCHEMAS[table].append(pa.field("experiment", pa.string()))
    if not path.exists():
        return schema.empty_table().to_pandas() if columns is None else schema.empty_table().select(columns).to_pandas()
    dataset = ds.dataset(path, format="parquet", partitioning=PARTITIONING, schema=schema)
    expr = _filters_to_expression(filters)
    tbl = dataset.to_table(columns=columns, filter=expr)
    return tbl.to_pandas()


def _filters_to_expression(filters):
    if not filters:
        return None
    expr = None
    for col, op, val in filters:
        f = ds.field(col)
        e = {"==": f == val, "=": f == val, "!=": f != val, "<": f < val, "<=": f <= val,
             ">": f > val, ">=": f >= val, "in": f.isin(list(val) if not isinstance(val, str) else [val])}[op]
        expr = e if expr is None else expr & e
    return expr


def run_status(root, experiment: str, run_id: str, config_hash: Optional[str] = None) -> str:
    """'complete', 'missing' or 'incomplete' (some table absent, unreadable or short)."""
    runs_file = run_path(root, "runs", experiment, run_id)
    if not runs_file.exists():
        present = any(run_path(root, t, experiment, run_id).exists() for t in TABLES[1:])
        return "incomplete" if present else "missing"
    try:
        row = pq.read_table(runs_file).to_pylist()[0]
    except Exception:
        return "incomplete"
    if config_hash is not None and row.get("config_hash") != config_hash:
        return "incomplete"
    for t in TABLES[1:]:
        f = run_path(root, t, experiment, run_id)
        try:
            if pq.ParquetFile(f).metadata.num_rows != row[f"rows_{t}"]:
                return "incomplete"
        except Exception:
            return "incomplete"
    return "complete"


def orphans(root) -> list[Path]:
    """Temporary files left by interrupted writes."""
    root = Path(root)
    return sorted(p for t in TABLES for p in (root / t).glob("experiment=*/.*.tmp")) if root.exists() else []


def clean_orphans(root) -> list[Path]:
    found = orphans(root)
    for p in found:
        p.unlink(missing_ok=True)
    return found


def verify(root) -> dict:
    """Check every run in the store. Returns a report: complete, incomplete, corrupt, orphaned."""
    root = Path(root)
    report = {"complete": [], "incomplete": [], "corrupt": [], "orphaned": [str(p) for p in orphans(root)]}
    ids = set()
    for t in TABLES:
        for f in (root / t).glob("experiment=*/*.parquet"):
            ids.add((f.parent.name.split("=", 1)[1], f.stem))
    for exp, rid in sorted(ids):
        bad = []
        for t in TABLES:
            f = run_path(root, t, exp, rid)
            if f.exists():
                try:
                    pq.read_table(f)
                except Exception:
                    bad.append(t)
        if bad:
            report["corrupt"].append(f"{exp}/{rid} ({', '.join(bad)})")
        elif run_status(root, exp, rid) != "complete":
            report["incomplete"].append(f"{exp}/{rid}")
        else:
            report["complete"].append(f"{exp}/{rid}")
    return report


def main(argv: Optional[Iterable[str]] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m forage.store", description="Inspect a forage results store.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("verify", help="report incomplete, corrupt and orphaned runs; exit 1 if any")
    v.add_argument("root")
    args = ap.parse_args(list(argv) if argv is not None else None)
    if not Path(args.root).exists():
        print(f"no store at {args.root}", file=sys.stderr)
        return 1
    rep = verify(args.root)
    print(f"{len(rep['complete'])} complete, {len(rep['incomplete'])} incomplete, "
          f"{len(rep['corrupt'])} corrupt, {len(rep['orphaned'])} orphaned temporary files")
    for k in ("incomplete", "corrupt", "orphaned"):
        for item in rep[k]:
            print(f"{k}: {item}")
    return 1 if (rep["incomplete"] or rep["corrupt"] or rep["orphaned"]) else 0


if __name__ == "__main__":
    raise SystemExit(main())
