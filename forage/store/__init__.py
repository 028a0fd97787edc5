"""The results store: the only Parquet reader and writer of forage.

Layout under ``root``: five hive-partitioned datasets, one file per run per table::

    <root>/<table>/experiment=<name>/<run_id>.parquet     table in runs, robots, events,
                                                           trajectories, objects

A run is written atomically, every file hashed and the ``runs`` file last (``write_run``), so it
is complete, incomplete or corrupt (``run_status``, ``run_problems``); ``read`` returns complete
runs only; ``python -m forage.store verify|upgrade|clean <root>`` checks, repairs and upgrades a
store. One module per duty, each importing only the ones listed before it:

    schema       the tables' columns (SCHEMAS, STORED), SCHEMA_VERSION, TABLES, HASHED and
                 HASH_COLUMNS, the metadata keys, the layout on disk (run_path, the run files),
                 StoreError
    writing      atomic files (temporary dot-name, fsync, rename), hashed as written; the runs file
                 sealed with its own SHA-256 and written last (write_run); check_writable; the
                 temporary files of dead writers (temporaries, orphans, clean_orphans)
    checks       checking one run: corrupt, incomplete, missing, unchecked or complete
                 (run_problems, run_status) and the per-process cache of the runs found complete
    reading      read: the explicit schema, the filters, complete runs only
    maintenance  verify, repair (moves into the quarantine), upgrade (records an older store's hashes)
    cli          the command line, ``python -m forage.store`` (``__main__`` runs ``cli.main``)

Everything public is re-exported here, so callers write ``from forage import store`` and
``store.read(...)``, ``store.write_run(...)``, ``store.StoreError``. The reading side (``read``,
``PARTITIONING``, maintenance and the command line) is imported at its first use: it needs
``pyarrow.dataset``, which imports pandas, about 0.3 s that a simulating process never needs
(docs/performance.md, "Fixed costs of a sweep").
"""
from __future__ import annotations

import importlib

from .schema import (HASH_COLUMNS, HASHED, META_KEY, SCHEMA_VERSION, SCHEMAS, SELF_HASH_KEY, STORED, TABLES,
                     StoreError, run_path)
from .writing import STALE_AFTER, check_writable, clean_orphans, orphans, temporaries, write_atomic, write_run
from .writing import _HOST  # noqa: F401  (tests name a temporary file's writer by it)
from .checks import run_problems, run_status

# name -> submodule, imported by ``__getattr__`` at the first use of the name.
_LAZY = {"read": "reading", "PARTITIONING": "reading", "QUARANTINE": "maintenance", "repair": "maintenance",
         "upgrade": "maintenance", "verify": "maintenance", "main": "cli"}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["HASH_COLUMNS", "HASHED", "META_KEY", "PARTITIONING", "QUARANTINE", "SCHEMA_VERSION", "SCHEMAS",
           "SELF_HASH_KEY", "STALE_AFTER", "STORED", "TABLES", "StoreError", "check_writable", "clean_orphans",
           "main", "orphans", "read", "repair", "run_path", "run_problems", "run_status", "temporaries", "upgrade",
           "verify", "write_atomic", "write_run"]
