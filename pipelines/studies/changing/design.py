"""The changing environments study's design: its schedules, its allocations and the configs of its runs.

Every run is the adaptation study's Set I arena (``conf/experiment/adaptation.yaml``, 3 m, 30 + 35
objects) at 0.1 m/s with ``supply=rate`` from an empty floor, relabelled ``experiment=changing``,
``DURATION`` s long, recorded every 10 s, with one of ``schedules()`` (docs/model.md sec. 7):

- ``switch_<N>_<period>``: the supply per type switching ``PLENTIFUL`` <-> ``SCARCE``, plentiful
  first, every ``period`` s (``PERIODS``: below, near and above the VDR's settling time, a median
  605 s in the stationary study) at N = 60 (crowded) and 10 (uncrowded);
- ``shrink_<a>_<b>``, ``grow_<a>_<b>``: the group going from a to b robots at ``CHANGE_AT`` s
  (failures; joins from a pool of the larger), at a constant ``GROUP_RATE``.

Allocations (``ALLOCATIONS``), each on the scored seeds 0..``seeds``-1:

- ``best_fixed``: one fixed P1 for the whole schedule, the grid value of the adaptation study
  (``P1_GRID``) of the highest mean energy on the held-out seeds ``SELECTION_SEED``.. (``grid``),
  per accounting;
- ``oracle``: each phase's stationary best fixed P1 (the adaptation study's, for the phase's N and
  supply, per accounting), switched at the true change times with ``algorithm.leave.schedule``;
- ``vdr``: the paper's parameters; ``vdr_generalist``, ``threshold_step_generalist``,
  ``threshold_sigmoid_generalist``: the generalist settings (``generalist.settings``): the VDR's
  per accounting, the thresholds' only with a resting cost (their stimulus is the nest's energy:
  without a resting cost it never grows), scored under both accountings from the same runs.

``labelled`` gives every run of the design with its labels (schedule, allocation, accounting, role)
and its run id, computed from the config as the store computes it, so the analysis finds each run
by rebuilding the design: nothing but the store is read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import pandas as pd

from forage.config import config_hash, from_dict
from forage.measures import ACCOUNTINGS

from ...base.compose import compose
from ...base.nested import copy
from ..adaptation.design import P1_GRID, SELECTION_SEED

EXPERIMENT = "changing"
BASE = "adaptation"                       # conf/experiment/adaptation.yaml: Set I in its 3 m arena
DURATION = 2400.0                         # s: 16 phases of 150 s, 4 of 600 s, 2 of 1200 s
SPEED = 0.1
PLENTIFUL, SCARCE = 0.25, 0.01            # objects/s per type: the adaptation study's extremes
PERIODS = (150.0, 600.0, 1200.0)          # s: below, near and above the VDR's settling time (605 s)
SWITCH_N = (60, 10)                       # crowded, uncrowded
GROUPS = ((80, 40), (10, 5), (40, 80), (5, 10))   # (before, after) at CHANGE_AT
CHANGE_AT = 1200.0
GROUP_RATE = 0.05
SEEDS, SELECTION_SEEDS = 20, 3
ALLOCATIONS = ("best_fixed", "oracle", "vdr", "vdr_generalist", "threshold_step_generalist",
               "threshold_sigmoid_generalist")
# allocation -> the generalist family of generalist.settings
GENERALIST = {"vdr_generalist": "vdr", "threshold_step_generalist": "threshold_step",
              "threshold_sigmoid_generalist": "threshold_sigmoid"}
THRESHOLD_ACCOUNTING = "resting_cost"     # the one accounting the thresholds run (and are tuned) under
LABELS = ["schedule", "allocation", "accounting", "role", "seed", "run_id"]


@dataclass(frozen=True)
class Phase:
    start: float
    end: float
    n_robots: int
    rate: float


@dataclass(frozen=True)
class Schedule:
    """One changing environment: the group (``pool`` robots, ``group`` a swarm.schedule or None) and
    the supply (``supply`` a supply.schedule, [[t, rate], ...], the first at 0) over ``duration`` s."""

    name: str
    kind: str                 # "switch" or "group"
    pool: int
    supply: tuple
    group: Optional[tuple] = None
    duration: float = DURATION
    phases: tuple = field(init=False, compare=False)

    def __post_init__(self):
        times = sorted({float(t) for t, _ in self.supply} | {float(t) for t, _ in (self.group or ())})
        ends = times[1:] + [self.duration]

        def at(entries, t, default):
            v = default
            for ti, x in entries:
                if ti <= t:
                    v = x
            return v

        object.__setattr__(self, "phases", tuple(
            Phase(a, b, int(at(self.group or (), a, self.pool)), float(at(self.supply, a, None)))
            for a, b in zip(times, ends)))

    @property
    def changes(self) -> list[float]:
        """The change times (the starts of every phase but the first)."""
        return [p.start for p in self.phases[1:]]

    def apply(self, d: dict) -> dict:
        """The config ``d`` (a copy) in this environment."""
        d = copy(d)
        d["swarm"]["robots"] = self.pool
        d["swarm"]["schedule"] = [[float(t), int(n)] for t, n in self.group] if self.group else None
        rates = [r for _, r in self.supply]
        if len(self.supply) == 1:
            d["supply"] = {"name": "rate", "rate": float(rates[0]), "initial": 0, "schedule": None}
        else:
            d["supply"] = {"name": "rate", "rate": None, "initial": 0,
                           "schedule": [[float(t), float(r)] for t, r in self.supply]}
        d["timing"]["duration"] = float(self.duration)
        return d


def schedules(duration: float = DURATION, periods: Sequence[float] = PERIODS, switch_n: Sequence[int] = SWITCH_N,
              groups: Sequence[tuple] = GROUPS, change_at: float = CHANGE_AT, group_rate: float = GROUP_RATE,
              plentiful: float = PLENTIFUL, scarce: float = SCARCE) -> dict[str, Schedule]:
    """The study's schedules by name (module docstring); every argument must leave a change inside the run."""
    out = {}
    for n in switch_n:
        for period in periods:
            if not 0 < period < duration:
                raise ValueError(f"period {period:g} s must be > 0 and < the duration ({duration:g} s)")
            entries, t, k = [], 0.0, 0
            while t < duration - 1e-9:
                entries.append((round(t, 6), plentiful if k % 2 == 0 else scarce))
                t, k = t + period, k + 1
            out[f"switch_{n}_{period:g}"] = Schedule(f"switch_{n}_{period:g}", "switch", int(n), tuple(entries),
                                                     None, duration)
    if not 0 < change_at < duration:
        raise ValueError(f"change_at {change_at:g} s must be > 0 and < the duration ({duration:g} s)")
    for a, b in groups:
        name = f"{'shrink' if b < a else 'grow'}_{a}_{b}"
        out[name] = Schedule(name, "group", max(a, b), ((0.0, group_rate),), ((0.0, a), (change_at, b)), duration)
    return out


