"""The normalised score of the generalist and specialist tunings: the share of each cell's gap.

For any allocation, with the nest's costs of an accounting (``forage.measures.ACCOUNTINGS``: e per
item, c_r resting, c_o out), E_a - E_none = e delivered - (c_o - c_r) out, E_none = -c_r active
being the energy of a swarm where nobody forages. So the **share of the gap** from nobody
foraging to the cell's best fixed P1,

    (E_a - E_none) / (E_best - E_none) = net'_a / net'_best,

is the ratio of ``net_energy`` at E' = e / (c_o - c_r) (``ENERGY_PER_ITEM``: 100 without a
resting cost, 133.3 with one): 1 at the best fixed P1, 0 where nobody forages, negative below
it. A cell whose gap is <= 0 (the best fixed P1 is 0: no foraging pays) has no share; it is left
out of the training set and reported apart (``gap_positive`` false), never divided by.

``references(root)`` reads the adaptation study's P1 grid (``pipelines.studies.adaptation``: its
held-out seeds ``SELECTION_SEED``.., at the full duration) and, per cell and accounting, chooses
the best P1 again (the grid value of the highest mean net'; for ``no_resting_cost`` the study's own
choice) with its mean net' there, ``reference``. ``write_references`` writes one accounting's
references where ``combine`` finds them.

``combine`` is the tuner's ``hydra.sweeper.combine`` (``pipelines.studies.changing.objective:combine``):
it receives a trial's runs (cell, seed, run_id, value = net' of each run, the tuner's objective
``net_energy`` with ``hydra.sweeper.energy_per_item`` = E') and returns the mean over the cells of
the mean share over the seeds. It reads the references from the Parquet file named by the
environment variable ``REFERENCES_ENV`` (``FORAGE_CHANGING_REFERENCES``; columns ``cell``, the
cell's overrides as in ``hydra.sweeper.over``, and ``reference``), which the caller sets for the
tuning's process (``generalist.tune``); a cell missing there, or with a reference <= 0, is an error
(the trial fails with its reason, the tuning goes on).
"""
from __future__ import annotations

import json
import math
import operator
import os
from functools import lru_cache
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from forage import store
from forage.config import config_hash, from_dict
from forage.measures import ACCOUNTINGS

from ...analyses import efficiency
from ...base.load import MissingData
from ...stats import bootstrap, pvalues
from ...stats.pvalues import ALPHA
from ..adaptation import gain as adaptation_gain
from ..adaptation.design import EXPERIMENT as ADAPTATION, SELECTION_SEED, SPAN, Design

REFERENCES_ENV = "FORAGE_CHANGING_REFERENCES"
# The label of the best fixed P1 runs the adaptation study lacks (``oracle_rows``): the generalists' scoring.
ORACLE_EXPERIMENT = "generalist"
BOOTSTRAP = 2000
ENERGY_PER_ITEM = {name: c.energy_per_item / (c.cost_out - c.cost_resting) for name, c in ACCOUNTINGS.items()}
CELL = ["n_robots", "speed", "supply", "supply_rate"]
REFERENCE_COLUMNS = ["accounting", *CELL, "cell", "duration", "energy_per_item", "best_p1", "reference",
                     "gap_positive", "grid_points"]


def cell_overrides(n_robots: int, speed: float, supply: str, supply_rate: Optional[float]) -> str:
    """A cell of the adaptation design as the tuner's ``hydra.sweeper.over`` writes it (one string)."""
    head = f"swarm.robots={int(n_robots)} robot.speed={float(speed)!r}"
    if supply == "respawn":
        return f"{head} supply=respawn"
    return f"{head} supply=rate supply.rate={float(supply_rate)!r} supply.initial=0"


def net(frame: pd.DataFrame, accounting: str) -> pd.Series:
    """net' = E' delivered - robot-seconds out of each row (``ENERGY_PER_ITEM`` of the accounting)."""
    return ENERGY_PER_ITEM[accounting] * frame["delivered"].astype(float) - frame["robot_seconds_out"].astype(float)


def share(values, reference) -> np.ndarray:
    """The share of the gap of each value (net'), NaN where the reference (the best's net') is <= 0."""
    ref = np.asarray(reference, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ref > 0, np.asarray(values, float) / np.where(ref > 0, ref, 1.0), np.nan)


def fixed_runs(root) -> pd.DataFrame:
    """The adaptation study's fixed-P1 runs at the full duration (``adaptation.gain.table``, factor 5):
    the grid on the held-out seeds (role ``selection``) and the scored seeds (role ``scored``)."""
    try:
        runs = store.read(root, "runs", filters=[("experiment", "==", ADAPTATION)], columns=["run_id", "config"], strict=True)
    except store.StoreError as e:
        raise MissingData(f"experiment '{ADAPTATION}' in {root}: {e}") from e
    fixed = [r for r, c in zip(runs["run_id"], runs["config"]) if json.loads(c)["algorithm"]["leave"]["rule"] == "fixed"
             and json.loads(c)["algorithm"]["name"] != "threshold"]
    if not fixed:
        raise MissingData(f"store {root} has no fixed-P1 runs of experiment '{ADAPTATION}'; make them with: "
                          f"python -m pipelines.adaptation run --store {root}")
    eff = adaptation_gain.table(root, run_ids=fixed)
    return eff[(eff["factor"] == SPAN) & (eff["rule"] == "fixed")].reset_index(drop=True)


