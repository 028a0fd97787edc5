"""The regime study's design: what the paper leaves unstated, as a space-filling sample of cells.

``run`` (``python -m pipelines.regime run``, ``studies.regime.cli``) builds the design from ``conf/experiment/regime_set1.yaml`` and ``regime_set2.yaml`` (composed
by Hydra, so every value of the paper's Tables is Set I's or Set II's exactly) and simulates it with
``forage.runs.execute`` (the code path of the CLI: validation, mixed batches by shape, every core,
complete runs skipped). Only this subcommand imports the simulator.

The design (``INPUTS``): a scrambled Sobol sequence (``scipy.stats.qmc.Sobol``, seed ``DESIGN_SEED``)
of ``DESIGN_CELLS`` = 64 points in [0, 1)^5, mapped to

- ``robot.speed`` 0.05-0.5 m/s, ``arena.side`` 2-6 m (object density 16 to 1.8 per m^2 with the
  paper's 65 objects) and ``robot.heading_noise`` 0-0.4 rad, continuous (rounded to 1e-3);
- ``swarm.object_radius`` on 4 levels 0.0125-0.05 m and ``timing.dt`` on 2 levels 1/20 and 1/15 s.
  Both fix array shapes or the contact geometry (``Model.shape_key``), so levels keep the design
  to 8 shape groups of 8 cells, each simulated as mixed batches. dt must divide every duration
  and record.every (dt = 1/k s), and one step must not exceed the robot's radius at the fastest
  speed (0.5 m/s x dt <= 0.035 m): 1/15 s is the largest such dt, and the default 0.1 s is
  outside the range (it is valid only below 0.35 m/s).

Cell 0 is the model's defaults (speed 0.1 m/s, 3 m, 0.025 m objects, 0.15 rad, dt 0.1 s: the
config files, not this module); cells 1..64 are the design points in Sobol order (``--cells K``
takes the first K, so a reduced store is part of the full one). Every cell runs seeds
0..``--seeds``-1 for 5 x the paper's duration (Set I 180 s, Set II 300 s, read from set1.yaml and
set2.yaml), with one trajectory sample per paper duration: ``studies.regime.table`` reads each claim
at 1x, 2x and 5x from them (``FACTORS``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import pandas as pd

from ...base import cli, paths
from ...base.compose import compose
from ...base.nested import copy, put

EXPERIMENTS = paths.REGIME_EXPERIMENTS   # regime experiment -> the paper's set
FACTORS = (1, 2, 5)             # read-outs, in multiples of the paper's duration
SPAN = max(FACTORS)             # runs last SPAN x the paper's duration
DESIGN_CELLS = 64
DESIGN_SEED = 11


@dataclass(frozen=True)
class Continuous:
    low: float
    high: float
    decimals: int = 3

    def value(self, u: float) -> float:
        return round(self.low + u * (self.high - self.low), self.decimals)


@dataclass(frozen=True)
class Levels:
    values: tuple

    def value(self, u: float) -> float:
        return float(self.values[min(int(u * len(self.values)), len(self.values) - 1)])


# The unstated quantities, by override key, in the order of the Sobol dimensions.
INPUTS = {
    "robot.speed": Continuous(0.05, 0.5),
    "arena.side": Continuous(2.0, 6.0),
    "robot.heading_noise": Continuous(0.0, 0.4),
    "swarm.object_radius": Levels((0.0125, 0.025, 0.0375, 0.05)),
    "timing.dt": Levels((1 / 20, 1 / 15)),
}


def points(n_cells: int = DESIGN_CELLS) -> pd.DataFrame:
    """The first ``n_cells`` design points: columns cell (1..n) and one per input key."""
    from scipy.stats import qmc

    m = max(6, math.ceil(math.log2(max(n_cells, 1))))
    u = qmc.Sobol(d=len(INPUTS), scramble=True, seed=DESIGN_SEED).random_base2(m)[:n_cells]
    rows = [{"cell": i + 1, **{k: spec.value(x) for (k, spec), x in zip(INPUTS.items(), ui)}} for i, ui in enumerate(u)]
    return pd.DataFrame(rows, columns=["cell", *INPUTS])


def paper_duration(experiment: str) -> float:
    """The paper's duration of the set a regime experiment studies (Tables III, VII)."""
    return float(compose(EXPERIMENTS[experiment])["timing"]["duration"])


def design(root: str, n_cells: int = DESIGN_CELLS, seeds: int = 20, duration: Optional[float] = None) -> list[dict]:
    """Plain config dicts of every run: cell 0 (the defaults) and the first ``n_cells`` design points.

    Args:
        duration: the unit of the read-outs (default: the paper's duration of each set); the
            runs last ``SPAN`` x it, with one trajectory sample per unit.
    """
    out = []
    for name in EXPERIMENTS:
        base = compose(name)
        unit = float(duration) if duration is not None else paper_duration(name)
        if duration is None and not math.isclose(base["timing"]["duration"], SPAN * unit):
            raise ValueError(f"conf/experiment/{name}.yaml: timing.duration {base['timing']['duration']:g} s is not "
                             f"{SPAN} x the paper's {unit:g} s")
        cells = [{}] + points(n_cells).drop(columns="cell").to_dict("records")
        for values in cells:
            for seed in range(seeds):
                d = copy(base)
                for key, v in values.items():
                    put(d, key, v)
                d["timing"]["duration"] = SPAN * unit
                d["record"]["every"] = unit
                d["seed"] = seed
                d["store"]["root"] = str(root)
                out.append(d)
    return out


def run(root: str, n_cells: int = DESIGN_CELLS, seeds: int = 20, duration: Optional[float] = None,
        n_jobs: Optional[int] = None) -> dict:
    """Simulate and store the design (complete runs skipped). Returns counts per status and seconds."""
    from forage import runs
    from forage.config import from_dict

    start = time.perf_counter()
    cfgs = [from_dict(d) for d in design(root, n_cells, seeds, duration)]
    outcomes = runs.execute(cfgs, n_jobs=cli.jobs(n_jobs))
    counts = pd.Series([o.status for o in outcomes]).value_counts().to_dict()
    counts["seconds"] = round(time.perf_counter() - start, 1)
    return counts