def check_names(kind: str, names: Sequence[str], known: Sequence[str]) -> None:
    """ValueError naming the unknown ``kind`` names in ``names`` (and the known ones)."""
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown {kind} {', '.join(map(repr, bad))}: known are {', '.join(known)}")


class Design:
    """The schedules and the allocations; ``grid``, ``scored`` and ``labelled`` give the run configs."""

    def __init__(self, root: str, seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS,
                 schedules_: Optional[dict[str, Schedule]] = None, allocations: Sequence[str] = ALLOCATIONS,
                 grid: Sequence[float] = P1_GRID):
        self.root = str(root)
        self.schedules = dict(schedules_ if schedules_ is not None else schedules())
        check_names("allocation", allocations, ALLOCATIONS)
        if "best_fixed" not in allocations or "oracle" not in allocations:
            raise ValueError(f"allocations {list(allocations)} must hold best_fixed and oracle (every comparison's reference)")
        self.allocations = list(allocations)
        self.seeds, self.selection = range(seeds), range(SELECTION_SEED, SELECTION_SEED + selection_seeds)
        self.grid = [float(p) for p in grid]
        self._bases: dict[tuple, dict] = {}

    def base(self, overrides: Sequence[str] = ()) -> dict:
        key = tuple(overrides)
        if key not in self._bases:
            d = compose(BASE, *overrides)
            d["experiment"] = EXPERIMENT
            d["robot"]["speed"] = SPEED
            d["store"]["root"] = self.root
            self._bases[key] = d
        return self._bases[key]

    def _fixed(self, s: Schedule, p1, seed: int) -> dict:
        """Fixed P1 (a number) or a per-phase P1 (a list, one per phase of ``s``) switched at the phases' starts."""
        d = s.apply(self.base())
        lv = d["algorithm"]["leave"]
        lv["rule"] = "fixed"
        if isinstance(p1, (list, tuple)):
            lv["schedule"] = [[float(ph.start), float(p)] for ph, p in zip(s.phases, p1)]
        else:
            # As in the adaptation study: a fixed P1 outside the VDR's bounds widens them (never read).
            lv["p_initial"] = float(p1)
            lv["p_min"], lv["p_max"] = min(lv["p_min"], float(p1)), max(lv["p_max"], float(p1))
        d["seed"] = int(seed)
        return d

    def _setting(self, s: Schedule, overrides: Sequence[str], seed: int) -> dict:
        d = s.apply(self.base(overrides))
        d["seed"] = int(seed)
        return d

    def grid_rows(self) -> list[tuple[dict, dict]]:
        """(labels, config) of the fixed-P1 grid on the held-out seeds, every schedule."""
        return [({"schedule": name, "allocation": "grid", "accounting": "", "role": "selection", "p1": p1},
                 self._fixed(s, p1, seed)) for name, s in self.schedules.items() for p1 in self.grid for seed in self.selection]

    def scored_rows(self, best: dict, oracle: dict, settings: dict) -> list[tuple[dict, dict]]:
        """(labels, config) of every allocation on the scored seeds.

        Args:
            best: (schedule, accounting) -> the best fixed P1 (``metrics.select``).
            oracle: (schedule, accounting) -> the P1 of each phase (``metrics.oracle_p1``).
            settings: ``generalist.settings(out)``, (family, accounting) -> overrides.
        """
        rows = []
        for name, s in self.schedules.items():
            for alloc in self.allocations:
                for acc in ACCOUNTINGS:
                    lab = {"schedule": name, "allocation": alloc, "accounting": acc, "role": "scored"}
                    if alloc == "best_fixed":
                        make = lambda seed: self._fixed(s, best[(name, acc)], seed)
                        lab["p1"] = best[(name, acc)]
                    elif alloc == "oracle":
                        # The same P1 in every phase is that fixed P1 (the run of best_fixed, if it chose it too).
                        p = [float(x) for x in oracle[(name, acc)]]
                        make = lambda seed, p=p: self._fixed(s, p[0] if len(set(p)) == 1 else p, seed)
                        lab["p1"] = tuple(oracle[(name, acc)])
                    elif alloc == "vdr":
                        make = lambda seed: self._setting(s, (), seed)
                    else:
                        family = GENERALIST[alloc]
                        key = (family, acc) if family == "vdr" else (family, THRESHOLD_ACCOUNTING)
                        if key not in settings:
                            raise KeyError(f"generalist.settings has no setting {key} (it has {sorted(settings)})")
                        make = lambda seed, o=tuple(settings[key]): self._setting(s, o, seed)
                    rows += [({**lab}, make(seed)) for seed in self.seeds]
        return rows


def labelled(rows: list[tuple[dict, dict]]) -> pd.DataFrame:
    """``LABELS`` (+ p1) of design rows, the run id computed from each config (forage.config.config_hash)."""
    out = []
    for lab, d in rows:
        out.append({**lab, "seed": int(d["seed"]), "run_id": config_hash(from_dict(d))})
    return pd.DataFrame(out)
