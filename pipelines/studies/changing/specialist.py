"""Specialists: the VDR and the thresholds tuned per cell, the rule at its best (issue 29, item 3).

On ``CELLS`` (crowded N = 80 and uncrowded N = 10; scarce, 0.01 objects/s at 0.3 m/s, where foraging
still pays, and plentiful, 0.25/s at 0.1 m/s), each family of ``FAMILIES`` is tuned on that cell
alone (``tunings``, run by ``generalist.tune``: the same search space, trials and seeds as the generalists, the
``resting_cost`` accounting only: the thresholds need it, and one accounting halves the cost),
scored there on the scored seeds (``experiment=specialist``) and compared with the cell's best
fixed P1 (``table``): does the rule at its best reach the oracle, and was the VDR's p_min
(the paper's 0.002) the limit?
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from ...base.load import MissingData
from . import objective
from .families import chosen, configs_of, single_duration, tune_dir

log = logging.getLogger(__name__)
FAMILIES = ("vdr", "threshold_step", "threshold_sigmoid")
ACCOUNTING = "resting_cost"
TUNE, SCORE = "specialist_tune", "specialist"
CELLS = ((80, 0.3, "rate", 0.01), (10, 0.3, "rate", 0.01), (80, 0.1, "rate", 0.25), (10, 0.1, "rate", 0.25))
PAPER_P_MIN = 0.002                                   # Table IV


def name(family: str, cell: str) -> str:
    """The tuning's folder name: ``specialist-<family>-<cell's values>``."""
    values = "-".join(o.split("=", 1)[1] for o in cell.split() if not o.startswith("supply.initial"))
    return f"specialist-{family}-{values}"


def tuned(out) -> list[tuple[str, str]]:
    """(family, cell) of every specialist tuning in ``tune_dir(out)`` (its folder and trials.parquet)."""
    found = []
    for path in sorted(tune_dir(out).glob("specialist-*/trials.parquet")):
        family = next((f for f in FAMILIES if path.parent.name.startswith(f"specialist-{f}-")), None)
        cell = pd.read_parquet(path, columns=["cell"])["cell"].iat[0]
        if family is not None and path.parent.name == name(family, cell):
            found.append((family, cell))
    if not found:
        raise MissingData(f"no specialist tuning in {tune_dir(out)}; run: python -m pipelines.changing run")
    return found


def folders(out) -> list[Path]:
    return [tune_dir(out) / name(f, c) for f, c in tuned(out)]


def tunings(refs: pd.DataFrame, cells: Sequence = CELLS, families: Sequence[str] = FAMILIES) -> list[tuple]:
    """The specialist tunings, as ``families.tune_many`` takes them: ``(name, family, ACCOUNTING,
    [cell], duration, TUNE)`` for each family of ``families`` on each cell of ``cells`` (``refs``:
    ``objective.references``). A cell whose gap is <= 0 under ``ACCOUNTING`` (no foraging pays:
    nothing to tune for, no share) is left out with a warning, and ``table`` has no row of it; a cell
    without held-out grid runs is an error (MissingData)."""
    duration = single_duration(refs)
    got = []
    for c in cells:
        cell = objective.cell_overrides(*c)
        r = refs[(refs["cell"] == cell) & (refs["accounting"] == ACCOUNTING)]
        if r.empty:
            raise MissingData(f"specialist cell {cell!r}: no held-out grid runs of the adaptation study; run: "
                              f"python -m pipelines.adaptation run")
        if not bool(r["gap_positive"].iat[0]):
            log.warning("changing: specialist cell %r left out: its gap is <= 0 under %s (best fixed P1 0)", cell, ACCOUNTING)
            continue
        got += [(name(f, cell), f, ACCOUNTING, [cell], duration, TUNE) for f in families]
    return got


def scored_rows(root, out, refs: pd.DataFrame, seeds: int) -> list:
    """(labels, config) of every specialist on its cell and the scored seeds 0..seeds-1."""
    pairs = list(tuned(out))
    every = configs_of(SCORE, {(f, cell): (chosen(tune_dir(out) / name(f, cell)), [cell]) for f, cell in pairs},
                       single_duration(refs), root)
    rows = []
    for f, cell in pairs:
        base = every[(f, cell)][cell]
        rows += [({"family": f, "tuned_under": ACCOUNTING, "cell": cell, "seed": s, "role": "scored"},
                  dict(base, seed=s)) for s in range(seeds)]
    return rows


def parameters(folder: Path) -> dict:
    """The chosen parameters of a tuning (its trials.parquet), key -> value, and its tuning and held-out scores."""
    t = pd.read_parquet(folder / "trials.parquet")
    c = t[t["chosen"]]
    skip = {"trial", "state", "cell", "seed", "role", "value", "score", "run_id", "reason", "direction", "chosen"}
    got = {k: c[k].iat[0] for k in t.columns if k not in skip}
    got["tuning_score"] = float(c.loc[c["role"] == "tuning", "score"].iat[0])
    held = c.loc[c["role"] == "held_out", "score"]
    got["held_out_score"] = float(held.iat[0]) if len(held) else np.nan
    return got


def table(root, out, seeds: int, seed: int = 0, adaptation: Optional[tuple] = None) -> pd.DataFrame:
    """specialist.parquet: per family and cell, the share of the gap with its interval, the comparison
    with the cell's best fixed P1 (difference of mean net', interval, Mann-Whitney, Holm across the
    cells of a family, verdict), the chosen parameters, and for the VDR whether its p_min lies below
    the paper's 0.002 and how it compares with the best fixed P1 (``p_min_over_best_p1``).
    ``adaptation``: ``objective.adaptation_fixed(root)`` if the caller has read it already."""
    fixed, refs = adaptation or objective.adaptation_fixed(root)
    duration = single_duration(refs)
    runs = objective.readouts(root, objective.with_ids(scored_rows(root, out, refs, seeds)), SCORE)
    oracle = objective.oracle(root, fixed, refs, seeds)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 293]))
    rows = []
    for (f, cell), x in runs.groupby(["family", "cell"], sort=True):
        r = refs[(refs["cell"] == cell) & (refs["accounting"] == ACCOUNTING)].iloc[0]
        o = oracle[(oracle["accounting"] == ACCOUNTING) & (oracle["cell"] == cell)]
        if o.empty:
            raise MissingData(f"cell {cell!r}: no scored runs of its best fixed P1; run: python -m pipelines.changing run")
        nx, no = objective.net(x, ACCOUNTING), objective.net(o, ACCOUNTING)
        share = objective.compare(nx, no, rng, "ratio")
        vs = objective.compare(nx, no, rng)
        p = parameters(tune_dir(out) / name(f, cell))
        row = {"family": f, "accounting": ACCOUNTING, **{k: r[k] for k in objective.CELL}, "cell": cell,
               "best_p1": r["best_p1"], "runs": len(x), "net_energy": nx.mean(), "net_energy_oracle": no.mean(),
               "energy": objective.energy(x, ACCOUNTING, r["n_robots"], duration).mean(),
               "energy_oracle": objective.energy(o, ACCOUNTING, r["n_robots"], duration).mean(),
               "share": share["estimate"], "share_low": share["low"], "share_high": share["high"],
               "vs_oracle_difference": vs["estimate"], "vs_oracle_low": vs["low"], "vs_oracle_high": vs["high"],
               "vs_oracle_p": vs["p"], "tuning_score": p.pop("tuning_score"), "held_out_score": p.pop("held_out_score"),
               "parameters": ", ".join(f"{k.rsplit('.', 1)[-1] if not k.endswith('.1') else 'range_high'}={v}"
                                       for k, v in p.items() if pd.notna(v))}
        if f == "vdr":
            p_min = float(p["algorithm.leave.p_min"])
            row.update(p_min=p_min, p_min_paper=PAPER_P_MIN, p_min_below_paper=p_min < PAPER_P_MIN,
                       p_min_over_best_p1=p_min / r["best_p1"] if r["best_p1"] > 0 else np.nan)
        rows.append(row)
    return objective.verdicts(pd.DataFrame(rows), "vs_oracle", ["family"])
