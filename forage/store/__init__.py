"""The results store: the only Parquet reader and writer of forage.

Layout under ``root``: six hive-partitioned datasets, one file per table per batch::

    <root>/<table>/experiment=<name>/<batch>.parquet      table in runs, robots, events,
                                                           trajectories, objects, nest

A batch (the runs of one ``trial.run`` call) is written with every file hashed and its ``runs``
file, the manifest naming each run's files and their SHA-256, last (``write_batch``), so each
run is complete, incomplete or corrupt (``run_status``, ``run_problems``, ``status``); ``read``
returns complete runs only, each once; ``python -m forage.store verify|upgrade|compact|clean
<root>`` checks, repairs, upgrades and compacts a store. Stores of the per-run layout (schema
version 2 and older: one batch per run, named by its run id) read, verify and compact the same
way, and so do batches written before the nest table (schema version 3): they hold the other
tables, and read no nest rows. One module per duty, each importing only the ones listed before it:

    schema       the tables' columns (SCHEMAS, STORED, OPTIONAL), SCHEMA_VERSION, TABLES, HASHED,
                 HASH_COLUMNS and FILE_COLUMNS, the metadata keys, the layout on disk
                 (batch_path, files), StoreError
    writing      atomic files (temporary dot-name, fsync, rename), hashed as written; a batch's
                 data files, then its runs file sealed with its own SHA-256 (write_batch,
                 write_run); check_writable; the temporary files of dead writers (temporaries,
                 orphans, clean_orphans)
    checks       checking batches, their files and the copies of runs they hold: corrupt,
                 lost, incomplete, unchecked or complete, a run missing (STATUSES; scan,
                 run_problems, run_status, status), each file checked once per process
    reading      read: the manifest, the explicit schema, the filters, one copy of each complete run
    maintenance  verify, repair (moves into the quarantine), upgrade (records an older store's
                 hashes), compact (small batches into large ones)
    cli          the command line, ``python -m forage.store`` (``__main__`` runs ``cli.main``)

Everything public is re-exported here, so callers write ``from forage import store`` and
``store.read(...)``, ``store.write_run(...)``, ``store.StoreError``. The reading side (``read``,
``PARTITIONING``, maintenance and the command line) is imported at its first use: it needs
``pyarrow.dataset``, which imports pandas, about 0.3 s that a simulating process never needs
(docs/performance.md, "Fixed costs of a sweep").
"""
from __future__ import annotations

import importlib

from .schema import (FILE_COLUMNS, FIRST_TABLES, HASH_COLUMNS, HASHED, META_KEY, OPTIONAL, SCHEMA_VERSION, SCHEMAS,
                     SELF_HASH_KEY, STORAGE_COLUMNS, STORED, TABLES, StoreError, batch_path, files)
from .writing import (HOST, STALE_AFTER, Run, check_writable, clean_orphans, leftovers, orphans, temporaries,
                      write_atomic, write_batch, write_run)
from .checks import STATUSES, run_path, run_problems, run_status, scan, status

# name -> submodule, imported by ``__getattr__`` at the first use of the name.
_LAZY = {"read": "reading", "PARTITIONING": "reading", "QUARANTINE": "maintenance", "repair": "maintenance",
         "upgrade": "maintenance", "verify": "maintenance", "compact": "maintenance", "main": "cli"}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["FILE_COLUMNS", "FIRST_TABLES", "HASH_COLUMNS", "HASHED", "HOST", "META_KEY", "OPTIONAL", "PARTITIONING", "QUARANTINE",
           "SCHEMA_VERSION", "SCHEMAS", "SELF_HASH_KEY", "STALE_AFTER", "STATUSES", "STORAGE_COLUMNS", "STORED", "TABLES", "Run",
           "StoreError", "batch_path", "check_writable", "clean_orphans", "compact", "files", "leftovers", "main", "orphans",
           "read", "repair", "run_path", "run_problems", "run_status", "scan", "status", "temporaries", "upgrade", "verify",
           "write_atomic", "write_batch", "write_run"]