def references(root, fixed: Optional[pd.DataFrame] = None) -> pd.DataFrame:
    """``REFERENCE_COLUMNS``: per accounting and cell of the adaptation study, the best fixed P1 on its
    held-out seeds (``SELECTION_SEED``..) at the full duration, its mean net' there (``reference``)
    and whether the gap is positive (best P1 > 0 and reference > 0). Ties go to the smaller P1."""
    fixed = fixed_runs(root) if fixed is None else fixed
    sel = fixed[fixed["seed"] >= SELECTION_SEED]
    if sel.empty:
        raise MissingData(f"store {root}: no held-out runs of the adaptation study's P1 grid; make them with: "
                          f"python -m pipelines.adaptation run --store {root}")
    rows = []
    for accounting in ACCOUNTINGS:
        s = sel.assign(value=net(sel, accounting))
        for key, g in s.groupby(CELL, dropna=False, sort=True):
            means = g.groupby("p1_fixed")["value"].mean().sort_index()
            best = float(means.idxmax())
            ref = float(means.max())
            cell = dict(zip(CELL, key))
            rate = None if cell["supply"] == "respawn" else float(cell["supply_rate"])
            rows.append({"accounting": accounting, **cell, "supply_rate": rate,
                         "cell": cell_overrides(cell["n_robots"], cell["speed"], cell["supply"], rate),
                         "duration": float(g["duration"].max()), "energy_per_item": ENERGY_PER_ITEM[accounting],
                         "best_p1": best, "reference": ref, "gap_positive": bool(best > 0 and ref > 0),
                         "grid_points": len(means)})
    return pd.DataFrame(rows, columns=REFERENCE_COLUMNS)


def write_references(refs: pd.DataFrame, accounting: str, folder) -> Path:
    """One accounting's references (``cell``, ``reference``, ...) as ``<folder>/references-<accounting>.parquet``."""
    path = Path(folder) / f"references-{accounting}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    refs[refs["accounting"] == accounting].reset_index(drop=True).to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path


@lru_cache(maxsize=8)
def _read(path: str, mtime: float) -> dict:
    ref = pd.read_parquet(path, columns=["cell", "reference"])
    return dict(zip(ref["cell"], ref["reference"].astype(float)))


def reference_map(path: Optional[str] = None) -> dict:
    """cell -> reference, from ``path`` or the file ``REFERENCES_ENV`` names."""
    path = path or os.environ.get(REFERENCES_ENV)
    if not path:
        raise RuntimeError(f"the environment variable {REFERENCES_ENV} names no references file "
                           f"(objective.write_references writes it; generalist.tune sets it)")
    return _read(str(path), os.path.getmtime(path))


def combine(runs: pd.DataFrame) -> float:
    """A trial's value: the mean over its cells of the mean over seeds of net' / the cell's reference.

    Args:
        runs: the tuner's frame of the trial's runs (cell, seed, run_id, value = net' at E').
    Raises:
        KeyError: a cell without a reference; ValueError: a cell whose reference is <= 0.
    """
    refs = reference_map()
    shares = []
    for cell, part in runs.groupby("cell", sort=True):
        if cell not in refs:
            raise KeyError(f"no reference for cell {cell!r} in {os.environ.get(REFERENCES_ENV)}")
        ref = refs[cell]
        if not (math.isfinite(ref) and ref > 0):
            raise ValueError(f"cell {cell!r}: reference {ref} <= 0 (no foraging pays): not a training cell")
        shares.append(float(part["value"].mean()) / ref)
    return float(np.mean(shares))


