"""Does adaptation pay? Efficiency of the learning rules against non-adaptive baselines (beyond the paper).

    python -m pipelines.baselines run --store outputs/store [--seeds 20] [--n-robots 5 10 15 25 40]
    python -m pipelines.baselines analyse --store outputs/store [--out outputs/baselines] [--energy-per-item 100]

``run`` builds the design from ``conf/experiment/baselines_set1.yaml`` and ``baselines_set2.yaml``
(composed by Hydra, so they are Set I and Set II exactly) and simulates it with
``forage.runs.execute`` (the code path of the CLI: validation, batches by shape, every core,
complete runs skipped):

- Set I (``baselines_set1``): ``algorithm.leave.rule`` = ``vdr``, ``constant``, ``fixed``;
- Set II (``baselines_set2``): ``algorithm.assign`` = ``proportional``, ``uniform`` (P1 by the VDR);
- each at two *cells*: ``default`` (``robot.speed`` = 0.1, the model default) and ``fast``
  (``robot.speed`` = 0.3, where Set I shows task allocation on the sensitivity map);
- each at N = 5, 10, 15, 25, 40 robots at the paper's density (N = 15: 30 + 35 objects, a 3 m
  square, a 0.3 m nest): objects round(30 N/15), round(35 N/15); arena side and nest radius
  times sqrt(N/15), so objects, robots and nest area per arena area are those of the paper.

Only this subcommand imports the simulator; ``analyse`` reads the store only.

``analyse`` writes, in ``--out``:

- ``efficiency.parquet`` (and ``.csv``): one row per run: run_id, experiment, cell, rule
  (``algorithm.leave.rule``), assign (``algorithm.assign``; null for Set I, which has no types),
  variant (rule for Set I, ``vdr/<assign>`` for Set II), n_robots, seed, and at the run's full
  duration, as defined and computed by ``analyses.efficiency``: delivered (delivering
  ``arrive`` events, = delivered_1 + delivered_2), robot_seconds_out (per robot, from each
  ``leave`` to the next ``arrive``, or to the run's end), robot_seconds_searching and
  robot_seconds_returning (its two parts, split at the ``pickup_success`` or ``timeout``),
  efficiency = delivered / robot_seconds_out (items per robot-second outside: already a
  per-robot rate), net_energy = E delivered - robot_seconds_out (robot-seconds), energy_per_item.
- ``summary.csv``: per (experiment, variant, cell, n_robots): runs, mean efficiency and its
  95 % run-bootstrap interval (``BOOTSTRAP`` resamples of the runs, seeded).
- ``verdicts.md`` / ``.parquet`` / ``.csv``: per comparison and (cell, N), a one-sided
  Mann-Whitney U test over runs that the first variant's efficiency is higher; ``reproduced``
  when p < ``ALPHA`` (the claim "adaptation increases efficiency over a fixed P1" is the row
  ``vdr > fixed``; ``constant > fixed`` beside it; in Set II the claim "the paper's proportional
  assignment beats a fair coin" is the row ``vdr/proportional > vdr/uniform``).
- ``efficiency.png``: mean efficiency against N per variant, one panel per (experiment, cell),
  seaborn's 95 % bootstrap interval over runs.

E (``--energy-per-item``, default ``ENERGY_PER_ITEM`` = 100 robot-seconds per item) follows the
energy convention of the ARGoS foraging example; ``analyses.efficiency`` gives its derivation.
net_energy > 0: the items repaid the time spent outside.
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

from ..analyses.efficiency import ENERGY_PER_ITEM
from ..analyses.efficiency import read as read_efficiency
from ..base import cli, files, plotting, text
from ..base.compose import compose
from ..base.load import MissingData
from ..base.nested import copy, put
from ..stats.bootstrap import mean_ci
from ..stats.pvalues import ALPHA

log = logging.getLogger(__name__)

EXPERIMENTS = ("baselines_set1", "baselines_set2")
N_ROBOTS = (5, 10, 15, 25, 40)
CELLS = {"default": 0.1, "fast": 0.3}          # robot.speed (m/s); the model default is 0.1
VARIANTS = {"baselines_set1": ("algorithm.leave.rule", ("vdr", "constant", "fixed")),
            "baselines_set2": ("algorithm.assign", ("proportional", "uniform"))}
# The paper's density at N = 15 (Tables I, V; arena/square.yaml).
PAPER_N, PAPER_OBJECTS, PAPER_SIDE, PAPER_NEST = 15, (30, 35), 3.0, 0.3
BOOTSTRAP = 2000
COMPARISONS = (("baselines_set1", "vdr", "fixed"), ("baselines_set1", "constant", "fixed"),
               ("baselines_set2", "vdr/proportional", "vdr/uniform"))
COLUMNS = ["run_id", "experiment", "cell", "rule", "assign", "variant", "n_robots", "seed", "delivered",
           "robot_seconds_out", "robot_seconds_searching", "robot_seconds_returning", "efficiency", "net_energy",
           "energy_per_item"]


def scaled(n: int) -> dict:
    """Swarm and arena values of N robots at the paper's density (objects and areas scale with N)."""
    f = n / PAPER_N
    return {"swarm": {"robots": n, "objects": [round(k * f) for k in PAPER_OBJECTS]},
            "arena": {"side": PAPER_SIDE * math.sqrt(f), "nest_radius": PAPER_NEST * math.sqrt(f)}}


