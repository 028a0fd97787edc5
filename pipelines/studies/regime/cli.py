"""Where the paper's claims hold: a regime study over what the paper leaves unstated (beyond the paper).

    python -m pipelines.regime run --store outputs/store [--cells 64] [--seeds 20] [--paper-duration D]
    python -m pipelines.regime analyse --store outputs/store [--out outputs]

``run`` simulates the design (``studies.regime.design``); ``analyse`` writes ``<out>/regime/``:
``cells.parquet`` (``studies.regime.table``), the figures and ``regime.json`` / ``section.md``
(``studies.regime.section``), which the report shows as "Where the paper's claims hold".
"""
from __future__ import annotations

import logging
import time
from typing import Optional, Sequence

from ...base import cli, files, paths
from . import section, table
from .design import DESIGN_CELLS, EXPERIMENTS, run

log = logging.getLogger(__name__)


def analyse(root, out, seed: int = 0, n_jobs: Optional[int] = None) -> dict:
    """cells.parquet, the figures, regime.json and section.md in ``<out>/regime``; returns the paths."""
    d = paths.regime_dir(out)
    start = time.perf_counter()
    cells = table.table(root, list(EXPERIMENTS), seed=seed, n_jobs=cli.jobs(n_jobs))
    written = {"cells": files.write_parquet(cells, d / "cells.parquet")}
    written.update(section.write(cells, d, seed=seed))
    log.info("regime: %d rows analysed into %s in %.1f s", len(cells), d, time.perf_counter() - start)
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap, r, a = cli.study_parser("python -m pipelines.regime", __doc__.split("\n")[0],
                                "cells table, figures and the report section from the store")
    r.add_argument("--cells", type=int, default=DESIGN_CELLS, help="design points besides the default cell (0: defaults only)")
    r.add_argument("--seeds", type=int, default=20)
    r.add_argument("--paper-duration", type=float, default=None,
                   help="unit of the read-outs in s (default: the paper's, 180 s and 300 s); runs last 5 x it")
    a.add_argument("--out", default="outputs", help="output root; writes <out>/regime/")
    cli.add_seed(a)
    cli.add_n_jobs(a)
    args = ap.parse_args(argv)
    cli.setup_logging(quiet_forage=True)   # one line per run written is too many here
    if args.command == "run" and (args.cells < 0 or args.seeds < 1):
        ap.error(f"--cells must be >= 0 and --seeds >= 1 (got {args.cells}, {args.seeds})")
    return cli.finish("regime", args.command,
                  lambda: run(args.store, args.cells, args.seeds, args.paper_duration, args.n_jobs),
                  lambda: analyse(args.store, args.out, args.seed, args.n_jobs))


if __name__ == "__main__":
    raise SystemExit(main())
