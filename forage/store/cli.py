"""The command line of the store: ``python -m forage.store verify|upgrade|compact|clean <root>``.

``verify <root>`` reports incomplete, missing, corrupt and orphaned runs and exits 1 if there are
any; ``verify --repair`` moves their batches into ``<root>/_quarantine/``; ``upgrade`` records the
hashes of an older store; ``compact`` rewrites small batches into large ones; ``clean`` removes
orphaned temporary files.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Iterable, Optional

from .maintenance import QUARANTINE, RUNS_PER_FILE, repair_from, verify_report, compact, upgrade, verify
from .schema import StoreError
from .writing import clean_orphans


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
    k = sub.add_parser("compact", help="rewrite small batches (one file per run, small batches, reruns) into large ones")
    k.add_argument("root")
    k.add_argument("--experiment", default=None, help="only this experiment (default: every one)")
    k.add_argument("--runs-per-file", type=int, default=RUNS_PER_FILE,
                   help=f"runs per batch written (default {RUNS_PER_FILE}); batches this large are left as they are")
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
    if args.cmd == "compact":
        if args.runs_per_file < 1:
            print(f"--runs-per-file {args.runs_per_file}: must be at least 1", file=sys.stderr)
            return 2
        try:
            res = compact(args.root, args.experiment, args.runs_per_file)
        except StoreError as e:
            print(str(e), file=sys.stderr)
            return 1
        print(f"compacted {res['runs']} run(s): {res['batches_before']} batches ({res['files_before']} files) into "
              f"{res['batches_after']} ({res['files_after']} files); removed {res['leftovers']} leftover file(s)")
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
    rep, checks = verify_report(args.root)
    _print_report(rep, args.root)
    bad = any(rep[k] for k in ("incomplete", "lost", "corrupt", "orphaned"))
    if not args.repair:
        if rep["incomplete"] or rep["lost"] or rep["corrupt"]:
            print(f"rerun the sweep to redo these runs (complete runs are skipped); `python -m forage.store verify "
                  f"--repair {args.root}` first moves their files aside; `clean` removes orphaned temporary files")
        return 1 if bad else 0
    dest, moved = repair_from(Path(args.root), rep, checks)
    for src, dst in moved:
        print(f"moved: {src} -> {dst}")
    if moved:
        batches = {(s.parent.name, s.stem) for s, _ in moved if s.suffix == ".parquet"}
        print(f"moved {len(moved)} file(s) of {len(batches)} batch(es) to {dest}; rerun the sweep to redo their runs")
    after = verify(args.root)
    left = [f"{k}: {item}" for k in ("incomplete", "lost", "corrupt", "orphaned") for item in after[k]]
    for line in left:
        print(f"still {line}")
    return 1 if left else 0


def _print_report(rep: dict, root) -> None:
    print(f"{len(rep['complete'])} complete, {len(rep['incomplete'])} incomplete, {len(rep['lost'])} lost, "
          f"{len(rep['corrupt'])} corrupt, {len(rep['orphaned'])} orphaned temporary files, "
          f"{len(rep['unchecked'])} unchecked")
    for k in ("corrupt", "incomplete", "lost", "orphaned"):
        for item in rep[k]:
            print(f"{k}: {item}")
    if rep["unchecked"]:
        print(f"unchecked: {len(rep['unchecked'])} run(s) have no SHA-256 recorded (written before forage recorded "
              f"them); `python -m forage.store upgrade {root}` records them")
