"""When does adaptation pay? The VDR and response thresholds against the best fixed allocation, with crowding and object supply (beyond the paper).

    python -m pipelines.adaptation run --store outputs/store [--seeds 20] [--selection-seeds 3]
    python -m pipelines.adaptation analyse --store outputs/store [--out outputs] [--energy-per-item 100]

The design, its cells and allocations: ``studies.adaptation.design``; the efficiency table, the
best fixed P1 and the gains: ``studies.adaptation.gain``; the figures and the report section:
``studies.adaptation.section``.
"""
from __future__ import annotations

import logging
import time
from typing import Optional, Sequence

import pandas as pd

from ...analyses import efficiency
from ...base import cli, files, paths, plotting
from ...base.compose import compose
from .design import CELL, EXPERIMENT, N_ROBOTS, SEEDS, SELECTION_SEEDS, SPAN, SPEEDS, SUPPLIES, THRESHOLDS, Design
from .gain import dry, gain, select, settle_times, table
from .section import plot_efficiency, plot_map, section, supply_order, tidy

log = logging.getLogger(__name__)


def run(root: str, seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS, n_robots=N_ROBOTS, speeds=SPEEDS,
        supplies=SUPPLIES, unit: Optional[float] = None, n_jobs: Optional[int] = None,
        energy_per_item: float = efficiency.ENERGY_PER_ITEM) -> dict:
    """Stage 1 (adaptive rules, response thresholds, p_initial, the grid on held-out seeds), the selection of the best
    fixed P1 from the store, stage 2 (the best P1 on the scored seeds). Complete runs are skipped."""
    from forage import runs
    from forage.config import from_dict

    start = time.perf_counter()
    design = Design(root, seeds, selection_seeds, n_robots, speeds, supplies, unit=unit)
    jobs = cli.jobs(n_jobs)
    first = runs.execute([from_dict(d) for d in design.stage1()], n_jobs=jobs)
    ids = [o.run_id for o in first if o.status in ("done", "skipped")]
    best = select(table(root, energy_per_item, run_ids=ids))
    second = runs.execute([from_dict(d) for d in design.stage2(best)], n_jobs=jobs)
    counts = pd.Series([o.status for o in first + second]).value_counts().to_dict()
    counts["seconds"] = round(time.perf_counter() - start, 1)
    return counts


def analyse(root, out, energy_per_item: float = efficiency.ENERGY_PER_ITEM, seed: int = 0) -> dict:
    """efficiency.parquet, gain.parquet, dry.parquet, the figures and section.md in ``<out>/adaptation``."""
    d = paths.adaptation_dir(out)
    start = time.perf_counter()
    eff = table(root, energy_per_item)
    p_initial = float(compose(EXPERIMENT)["algorithm"]["leave"]["p_initial"])
    best = select(eff)
    g = gain(eff, p_initial, seed=seed, best=best)
    settle = settle_times(root, eff)
    g = g.merge(settle[CELL + ["settle_s"]], on=CELL, how="left")
    dry_ = dry(eff, best, p_initial)
    written = {"efficiency": files.write_parquet(eff, d / "efficiency.parquet"), "gain": files.write_parquet(g, d / "gain.parquet"),
               "dry": files.write_parquet(dry_, d / "dry.parquet")}
    t = tidy(eff, best, p_initial)
    for metric in ("efficiency", "net_energy", "dry_fraction"):
        name = {"dry_fraction": "dry"}.get(metric, metric)
        written[f"{name}_figure"] = plotting.save(plot_efficiency(t, metric, SPAN), d / f"{name}.png")
    written["map"] = plotting.save(plot_map(g, supply_order(eff)), d / "map.png")
    for name in THRESHOLDS:
        written[f"map_{name}"] = plotting.save(plot_map(g, supply_order(eff), name), d / f"map_{name}.png")
    written["section"] = files.write_text(d / "section.md", section(g, settle, eff["duration"].max() / SPAN, dry_))
    log.info("adaptation: %d rows analysed into %s in %.1f s", len(eff), d, time.perf_counter() - start)
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap, r, a = cli.study_parser("python -m pipelines.adaptation", __doc__.split("\n")[0],
                                "efficiency, gain, figures and the report section from the store")
    r.add_argument("--seeds", type=int, default=SEEDS, help="scored seeds per allocation and cell")
    r.add_argument("--selection-seeds", type=int, default=SELECTION_SEEDS, help="held-out seeds of the P1 grid")
    r.add_argument("--n-robots", type=int, nargs="+", default=list(N_ROBOTS))
    r.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS))
    r.add_argument("--supplies", nargs="+", default=None,
                   help="respawn and/or rate:R (objects/s per type); default: respawn rate:0.01 rate:0.05 rate:0.25")
    r.add_argument("--paper-duration", type=float, default=None, help="unit of the read-outs in s (default 180); runs last 5 x it")
    for p in (r, a):
        p.add_argument("--energy-per-item", type=float, default=efficiency.ENERGY_PER_ITEM,
                       help="E, robot-seconds out repaid by one item (default: %(default)s)")
    a.add_argument("--out", default="outputs", help="output root; writes <out>/adaptation/")
    cli.add_seed(a, help="seed of the bootstrap")
    args = ap.parse_args(argv)
    cli.setup_logging(quiet_forage=True)
    supplies = SUPPLIES
    if args.command == "run" and args.supplies:
        try:
            supplies = [("respawn", None) if s == "respawn" else ("rate", float(s.split(":", 1)[1])) for s in args.supplies]
        except (IndexError, ValueError):
            ap.error(f"--supplies: give respawn or rate:R, got {args.supplies}")
    return cli.finish("adaptation", args.command,
                  lambda: run(args.store, args.seeds, args.selection_seeds, args.n_robots, args.speeds, supplies,
                              args.paper_duration, args.n_jobs, args.energy_per_item),
                  lambda: analyse(args.store, args.out, args.energy_per_item, args.seed))


if __name__ == "__main__":
    raise SystemExit(main())
