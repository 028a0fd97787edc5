"""The paper's classification rules, as pure functions on robot tables.

- Forager (paper Sec. V-A): in each run, a robot whose final P1 is above the midpoint of that
  run's minimum and maximum final P1. A run where every robot has the same P1 has no forager.
- Observed preference (paper Sec. V-B, Figure 8): in each run, a robot is a ``loafer`` when both
  final P_obj-1 and P_obj-2 are below the midpoints of that run's min and max of each;
  otherwise ``type1`` when P_obj-1 > P_obj-2, else ``type2`` (ties go to type 2, the paper's
  "otherwise").
- Expected preference from capabilities (the three regions of Figure 8): ``loafer`` when both
  capabilities are below 0.5; otherwise ``type1`` when capability_1 > capability_2, else
  ``type2``.

Inputs are DataFrames with one row per robot and a run key column (``run_id`` by default).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

CLASSES = ("loafer", "type1", "type2")
CAPABILITY_SPLIT = 0.5


def midpoint(values: pd.Series, by) -> pd.Series:
    """Per-row midpoint (min + max) / 2 of ``values`` within the row's group ``by`` (a Series, or a
    list of them)."""
    g = values.groupby(by, sort=False)
    return (g.transform("min") + g.transform("max")) / 2


def foragers(robots: pd.DataFrame, column: str = "p1_final", run="run_id") -> pd.Series:
    """Boolean Series: the robot's ``column`` is strictly above its run's midpoint (the paper's
    forager rule, Sec. V-A). ``run``: the column(s) of a group, e.g. ``["run_id", "step"]`` to
    apply the rule at every sampled time."""
    keys = [robots[c] for c in ([run] if isinstance(run, str) else run)]
    return robots[column] > midpoint(robots[column], keys if len(keys) > 1 else keys[0])


def forager_counts(robots: pd.DataFrame, column: str = "p1_final", run: str = "run_id") -> pd.DataFrame:
    """One row per run (ordered by seed): seed, run key, number of foragers."""
    f = foragers(robots, column, run).rename("forager")
    df = pd.concat([robots[["seed", run]], f], axis=1)
    out = df.groupby(run, sort=False).agg(seed=("seed", "first"), foragers=("forager", "sum")).reset_index()
    return out.sort_values(["seed", run], kind="stable").reset_index(drop=True)[["seed", run, "foragers"]]


def observed_preference(robots: pd.DataFrame, run: str = "run_id") -> pd.Series:
    """Class of each robot from its final P_obj-1, P_obj-2 (paper Sec. V-B, Figure 8)."""
    p1, p2 = robots["pobj1_final"], robots["pobj2_final"]
    loafer = (p1 < midpoint(p1, robots[run])) & (p2 < midpoint(p2, robots[run]))
    cls = np.where(loafer, "loafer", np.where(p1 > p2, "type1", "type2"))
    return pd.Series(cls, index=robots.index, name="observed")


def expected_preference(robots: pd.DataFrame) -> pd.Series:
    """Class each robot is expected to take from its capabilities (Figure 8's regions)."""
    c1, c2 = robots["capability_1"], robots["capability_2"]
    loafer = (c1 < CAPABILITY_SPLIT) & (c2 < CAPABILITY_SPLIT)
    cls = np.where(loafer, "loafer", np.where(c1 > c2, "type1", "type2"))
    return pd.Series(cls, index=robots.index, name="expected")


def preference_ties(robots: pd.DataFrame, run: str = "run_id") -> int:
    """Robots that are not loafers and have P_obj-1 == P_obj-2 (classed type 2 by the rule)."""
    return int(((observed_preference(robots, run) != "loafer") & (robots["pobj1_final"] == robots["pobj2_final"])).sum())
