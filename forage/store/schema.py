"""What the store holds and where: the tables' schemas, the metadata keys, the layout on disk.

Layout under ``root``: six hive-partitioned datasets, one file per table per batch::

    <root>/<table>/experiment=<name>/<batch>.parquet      table in TABLES

A batch is the runs one ``trial.run`` call simulated (in this process, a worker or a submitit
job), or the runs ``compact`` rewrote together. Its data files (robots, events, trajectories,
objects, nest) hold all of its runs' rows, sorted by run id; its ``runs`` file, written last, is
the manifest: one row per run, naming the file of each table that holds its rows (``file_<table>``,
relative to the root) and that file's SHA-256 (``sha256_<table>``). A batch is named
``b<UTC time>-<host>-<pid>-<random>``; a store written before batches (schema version 2 or
older) has one batch per run, named by its run id, and its runs rows name no files (the file is
then ``<table>/experiment=<name>/<run_id>.parquet``).

The tables a batch holds are those its runs rows name a file of (``Batch.tables`` in
forage.store.checks): a batch written before the ``nest`` table (schema version 3) holds the other
four, and so does a batch of the per-run layout, whose rows name none (``FIRST_TABLES``). Reading a
table gives no rows for the runs of a batch that does not hold it; their other tables read as ever.

The ``OPTIONAL`` columns, last in their tables' schemas, are in a batch's file only if its runs
supply them (``threshold`` ...: runs of ``algorithm=threshold``): a file of a batch without them
has the columns it had before they existed, and a reader gets them as nulls.

``experiment`` lives in the folder names only (pyarrow refuses to merge a field that is both a
partition key and a file column), so ``pandas.read_parquet(f"{root}/robots")`` returns every run
with an ``experiment`` column, and DuckDB's ``read_parquet('<root>/robots/**/*.parquet',
hive_partitioning=true)`` reads the same rows.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import pyarrow as pa

# Bump when a column is added to STORED; readers fill the columns an older file lacks with nulls.
# 2: the sha256_* columns of runs; 3: the file_* columns of runs (batch files); 4: the nest table
# (and rows_nest, file_nest, sha256_nest of runs) and the OPTIONAL threshold columns.
SCHEMA_VERSION = 4
TABLES = ("runs", "robots", "events", "trajectories", "objects", "nest")
HASHED = TABLES[1:]  # the tables whose SHA-256 the runs row records
FIRST_TABLES = HASHED[:4]  # the data tables of every schema version (all a batch held before version 4)
HASH_COLUMNS = {t: f"sha256_{t}" for t in HASHED}
FILE_COLUMNS = {t: f"file_{t}" for t in HASHED}
# Where a run's rows are stored (which batch files, their hashes): two stores holding the same
# values differ here.
STORAGE_COLUMNS = tuple(HASH_COLUMNS.values()) + tuple(FILE_COLUMNS.values())

_f, _i, _s, _b = pa.float64(), pa.int64(), pa.string(), pa.bool_()
SCHEMAS = {
    "runs": pa.schema([
        ("run_id", _s), ("algorithm", _s), ("seed", _i), ("config", _s), ("config_hash", _s),
        ("schema_version", _i), ("forage_version", _s), ("created_at", _s), ("wall_s", _f),
        ("n_steps", _i), ("dt", _f), ("delivered_1", _i), ("delivered_2", _i),
        ("n_robots", _i), ("rows_robots", _i), ("rows_events", _i), ("rows_trajectories", _i),
        ("rows_objects", _i), ("rows_nest", _i), ("git_revision", _s), ("git_dirty", _b), ("versions", _s),
        ("command", _s),
    ]),
    "robots": pa.schema([
        ("run_id", _s), ("algorithm", _s), ("seed", _i), ("robot", _i),
        ("capability_1", _f), ("capability_2", _f), ("p1_initial", _f), ("p1_final", _f),
        ("pobj1_initial", _f), ("pobj1_final", _f), ("pobj2_initial", _f), ("pobj2_final", _f),
        ("trips", _i), ("successes", _i), ("failures", _i),
        ("threshold", _f), ("threshold_final", _f), ("joined_s", _f), ("failed_s", _f),
    ]),
    "events": pa.schema([
        ("run_id", _s), ("seed", _i), ("robot", _i), ("seq", _i), ("step", _i), ("t", _f),
        ("kind", _s), ("object_type", _i), ("object", _i), ("p1", _f), ("pobj1", _f), ("pobj2", _f),
        ("x", _f), ("y", _f), ("threshold", _f),
    ]),
    "trajectories": pa.schema([
        ("run_id", _s), ("seed", _i), ("robot", _i), ("step", _i), ("t", _f), ("x", _f), ("y", _f),
        ("phase", _s), ("carrying", _i), ("p1", _f), ("pobj1", _f), ("pobj2", _f), ("threshold", _f),
    ]),
    "objects": pa.schema([
        ("run_id", _s), ("seed", _i), ("object", _i), ("object_type", _i), ("step", _i), ("t", _f),
        ("x", _f), ("y", _f), ("kind", _s),
    ]),
    "nest": pa.schema([   # one row per trial and trajectory sample
        ("run_id", _s), ("seed", _i), ("step", _i), ("t", _f), ("energy", _f), ("robots_out", _i), ("on_floor", _i),
    ]),
}
# Columns of SCHEMAS (the last of their tables) that only some runs have: the response thresholds of
# algorithm=threshold (initial, final; each event's and sample's). A batch's file has them iff its runs
# supply them (a run of a batch where others do gets nulls); readers fill them with nulls elsewhere.
# Those of swarm.schedule (docs/model.md sec. 7): each robot's join and failure time (null: from the
# start, never); a file without them is a run whose group never changed. (A robot not part of the
# swarm has the trajectory phase ``inactive``: a bool column would read as object where all null.)
OPTIONAL = {"robots": ("threshold", "threshold_final", "joined_s", "failed_s"), "events": ("threshold",),
            "trajectories": ("threshold",)}
# SCHEMAS holds the columns a caller of write_batch supplies (the OPTIONAL ones for some runs only);
# write_batch appends to each runs row
# the SHA-256 of each other table's file as written and the file's path, so a stored runs file has
# STORED["runs"].
STORED = dict(SCHEMAS, runs=pa.schema(list(SCHEMAS["runs"]) + [pa.field(c, _s) for c in HASH_COLUMNS.values()]
                                      + [pa.field(c, _s) for c in FILE_COLUMNS.values()]))
META_KEY = b"forage"
SELF_HASH_KEY = b"forage_sha256"
ZEROS = b"0" * 64


def file_schema(table: str, optional=()) -> pa.Schema:
    """The columns of a file of ``table`` holding the OPTIONAL columns ``optional``: STORED[table]
    without the others (with none, the columns the table had before OPTIONAL existed)."""
    skip = set(OPTIONAL.get(table, ())) - set(optional)
    return pa.schema([f for f in STORED[table] if f.name not in skip]) if skip else STORED[table]


class StoreError(RuntimeError):
    """The store cannot be written or read; the message names the path and the cause."""


def batch_path(root, table: str, experiment: str, batch: str) -> Path:
    """The file of ``table`` of a batch (for a store of one batch per run, ``batch`` is the run id)."""
    return Path(root) / table / f"experiment={experiment}" / f"{batch}.parquet"


def relative(root, path: Path) -> str:
    """``path`` relative to the store root, with '/' (as the runs rows name files)."""
    return Path(path).relative_to(root).as_posix()


def files(root, table: str, experiment: Optional[str] = None) -> list[Path]:
    """The (visible) files of ``table``, of every experiment or of one, sorted by experiment and name."""
    base = Path(root) / table
    if not base.is_dir():
        return []
    folders = [base / f"experiment={experiment}"] if experiment is not None else sorted(base.glob("experiment=*"))
    return [f for d in folders if d.is_dir() for f in sorted(d.glob("*.parquet")) if not f.name.startswith((".", "_"))]


def experiment_of(f: Path) -> str:
    return f.parent.name.split("=", 1)[1]


def experiments(root) -> list[str]:
    """Every experiment with a file of any table."""
    return sorted({experiment_of(f) for t in TABLES for f in files(root, t)})
