"""The shared command line of the entry points: the common options, logging, and the exit status.

Exit status of every entry point: 0 done; 1 a run failed (``run`` subcommands) or an output is
missing (``python -m pipelines``); 2 a store lacking what the analysis needs (``MissingData``),
or a rejected config (``run``: raised before anything is written).
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Callable, Optional

from .load import MissingData

STORE_HELP = "results store root (forage's store.root)"


def add_store(p: argparse.ArgumentParser, required: bool = False, help: str = STORE_HELP) -> None:
    """``--store``: required, or ``outputs/store`` by default."""
    if required:
        p.add_argument("--store", type=Path, required=True, help=help)
    else:
        p.add_argument("--store", type=Path, default=Path("outputs/store"), help=help)


def add_seed(p: argparse.ArgumentParser, help: str = "seed of the Monte-Carlo tests and jitters") -> None:
    p.add_argument("--seed", type=int, default=0, help=help)


def add_n_jobs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n-jobs", type=int, default=None, help="worker processes (default: every core)")


def study_parser(prog: str, description: str, analyse_help: str):
    """(parser, run, analyse): a study's command line with its ``run`` subcommand (``--store``,
    ``--n-jobs``: simulate and store the design) and its ``analyse`` subcommand (``--store``); the
    study adds its own options to each."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate and store the design (complete runs skipped)")
    add_store(run)
    add_n_jobs(run)
    analyse = sub.add_parser("analyse", help=analyse_help)
    add_store(analyse)
    return ap, run, analyse


def jobs(n_jobs: Optional[int]) -> int:
    """Worker processes: ``n_jobs``, or every core."""
    return n_jobs or os.cpu_count() or 1


def setup_logging(level: int = logging.INFO, fmt: str = "%(message)s", quiet_forage: bool = False) -> None:
    """Log to stderr; ``quiet_forage``: not one line per run written by the simulator."""
    logging.basicConfig(level=level, format=fmt, stream=sys.stderr)
    if quiet_forage:
        logging.getLogger("forage").setLevel(logging.WARNING)


def guarded(tag: str, work: Callable[[], int], errors: tuple = (MissingData,)) -> int:
    """``work()``'s exit status, or 2 after printing ``tag: error`` when it raises one of ``errors``."""
    try:
        return work()
    except errors as e:
        print(f"{tag}: {e}", file=sys.stderr)
        return 2


def finish(tag: str, command: str, run: Callable[[], dict], analyse: Callable[[], dict]) -> int:
    """Run a study's ``run`` or ``analyse`` subcommand and print its one-line result (module
    docstring for the exit status)."""
    from forage.config import ConfigError

    def work() -> int:
        if command == "run":
            counts = run()
            print(f"{tag}: {counts}")
            return 1 if counts.get("failed") else 0
        paths = analyse()
        print(f"{tag}: wrote {', '.join(str(p) for p in paths.values())}")
        return 0

    return guarded(tag, work, (ConfigError, MissingData))
