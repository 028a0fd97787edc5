"""A tuning's objective: a value per run, and a trial's value from its runs.

The value of a run (``hydra.sweeper.objective``) is one of ``forage.measures.QUANTITIES`` at the
read-out time ``hydra.sweeper.until`` (net_energy with ``energy_per_item``, efficiency,
delivered, robot_seconds_out, the nest's energy at the end, its dry share), computed from the
store by ``forage.measures.per_run``, or a user function ``package.module:function`` called as
``function(run) -> float`` with ``run`` a ``forage.measures.Run`` (its config, seed, cell and
tables). A trial's value (``hydra.sweeper.combine``) is, by default, the mean over its cells of
the mean over the tuning seeds, the same seeds for every trial (common random numbers); a user
function ``package.module:function`` receives the trial's runs as a DataFrame (``cell``,
``seed``, ``run_id``, ``value``) and returns the trial's value, so it can normalise per cell.
"""
from __future__ import annotations

import importlib
import math
from typing import Callable, Optional

import pandas as pd

from .. import measures
from ..config import ConfigError

DIRECTIONS = ("maximize", "minimize")


def function(key: str, text: str) -> Callable:
    """The function ``package.module:function`` names; ConfigError naming ``key`` if none."""
    module, _, name = text.partition(":")
    if not module or not name:
        raise ConfigError(key, text, "write a built-in name or package.module:function")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise ConfigError(key, text, f"cannot import it: {type(e).__name__}: {e}") from None
    if not callable(fn):
        raise ConfigError(key, text, "not a function")
    return fn


class Objective:
    """``hydra.sweeper.objective``, ``combine``, ``direction``, ``until`` and ``energy_per_item``, checked."""

    def __init__(self, objective: str, combine: str = "mean", direction: Optional[str] = None,
                 until: Optional[float] = None, energy_per_item: Optional[float] = None):
        self.name = objective
        if objective in measures.QUANTITIES:
            self.per_run_fn = None
        else:
            self.per_run_fn = function("hydra.sweeper.objective", objective) if ":" in objective else None
            if self.per_run_fn is None:
                raise ConfigError("hydra.sweeper.objective", objective,
                                  f"valid: {', '.join(measures.QUANTITIES)} or package.module:function")
        self.combine_fn = None if combine == "mean" else function("hydra.sweeper.combine", combine)
        self.direction = direction or measures.QUANTITIES.get(objective, "maximize")
        if self.direction not in DIRECTIONS:
            raise ConfigError("hydra.sweeper.direction", direction, f"valid: {', '.join(DIRECTIONS)}")
        if until is not None and not (math.isfinite(until) and until >= 0):
            raise ConfigError("hydra.sweeper.until", until, "a read-out time in seconds, >= 0")
        if energy_per_item is not None and not math.isfinite(energy_per_item):
            raise ConfigError("hydra.sweeper.energy_per_item", energy_per_item, "must be finite")
        self.until = until
        self.energy_per_item = measures.ENERGY_PER_ITEM if energy_per_item is None else float(energy_per_item)

    def per_run(self, runs: pd.DataFrame) -> pd.Series:
        """The value of each run (``runs``: root, experiment, run_id, seed, cell), by its index."""
        out = pd.Series(float("nan"), index=runs.index, dtype=float)
        for (root, experiment), part in runs.groupby(["root", "experiment"], sort=False):
            if self.per_run_fn is None:
                got = measures.per_run(root, experiment, list(part["run_id"]), self.name, self.until,
                                       self.energy_per_item)
                out[part.index] = got.reindex(part["run_id"]).to_numpy()
            else:
                for i, r in part.iterrows():
                    out[i] = float(self.per_run_fn(measures.Run(root, experiment, r.run_id, int(r.seed), r.cell)))
        return out

    def trial_value(self, runs: pd.DataFrame) -> float:
        """A trial's value from its runs (cell, seed, run_id, value)."""
        if self.combine_fn is not None:
            return float(self.combine_fn(runs[["cell", "seed", "run_id", "value"]].reset_index(drop=True)))
        return float(runs.groupby("cell", sort=False)["value"].mean().mean())

    def better(self, a: float, b: float) -> bool:
        """Whether value ``a`` is better than ``b`` (NaN never is)."""
        if math.isnan(a):
            return False
        return math.isnan(b) or (a > b if self.direction == "maximize" else a < b)
