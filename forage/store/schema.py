"""What the store holds and where: the tables' schemas, the metadata keys, the layout on disk.

Layout under ``root``: five hive-partitioned datasets, one file per run per table::

    <root>/<table>/experiment=<name>/<run_id>.parquet     table in TABLES

``experiment`` lives in the folder names only (pyarrow refuses to merge a field that is both a
partition key and a file column), so ``pandas.read_parquet(f"{root}/robots")`` returns every run
with an ``experiment`` column, and DuckDB's ``read_parquet('<root>/robots/**/*.parquet',
hive_partitioning=true)`` reads the same rows.
"""
from __future__ import annotations

from pathlib import Path

import pyarrow as pa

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
META_KEY = b"forage"
SELF_HASH_KEY = b"forage_sha256"
_ZEROS = b"0" * 64


class StoreError(RuntimeError):
    """The store cannot be written or read; the message names the path and the cause."""


def run_path(root, table: str, experiment: str, run_id: str) -> Path:
    return Path(root) / table / f"experiment={experiment}" / f"{run_id}.parquet"


def _run_files(root, table: str) -> list[Path]:
    base = Path(root) / table
    return sorted(base.glob("experiment=*/*.parquet")) if base.is_dir() else []


def _key(f: Path) -> tuple[str, str]:
    return f.parent.name.split("=", 1)[1], f.stem


def _run_ids(root) -> list[tuple[str, str]]:
    return sorted({_key(f) for t in TABLES for f in _run_files(root, t)})
