"""Does adaptation pay when the environment is unknown or changes? Generalist settings, changing environments, regret against the per-phase oracle (beyond the paper).

    python -m pipelines.changing run --store outputs/store [--out outputs] [--seeds 20] [--n-jobs N]
    python -m pipelines.changing analyse --store outputs/store [--out outputs]

``run``: the generalist tunings and their scoring (``generalist.tune``, ``generalist.run``), then the
changing environments: the fixed-P1 grid on held-out seeds, the best single fixed P1 chosen from the
store, every allocation on the scored seeds (``design``). It needs the adaptation study's store
(``--adaptation-store``, default ``--store``) for the per-phase oracle: ``python -m pipelines.adaptation run``.
``analyse``: ``generalist.analyse`` and ``<out>/changing/``: windows.parquet, schedules.parquet,
recovery.parquet, oracle.parquet, rate.png, regret.png, section.md (``metrics``, ``section``).
"""
from __future__ import annotations

import logging
import time
from typing import Optional, Sequence

import pandas as pd

from ...base import cli, files, paths, plotting
from ...base.load import MissingData
from . import metrics
from .design import ALLOCATIONS, GENERALIST, SEEDS, SELECTION_SEEDS, Design, check_names, labelled, schedules
from .section import plot_rate, plot_regret, section

log = logging.getLogger(__name__)


def generalist_module():
    """The generalist settings' module (``generalist``: tune, run, settings, analyse); a function, so
    that a test can stand in for it."""
    from . import generalist

    return generalist


def _pick(names: Optional[Sequence[str]]):
    every = schedules()
    if names:
        check_names("schedule", names, list(every))
        return {n: every[n] for n in names}
    return every


def _settings(out, allocations) -> dict:
    return generalist_module().settings(out) if any(a in GENERALIST for a in allocations) else {}