def design(root: str, seeds: int, n_robots: Sequence[int] = N_ROBOTS, duration: Optional[float] = None) -> list[dict]:
    """Plain config dicts of every run of the design (composed from the experiment files)."""
    out = []
    for name in EXPERIMENTS:
        base = compose(name)
        key, values = VARIANTS[name]
        for value in values:
            for speed in CELLS.values():
                for n in n_robots:
                    for seed in range(seeds):
                        d = copy(base)
                        for group, vals in scaled(n).items():
                            d[group].update(vals)
                        put(d, key, value)
                        d["robot"]["speed"] = speed
                        d["seed"] = seed
                        d["store"]["root"] = str(root)
                        if duration is not None:
                            d["timing"]["duration"] = float(duration)
                        out.append(d)
    return out


def run(root: str, seeds: int, n_robots: Sequence[int] = N_ROBOTS, duration: Optional[float] = None,
        n_jobs: Optional[int] = None) -> dict:
    """Simulate and store the design (complete runs skipped). Returns counts per status."""
    from forage import runs
    from forage.config import from_dict

    cfgs = [from_dict(d) for d in design(root, seeds, n_robots, duration)]
    outcomes = runs.execute(cfgs, n_jobs=cli.jobs(n_jobs))
    counts = pd.Series([o.status for o in outcomes]).value_counts().to_dict()
    log.info("baselines: %s runs in %s", counts, root)
    return counts


def efficiency(root, energy_per_item: float = ENERGY_PER_ITEM) -> pd.DataFrame:
    """One row per complete run of the baselines experiments (``COLUMNS``), at its full duration.

    Raises:
        MissingData: no run of either experiment in the store, or a corrupt or incomplete run.
    """
    frames = []
    for name in EXPERIMENTS:
        try:
            df = read_efficiency(root, name, energy_per_item=energy_per_item)
        except MissingData as e:
            raise MissingData(f"{e}; for the baselines' whole design: python -m pipelines.baselines run --store {root}") from e
        cfg = [json.loads(c) for c in df["config"]]
        df["cell"] = [next((k for k, v in CELLS.items() if math.isclose(v, c["robot"]["speed"])),
                           f"speed={c['robot']['speed']}") for c in cfg]
        df["rule"] = [c["algorithm"]["leave"]["rule"] for c in cfg]
        # Set I (the original algorithm) has no object types, hence no assignment.
        df["assign"] = [c["algorithm"]["assign"] if c["algorithm"]["name"] == "modified" else None for c in cfg]
        df["variant"] = np.where(df["assign"].isna(), df["rule"], df["rule"] + "/" + df["assign"].fillna(""))
        frames.append(df)
    df = pd.concat(frames, ignore_index=True)
    return df[COLUMNS].sort_values(["experiment", "variant", "cell", "n_robots", "seed"]).reset_index(drop=True)


