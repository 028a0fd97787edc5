"""The adaptation study's design: its cells, its allocations and the configs of its runs.

The mechanism by which adapting P1 can pay (Labella, Dorigo & Deneubourg 2004, 2006): in a given
environment, interference among the robots out grows with their number, and scarce objects are
shared among more searchers, so each robot-second out yields less; lowering P1 where trips fail
keeps fewer robots out. The design therefore keeps the environment fixed and varies what sets
crowding and scarcity (docs/analysis.md, "When adaptation pays"):

- the paper's Set I in its 3 m square with its 30 + 35 objects (``conf/experiment/adaptation.yaml``,
  composed by Hydra), N = ``N_ROBOTS`` robots, at ``SPEEDS`` (the default 0.1 m/s and 0.3 m/s);
- supply (``SUPPLIES``): the paper's respawn, and ``supply=rate`` at 0.01, 0.05 and 0.25 objects
  per second per type from an empty floor (``supply.initial=0``), scarce to plentiful;
- allocations: ``vdr`` (Algorithm 1) and ``constant`` on the scored seeds 0..``--seeds``-1;
  the response thresholds of ``algorithm=threshold`` (``THRESHOLDS``, composed by Hydra as a group
  choice with the model's defaults: ``threshold_step``, ``threshold_sigmoid``, and
  ``threshold_learn``, the sigmoid response with learning) on the same seeds;
  ``fixed`` at every P1 of ``P1_GRID`` (p_initial = 0.04 among them) on ``--selection-seeds``
  held-out seeds (``SELECTION_SEED`` on), and on the scored seeds at p_initial and at the best
  P1 of each cell and read-out, chosen on the held-out seeds (stage 2 of ``run``);
- every run lasts 5 x the paper's 180 s and is read at 1x and 5x (``FACTORS``) from the same run.

The best fixed P1 maximises the mean net energy E x delivered - robot-seconds out over the
held-out seeds: efficiency alone (items per robot-second out) rises as fewer robots go out, so its
maximum over P1 is the smallest P1 of any grid, not an allocation. The grid's ends are the bounds
of a probability, P1 = 0 (no robot forages: net energy 0, where no foraging pays) and P1 = 1
(every robot out nearly all the time), so the optimum is never outside it; ``gain.parquet`` says
where a bound wins (``best_at_edge``: ``zero``, ``one``) and where the smallest positive P1 does
(``smallest``: the optimum lies between 0 and the next grid value).

Only ``run`` imports the simulator; ``analyse`` reads the store only, through
``pipelines.efficiency``, and writes ``<out>/adaptation/``: ``efficiency.parquet``,
``gain.parquet``, the figures and ``section.md`` ("When adaptation pays" in the report).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from ...base.compose import compose
from ...base.nested import copy

EXPERIMENT = "adaptation"
N_ROBOTS = (2, 5, 10, 15, 25, 40, 60, 80)
SPEEDS = (0.1, 0.3)                       # m/s: the model default, and one faster
SUPPLIES = (("respawn", None), ("rate", 0.01), ("rate", 0.05), ("rate", 0.25))   # rate: objects/s per type
# Fixed P1 per 0.1 s step: both bounds of a probability (0: no robot ever leaves; 1: a robot leaves
# at its first resting step) and mean rests from 2000 s (longer than the run) to 2.5 s (0.04,
# p_initial) and 0.5 s between them.
P1_GRID = (0.0, 0.00005, 0.0002, 0.001, 0.005, 0.02, 0.04, 0.2, 1.0)
ADAPTIVE = ("vdr", "constant")
# algorithm=threshold (docs/model.md sec. 6), the model's defaults but for these overrides. Learning
# goes with the sigmoid response, as in Theraulaz et al. (1998), whose rule forage implements: it
# differs from threshold_sigmoid by learning alone (docs/analysis.md, "When adaptation pays").
THRESHOLDS = {"threshold_step": {"response": "step", "learn": False},
              "threshold_sigmoid": {"response": "sigmoid", "learn": False},
              "threshold_learn": {"response": "sigmoid", "learn": True}}
FACTORS = (1, 5)                          # read-outs, in multiples of the paper's duration
SPAN = max(FACTORS)
SELECTION_SEED = 1000                     # held-out seeds SELECTION_SEED, +1, ...: never scored
SEEDS, SELECTION_SEEDS = 20, 3
BOOTSTRAP = 2000
CELL = ["supply", "supply_rate", "n_robots", "speed", "duration"]
# (allocation, baseline) pairs of gain.parquet, each on both metrics.
COMPARISONS = (("vdr", "fixed_p_initial"), ("vdr", "best_fixed"), ("constant", "fixed_p_initial"),
               ("constant", "best_fixed"), ("fixed_p_initial", "best_fixed")) + tuple(
    (t, b) for t in THRESHOLDS for b in ("best_fixed", "vdr"))
METRICS = {"efficiency": "ratio", "net_energy": "difference"}
COLUMNS = ["run_id", "experiment", "t", "factor", "supply", "supply_rate", "n_robots", "speed", "duration", "rule",
           "p1_fixed", "seed", "role", "delivered", "robot_seconds_out", "robot_seconds_searching",
           "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item",
           # The nest's energy (analyses.efficiency.dry_risk), added with algorithm=threshold.
           "nest_energy", "dry_fraction", "first_dry_s", "nest_sample_s"]


# ---------------------------------------------------------------------------------------------
# The design


def _config(base: dict, root: str, n: int, speed: float, supply, rule: str, p1: Optional[float], seed: int,
            unit: float) -> dict:
    d = copy(base)
    d["swarm"]["robots"] = n
    d["robot"]["speed"] = speed
    name, rate = supply
    if name == "rate":
        d["supply"] = {"name": "rate", "rate": rate, "initial": 0}
    lv = d["algorithm"]["leave"]
    if rule not in THRESHOLDS:      # a threshold config has no P1: composed as it is
        lv["rule"] = rule
    if p1 is not None:
        # A fixed P1 outside the VDR's bounds widens them (the fixed rule never reads them), so
        # P1 = p_initial is exactly Set I's config with rule=fixed.
        lv["p_initial"] = p1
        lv["p_min"], lv["p_max"] = min(lv["p_min"], p1), max(lv["p_max"], p1)
    d["timing"]["duration"] = SPAN * unit
    d["seed"] = seed
    d["store"]["root"] = str(root)
    return d


class Design:
    """The cells and the allocations of the study; ``stage1`` and ``stage2`` give the run configs."""

    def __init__(self, root: str, seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS,
                 n_robots: Sequence[int] = N_ROBOTS, speeds: Sequence[float] = SPEEDS, supplies=SUPPLIES,
                 grid: Sequence[float] = P1_GRID, unit: Optional[float] = None):
        self.base = compose(EXPERIMENT)
        self.bases = {name: _compose_threshold(choice) for name, choice in THRESHOLDS.items()}
        self.unit = float(unit) if unit is not None else self.base["timing"]["duration"] / SPAN
        self.root, self.seeds, self.selection = str(root), range(seeds), range(SELECTION_SEED, SELECTION_SEED + selection_seeds)
        self.n_robots, self.speeds, self.supplies, self.grid = list(n_robots), list(speeds), list(supplies), list(grid)
        self.p_initial = float(self.base["algorithm"]["leave"]["p_initial"])
        if self.p_initial not in self.grid:
            raise ValueError(f"P1 grid {self.grid} must contain p_initial {self.p_initial}")

    def cells(self):
        return [(n, v, s) for s in self.supplies for v in self.speeds for n in self.n_robots]

    def _make(self, cell, rule, p1, seeds):
        n, v, s = cell
        base = self.bases.get(rule, self.base)
        return [_config(base, self.root, n, v, s, rule, p1, seed, self.unit) for seed in seeds]

    def stage1(self) -> list[dict]:
        """Adaptive rules, response thresholds and fixed P1 = p_initial on the scored seeds; the grid
        on the held-out ones."""
        out = []
        for cell in self.cells():
            for rule in ADAPTIVE + tuple(THRESHOLDS):
                out += self._make(cell, rule, None, self.seeds)
            out += self._make(cell, "fixed", self.p_initial, self.seeds)
            for p1 in self.grid:
                out += self._make(cell, "fixed", p1, self.selection)
        return out

    def stage2(self, best: pd.DataFrame) -> list[dict]:
        """The best fixed P1 of each cell and read-out (``select``) on the scored seeds."""
        out = []
        for cell in self.cells():
            n, v, (name, rate) = cell
            hit = best[cell_rows(best, {"n_robots": n, "speed": v, "supply": name, "supply_rate": rate})]
            for p1 in sorted(set(hit["best_p1"])):
                out += self._make(cell, "fixed", float(p1), self.seeds)
        return out


def cell_rows(frame: pd.DataFrame, key: dict) -> pd.Series:
    """Rows of ``frame`` at the cell ``key`` (a null supply rate matches null)."""
    m = pd.Series(True, index=frame.index)
    for k, v in key.items():
        if k == "supply":
            m &= frame[k] == v
        elif v is None or (isinstance(v, float) and math.isnan(v)):
            m &= frame[k].isna()
        else:
            m &= np.isclose(frame[k].astype(float), float(v))
    return m


def _compose_threshold(choice: dict) -> dict:
    """The study's config with ``algorithm=threshold`` and ``choice`` (``THRESHOLDS``) as Hydra
    composes them on the command line."""
    return compose(EXPERIMENT, "algorithm=threshold", *(f"algorithm.threshold.{k}={str(v).lower()}" for k, v in choice.items()))


def threshold_allocation(th: dict) -> str:
    """The name in ``THRESHOLDS`` of a stored ``algorithm.threshold``; ValueError for any other."""
    for name, choice in THRESHOLDS.items():
        if all(th.get(k) == v for k, v in choice.items()):
            return name
    raise ValueError(f"algorithm.threshold {th} is none of the study's allocations {list(THRESHOLDS)}")
