"""``python -m pipelines``: every analysis of the paper from the results store, or a check of it.

    python -m pipelines --store outputs/store --out outputs [--experiments set1 set2] [--seed 0] [--skip-corrupt]
    python -m pipelines --out outputs --check [--experiments set1 set2]

The first form loads each experiment (all of them before anything is written, so a store
lacking one, or holding an incomplete or corrupt run, fails at once, exit status 2, naming what
is wrong; ``--skip-corrupt`` leaves corrupt runs out with a warning instead), writes the summaries and
tables under ``analysis/``, the figures under ``figures/`` and the report under ``report/``.
The second verifies that every figure, summary key and report file exists (exit status 1 and
a list of what is missing otherwise). Neither form judges the paper: verdicts are in the report.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Optional, Sequence

from .base import cli, paths
from .base.load import load
from .report import check, figures, page, summary

log = logging.getLogger("pipelines.cli")
DEFAULT_EXPERIMENTS = ("set1", "set2")


def run(store, out, experiments: Sequence[str] = DEFAULT_EXPERIMENTS, seed: int = 0, skip_corrupt: bool = False) -> dict:
    """Load, summarise, plot and report every experiment. Returns experiment -> summary path.

    Raises:
        MissingData: the store lacks an experiment or has an incomplete one, or (unless
            ``skip_corrupt``) a corrupt one.
    """
    experiments = list(experiments)
    loaded = {e: load(store, e, skip_corrupt=skip_corrupt) for e in experiments}
    env = paths.environment_source(experiments)
    written = {}
    for e, exp in loaded.items():
        log.info("analysing %s (%d runs)", e, exp.n_runs)
        s = summary.build(exp, seed, with_environment=(e == env))
        written[e] = summary.write(s, out)
        for kind, path in figures.draw(exp, s, out).items():
            log.info("figure %s: %s", kind, path)
    for path in page.write(out, experiments):
        log.info("report: %s", path)
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines", description=__doc__.split("\n")[0].strip("`: "))
    ap.add_argument("--store", type=Path, help=f"{cli.STORE_HELP}; not needed with --check")
    ap.add_argument("--out", type=Path, default=Path("outputs"), help="output root (figures/, analysis/, report/)")
    ap.add_argument("--experiments", nargs="+", default=list(DEFAULT_EXPERIMENTS), help="experiment names (default: set1 set2)")
    cli.add_seed(ap, help="seed of the analysis' Monte-Carlo tests and jitters")
    ap.add_argument("--check", action="store_true", help="only verify that every output exists; exit 1 if not")
    ap.add_argument("--regime", action="store_true",
                    help="with --check: also require the regime study's outputs (regime/, the report section)")
    ap.add_argument("--skip-corrupt", action="store_true",
                    help="leave out runs whose files fail their checksums (warned about) instead of failing")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    cli.setup_logging(logging.INFO if args.verbose else logging.WARNING, "%(name)s: %(message)s")
    log.setLevel(logging.INFO)
    if args.check:
        found = check.problems(args.out, args.experiments, regime=args.regime)
        for p in found:
            log.error("missing: %s", p)
        log.info("check of %s for %s: %s", args.out, ", ".join(args.experiments),
                 f"{len(found)} problem(s)" if found else "every figure, summary key and report file is present")
        return 1 if found else 0
    if args.store is None:
        ap.error("--store is required (unless --check)")

    def work() -> int:
        run(args.store, args.out, args.experiments, args.seed, skip_corrupt=args.skip_corrupt)
        found = check.problems(args.out, args.experiments)
        for p in found:
            log.error("missing after the run: %s", p)
        return 1 if found else 0

    return cli.guarded("python -m pipelines", work)


if __name__ == "__main__":
    raise SystemExit(main())