def summarise(eff: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """Mean efficiency with a 95 % percentile bootstrap interval over runs, per variant, cell and N."""
    rows = []
    for (exp, var, cell, n), g in eff.groupby(["experiment", "variant", "cell", "n_robots"]):
        x = g["efficiency"].dropna().to_numpy()
        ci = mean_ci(x, rng, BOOTSTRAP)
        rows.append({"experiment": exp, "variant": var, "cell": cell, "n_robots": n, "runs": len(x),
                     "efficiency": ci["estimate"], "ci_low": ci["low"], "ci_high": ci["high"],
                     "net_energy": g["net_energy"].mean()})
    return pd.DataFrame(rows)


def verdicts(eff: pd.DataFrame, alpha: float = ALPHA) -> pd.DataFrame:
    """Per comparison (a > b) and (cell, N): one-sided Mann-Whitney U over runs of the efficiency."""
    rows = []
    for exp, a, b in COMPARISONS:
        e = eff[eff["experiment"] == exp]
        for (cell, n), g in e.groupby(["cell", "n_robots"]):
            x = g.loc[g["variant"] == a, "efficiency"].dropna().to_numpy()
            y = g.loc[g["variant"] == b, "efficiency"].dropna().to_numpy()
            p = float(sps.mannwhitneyu(x, y, alternative="greater").pvalue) if len(x) and len(y) else np.nan
            rows.append({"experiment": exp, "comparison": f"{a} > {b}", "cell": cell, "n_robots": int(n),
                         "runs_a": len(x), "runs_b": len(y), "mean_a": x.mean() if len(x) else np.nan,
                         "mean_b": y.mean() if len(y) else np.nan,
                         "ratio": x.mean() / y.mean() if len(x) and len(y) else np.nan, "p_value": p,
                         "verdict": "reproduced" if p < alpha else "not reproduced"})
    return pd.DataFrame(rows)


def plot(eff: pd.DataFrame):
    """Efficiency against N per variant; one panel per (experiment, cell); 95 % CI over runs."""
    import seaborn as sns

    grid = sns.relplot(data=eff.dropna(subset=["efficiency"]), x="n_robots", y="efficiency", hue="variant",
                       style="variant", row="experiment", col="cell", kind="line", markers=True,
                       errorbar=("ci", 95), n_boot=BOOTSTRAP, seed=0, height=3.2, aspect=1.3,
                       facet_kws={"sharey": False})
    grid.set_axis_labels("robots N (paper's density)", "items per robot-second outside")
    grid.figure.suptitle("Efficiency of the learning rules and their baselines (mean, 95 % CI over runs)", y=1.02)
    return grid.figure


def _markdown(v: pd.DataFrame, energy_per_item: float) -> str:
    lines = ["# Baselines: does adaptation increase efficiency?", "",
             f"One-sided Mann-Whitney U over runs, efficiency = delivered / robot-seconds outside; "
             f"reproduced when p < {ALPHA}. net energy with E = {energy_per_item:g} robot-seconds per item "
             f"is in efficiency.parquet.", "",
             *text.markdown_table(
                 ("comparison", "cell", "N", "runs", "mean a", "mean b", "a / b", "p", "verdict"),
                 [(r.comparison, r.cell, str(r.n_robots), f"{r.runs_a}+{r.runs_b}", f"{r.mean_a:.5f}", f"{r.mean_b:.5f}",
                   f"{r.ratio:.3f}", f"{r.p_value:.3g}", r.verdict) for r in v.itertuples()])]
    return "\n".join(lines) + "\n"


def analyse(root, out, energy_per_item: float = ENERGY_PER_ITEM, seed: int = 0) -> dict:
    """Write efficiency, summary, verdicts and the figure to ``out``; return the output paths."""
    out = Path(out)
    eff = efficiency(root, energy_per_item)
    v = verdicts(eff)
    paths = {"efficiency": files.write_parquet(eff, out / "efficiency.parquet")}
    files.write_csv(eff, out / "efficiency.csv")
    paths["summary"] = files.write_csv(summarise(eff, np.random.default_rng(np.random.SeedSequence([seed, 0]))),
                                       out / "summary.csv")
    files.write_parquet(v, out / "verdicts.parquet")
    files.write_csv(v, out / "verdicts.csv")
    paths["verdicts"] = files.write_text(out / "verdicts.md", _markdown(v, energy_per_item))
    paths["figure"] = plotting.save(plot(eff), out / "efficiency.png")
    log.info("baselines: %d runs analysed into %s", len(eff), out)
    return paths


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap, r, a = cli.study_parser("python -m pipelines.baselines", __doc__.split("\n")[0],
                                "efficiency table, verdicts and figure from the store")
    r.add_argument("--seeds", type=int, default=20)
    r.add_argument("--n-robots", type=int, nargs="+", default=list(N_ROBOTS))
    r.add_argument("--duration", type=float, default=None, help="timing.duration (s); default: the paper's")
    a.add_argument("--out", default="outputs/baselines")
    a.add_argument("--energy-per-item", type=float, default=ENERGY_PER_ITEM,
                   help="E, robot-seconds outside repaid by one item (default: %(default)s, ARGoS foraging example)")
    cli.add_seed(a, help="seed of the bootstrap")
    args = ap.parse_args(argv)
    cli.setup_logging()
    return cli.finish("baselines", args.command,
                  lambda: run(args.store, args.seeds, args.n_robots, args.duration, args.n_jobs),
                  lambda: analyse(args.store, args.out, args.energy_per_item, args.seed))


if __name__ == "__main__":
    raise SystemExit(main())