def design_labels(root, out, adaptation_store, schedules_, allocations, seeds: int, selection_seeds: int,
                  best: Optional[dict] = None) -> tuple[Design, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The design, the labels of its grid runs, of its scored runs (``best`` chosen from the store's grid
    runs if not given) and the oracle's cells table."""
    design = Design(root, seeds, selection_seeds, schedules_, allocations)
    oracle, cells = metrics.oracle_p1(adaptation_store, design.schedules)
    settings = _settings(out, design.allocations)
    grid = labelled(design.grid_rows())
    if best is None:
        best = metrics.select(metrics.windows(root, grid, design.schedules))
    return design, grid, labelled(design.scored_rows(best, oracle, settings)), cells


def run(root: str, out: str = "outputs", seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS,
        n_jobs: Optional[int] = None, adaptation_store: Optional[str] = None, schedule_names=None,
        allocations: Sequence[str] = ALLOCATIONS, generalist: bool = True, schedules_=None) -> dict:
    """The generalist stages (if ``generalist``), the grid, the selection of the best fixed P1 from the
    store and the scored runs. Complete runs are skipped (forage.runs.execute)."""
    from forage import runs
    from forage.config import from_dict

    start = time.perf_counter()
    check_names("allocation", allocations, ALLOCATIONS)
    sch = schedules_ if schedules_ is not None else _pick(schedule_names)
    adaptation_store = adaptation_store or root
    jobs = cli.jobs(n_jobs)
    design = Design(root, seeds, selection_seeds, sch, allocations)
    oracle, _ = metrics.oracle_p1(adaptation_store, design.schedules)     # MissingData before any run
    counts: dict = {}
    if generalist and any(a in GENERALIST for a in allocations):
        g = generalist_module()
        counts["generalist_tune"] = g.tune(root, out, n_jobs=n_jobs)
        counts["generalist_run"] = g.run(root, out, seeds=seeds, n_jobs=n_jobs)
    settings = _settings(out, design.allocations)
    grid_rows = design.grid_rows()
    first = runs.execute([from_dict(d) for _, d in grid_rows], n_jobs=jobs)
    best = metrics.select(metrics.windows(root, labelled(grid_rows), design.schedules))
    second = runs.execute([from_dict(d) for _, d in design.scored_rows(best, oracle, settings)], n_jobs=jobs)
    counts.update(pd.Series([o.status for o in first + second]).value_counts().to_dict())
    counts["seconds"] = round(time.perf_counter() - start, 1)
    return counts


def analyse(root, out, seed: int = 0, adaptation_store: Optional[str] = None, seeds: int = SEEDS,
            selection_seeds: int = SELECTION_SEEDS, schedule_names=None, allocations: Sequence[str] = ALLOCATIONS,
            generalist: bool = True, schedules_=None) -> dict:
    """``generalist.analyse`` (if ``generalist``) and the tables, figures and section of ``<out>/changing``."""
    start = time.perf_counter()
    check_names("allocation", allocations, ALLOCATIONS)
    sch = schedules_ if schedules_ is not None else _pick(schedule_names)
    written = {}
    if generalist and any(a in GENERALIST for a in allocations):
        written.update(generalist_module().analyse(root, out) or {})
    design, grid, scored, cells = design_labels(root, out, adaptation_store or root, sch, allocations, seeds,
                                                selection_seeds)
    w = metrics.windows(root, pd.concat([grid, scored], ignore_index=True), design.schedules)
    s = metrics.summarise(w, seed=seed)
    rec = metrics.recovery(w, design.schedules, seed=seed)
    d = paths.changing_dir(out)
    w_out = w.assign(p1=w["p1"].map(lambda p: None if not isinstance(p, (tuple, list, float, int)) or p != p else
                                    (" ".join(f"{v:g}" for v in p) if isinstance(p, (tuple, list)) else f"{p:g}")))
    written.update({"windows": files.write_parquet(w_out, d / "windows.parquet"),
                    "schedules": files.write_parquet(s, d / "schedules.parquet"),
                    "recovery": files.write_parquet(rec, d / "recovery.parquet"),
                    "oracle": files.write_parquet(cells, d / "oracle.parquet")})
    written["rate"] = plotting.save(plot_rate(metrics.rates(w), {n: x.changes for n, x in design.schedules.items()}),
                                    d / "rate.png")
    written["regret"] = plotting.save(plot_regret(s), d / "regret.png")
    duration = max(x.duration for x in design.schedules.values())
    written["section"] = files.write_text(d / "section.md", section(s, rec, duration, seeds))
    log.info("changing: %d windows analysed into %s in %.1f s", len(w), d, time.perf_counter() - start)
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap, r, a = cli.study_parser("python -m pipelines.changing", __doc__.split("\n")[0],
                                "the generalist tables and the changing environments' tables, figures and section")
    for p in (r, a):
        p.add_argument("--out", default="outputs", help="output root; writes <out>/changing/ (and reads B's tunings there)")
        p.add_argument("--seeds", type=int, default=SEEDS, help="scored seeds per allocation and schedule")
        p.add_argument("--selection-seeds", type=int, default=SELECTION_SEEDS, help="held-out seeds of the P1 grid")
        p.add_argument("--adaptation-store", default=None, help="the adaptation study's store (default: --store)")
        p.add_argument("--schedules", nargs="+", default=None, help=f"a subset of: {', '.join(schedules())}")
        p.add_argument("--allocations", nargs="+", default=list(ALLOCATIONS), help="a subset (best_fixed and oracle needed)")
        p.add_argument("--no-generalist", action="store_true", help="skip the generalist tunings, runs and tables")
    cli.add_seed(a, help="seed of the bootstrap")
    args = ap.parse_args(argv)
    cli.setup_logging(quiet_forage=True)
    common = dict(adaptation_store=args.adaptation_store, schedule_names=args.schedules, allocations=args.allocations,
                  generalist=not args.no_generalist, seeds=args.seeds, selection_seeds=args.selection_seeds)

    return cli.guarded("changing", lambda: _finish(args, common), (ValueError, KeyError, MissingData))


def _finish(args, common) -> int:
    return cli.finish("changing", args.command, lambda: run(args.store, args.out, n_jobs=args.n_jobs, **common),
                      lambda: analyse(args.store, args.out, seed=args.seed, **common))


if __name__ == "__main__":
    raise SystemExit(main())