def compare(x, y, rng: np.random.Generator, how: str = "difference", n_boot: int = BOOTSTRAP) -> dict:
    """``how`` (difference or ratio) of the means of runs ``x`` and ``y`` with its 95 % run-bootstrap
    interval (``stats.bootstrap.two_sample_bootstrap_ci``) and a two-sided Mann-Whitney p (1 where the
    samples are equal, NaN where one is empty), as the adaptation study's ``gain``."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not (len(x) and len(y)):
        return {"estimate": math.nan, "low": math.nan, "high": math.nan, "p": math.nan}
    ci = bootstrap.two_sample_bootstrap_ci(x, y, operator.truediv if how == "ratio" else operator.sub, rng, n_boot)
    return {"estimate": ci["estimate"], "low": ci["low"], "high": ci["high"], "p": pvalues.mann_whitney(x, y)}


def verdicts(frame: pd.DataFrame, prefix: str, by: Sequence[str], alpha: float = ALPHA) -> pd.DataFrame:
    """``<prefix>_p_holm`` (Holm across the rows of each group ``by``: the cells of one comparison) and
    ``<prefix>_verdict``: higher / lower (adjusted p < alpha, by the sign of the estimate) or no difference."""
    out = frame.copy()
    out[f"{prefix}_p_holm"] = np.nan
    for _, part in out.groupby(list(by), sort=False):
        idx = part.index
        p = out.loc[idx, f"{prefix}_p"].to_numpy(float)
        ok = np.isfinite(p)
        adj = np.full(len(p), np.nan)
        adj[ok] = pvalues.holm(p[ok])
        out.loc[idx, f"{prefix}_p_holm"] = adj
    sig = out[f"{prefix}_p_holm"] < alpha
    up = out[f"{prefix}_difference"] > 0
    out[f"{prefix}_verdict"] = np.where(out[f"{prefix}_p"].isna(), "", np.where(sig & up, "higher",
                                        np.where(sig, "lower", "no difference")))
    return out


def adaptation_fixed(root) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(the adaptation study's fixed-P1 runs at the full duration with their ``cell`` string, ``references``)."""
    fixed = fixed_runs(root)
    fixed["cell"] = [cell_overrides(n, v, s, None if s == "respawn" else r) for n, v, s, r in
                     fixed[["n_robots", "speed", "supply", "supply_rate"]].itertuples(index=False)]
    return fixed, references(root, fixed)


def with_ids(rows: list) -> pd.DataFrame:
    """The labels of design rows (labels, config) with each run's id, as the store computes it."""
    return pd.DataFrame([{**lab, "run_id": config_hash(from_dict(d))} for lab, d in rows])


def readouts(root, ids: pd.DataFrame, experiment: str) -> pd.DataFrame:
    """``ids`` (labels and run_id) with each run's delivered and robot-seconds out at its full duration
    (``analyses.efficiency.read``). Raises MissingData naming the command that makes missing runs."""
    if ids.empty:
        return ids.assign(delivered=pd.Series(dtype=float), robot_seconds_out=pd.Series(dtype=float))
    try:
        e = efficiency.read(root, experiment, list(ids["run_id"]))
    except MissingData as err:
        raise MissingData(f"{err} (these runs: python -m pipelines.changing run)") from err
    return ids.merge(e[["run_id", "delivered", "robot_seconds_out"]], on="run_id", validate="many_to_one")


def oracle_rows(root, refs: pd.DataFrame, fixed: pd.DataFrame, seeds: int, experiment: str = ORACLE_EXPERIMENT) -> list:
    """(labels, config) of the best fixed P1 of each cell and accounting on the scored seeds 0..seeds-1
    where the adaptation study has not run it (its stage 2 chose for ``no_resting_cost`` only): the
    study's own stage 2 config (``adaptation.design.Design.stage2``) labelled ``experiment``."""
    scored = fixed[fixed["seed"] < seeds]
    missing = [r for _, r in refs.drop_duplicates(["cell", "best_p1"]).iterrows()
               if set(scored.loc[(scored["cell"] == r["cell"]) & (scored["p1_fixed"] == r["best_p1"]), "seed"])
               != set(range(seeds))]
    if not missing:
        return []
    durations = sorted(set(refs["duration"]))
    design = Design(root, seeds=seeds, unit=float(durations[0]) / SPAN)
    rows = []
    for r in missing:
        for d in design.stage2(pd.DataFrame([r])):
            d["experiment"] = experiment
            rows.append(({"family": "oracle", "tuned_under": "", "cell": r["cell"], "seed": int(d["seed"]),
                          "role": "oracle", "p1": float(r["best_p1"])}, d))
    return rows


def oracle(root, fixed: pd.DataFrame, refs: pd.DataFrame, seeds: int, experiment: str = ORACLE_EXPERIMENT) -> pd.DataFrame:
    """The runs of each cell's best fixed P1 per accounting on the scored seeds: the adaptation study's,
    else those of ``oracle_rows`` in ``experiment``. Columns: accounting, cell, best_p1, seed,
    delivered, robot_seconds_out."""
    rows = oracle_rows(root, refs, fixed, seeds, experiment)
    extra = readouts(root, with_ids(rows), experiment) if rows else pd.DataFrame(
        columns=["cell", "p1", "seed", "delivered", "robot_seconds_out"])
    cols = ["cell", "p1_fixed", "seed", "delivered", "robot_seconds_out"]
    pool = pd.concat([fixed.loc[fixed["seed"] < seeds, cols], extra.rename(columns={"p1": "p1_fixed"})[cols]],
                     ignore_index=True).drop_duplicates(["cell", "p1_fixed", "seed"])
    got = refs[["accounting", "cell", "best_p1"]].merge(pool, left_on=["cell", "best_p1"], right_on=["cell", "p1_fixed"])
    return got.drop(columns="p1_fixed")


def energy(frame: pd.DataFrame, accounting: str, n_robots, duration: float) -> pd.Series:
    """The nest's energy E(T) - E0 under the accounting, (c_o - c_r) net' - c_r N T (a constant group)."""
    c = ACCOUNTINGS[accounting]
    return (c.cost_out - c.cost_resting) * net(frame, accounting) - c.cost_resting * n_robots * duration
