"""The cells table of the regime study: one row per experiment, cell and read-out time.

``table(root, experiments)`` lists each regime experiment of the store as its cells
(``load.cell_list``: the runs that differ only in the seed), reads one cell at a time (in the
worker that computes it, so peak memory is set by the largest cell, not by the store), stops every cell at 1x, 2x and 5x the
paper's duration (``Experiment.until``: the runs a shorter duration would have stored) and
computes, per (cell, t), with the functions of the report:

- the inputs, one column per override key of ``design.INPUTS`` (every cell has them, cell 0
  included), and ``runs``, ``run_ids``;
- ``trips_per_robot`` (mean over robots of the trips started by t, ``leave`` events) and
  ``mean_q`` (delivered trips / finished trips, pooled over the cell: deliveries over
  deliveries plus search time-outs, the outcomes of the P1 rule);
- per learned probability q (``p1``; ``pobj1``, ``pobj2`` in Set II) from ``analyses.streaks``:
  ``q_outcomes_per_robot`` (mean), ``q_success`` (the success fraction of those outcomes),
  ``q_longest_success`` / ``q_longest_failure`` (longest streak of any robot),
  ``q_streak_needed_success`` / ``q_streak_needed_failure`` (the streak that takes the rule from
  p_initial to p_max / p_min, by replaying the rule: ``rule_replay.needed_streak``), the fractions of
  robots whose longest streak is that long (``q_reach_max``, ``q_reach_min``), and
  ``q_replay_error`` (largest difference between a robot's outcomes replayed through the rule
  and its stored value at t: 0 when the log and the samples agree);
- per learned probability the two-peaks statistics of ``allocation.summarise`` and the range
  guard: ``q_at_min``, ``q_at_max`` (fraction of robots at a bound), ``q_bc``, ``q_dip_p``
  (jittered), ``q_span``;
- ``forager_gof_p``, ``forager_p_hat``, ``forager_dispersion`` (``foragers.binomial``: the
  paper's midpoint rule, Monte-Carlo GoF) and the equivalence test that decides the binomial
  verdict (``stats.equivalence``, the report's margin): ``forager_d_low``, ``forager_d_high``
  (D's 90 % interval), ``forager_smallest_margin``, ``forager_equivalence_p`` (TOST),
  ``forager_difference_p``, ``forager_decision`` (equivalent, different, undecided, undefined);
  ``kappa``, ``kappa_p``, ``recall_<class>``
  (``preference.summarise``, Set II);
- ``<id>_verdict`` for every claim id of ``verdicts.specs`` (``task_allocation``,
  ``subtask_type1``, ``subtask_type2``, ``binomial_foragers``, ``preferences``), from
  ``verdicts.verdict``, the report's own rule; null where a claim does not apply (Set I has no
  sub-tasks or preferences). These are raw verdicts per cell: the Holm adjustment of the report
  is over its family of 7 claims, and a map of hundreds of cells is descriptive, not a family
  of tests. No power is computed per cell (the report's claims have it): a cell's binomial
  verdict carries its interval and smallest margin instead, which say how far it is from deciding.

Every Monte-Carlo test draws from its own stream ``SeedSequence([seed, experiment, cell, factor,
statistic])``, so a cell's numbers do not depend on which other cells are in the store or on
the order they are computed in.
"""
from __future__ import annotations

import logging
import math
import multiprocessing
from concurrent import futures
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from ...analyses import allocation, foragers, preference, streaks
from ...base.compose import compose
from ...base.load import Cell, Experiment, MissingData, cell_list
from ...base.nested import get
from ...report import verdicts
from ...stats import bimodality, rule_replay
from . import design

log = logging.getLogger(__name__)

STREAMS = {"p1": 1, "pobj1": 2, "pobj2": 3, "foragers": 4, "preference": 5}
CLAIMS = verdicts.CLAIM_IDS


def inputs(config: dict) -> dict:
    """The regime's inputs of a model config, by override key."""
    return {k: float(get(config, k)) for k in design.INPUTS}


def cell_ids(configs: Sequence[dict], defaults: dict, n_design: int) -> list[int]:
    """Cell number of each config: 0 for the defaults, i for design point i (``design.points``),
    and numbers after the design for configurations it does not hold (warned about)."""
    points = design.points(max(n_design, design.DESIGN_CELLS))
    target = {0: inputs(defaults), **{int(r.cell): {k: float(r[k]) for k in design.INPUTS} for _, r in points.iterrows()}}
    out, extra = [], max(target) + 1
    for c in configs:
        x = inputs(c)
        hit = next((i for i, v in target.items() if all(math.isclose(x[k], v[k], rel_tol=1e-9) for k in x)), None)
        if hit is None:
            log.warning("regime: a configuration outside the design (%s) is cell %d", x, extra)
            hit, extra = extra, extra + 1
        out.append(hit)
    return out


def pooled_success(successes, outcomes) -> float:
    """The success fraction of a cell's outcomes, pooled over its robots (NaN without outcomes)."""
    n = outcomes.sum()
    return float(successes.sum() / n) if n else math.nan


def _rng(seed: int, experiment: int, cell: int, factor: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, experiment, cell, factor, STREAMS[name]]))


def row(exp: Experiment, rng) -> dict:
    """The statistics and verdicts of one cell stopped at one time (the module docstring).

    Args:
        exp: the cell's runs, already stopped (``Experiment.until``).
        rng: ``rng(name)`` -> the Generator of the statistic ``name`` (a key of ``STREAMS``).
    """
    rb = exp.robots
    out = {"runs": exp.n_runs, "run_ids": list(exp.runs["run_id"]), "trips_per_robot": float(rb["trips"].mean()),
           "mean_q": pooled_success(rb["successes"], rb["successes"] + rb["failures"])}
    summaries = {}
    for q in allocation.quantities(exp):
        r = allocation.rule_parameters(exp, q)
        name = streaks.rule_name(exp, q)
        t = streaks.per_robot(exp, q)
        up, down = (rule_replay.needed_streak(name, r["p_initial"], r["p_min"], r["p_max"], r["delta"], s) for s in (True, False))
        out.update({
            f"{q}_outcomes_per_robot": float(t["outcomes"].mean()),
            f"{q}_success": pooled_success(t["outcome_successes"], t["outcomes"]),
            f"{q}_longest_success": int(t["longest_success"].max()), f"{q}_longest_failure": int(t["longest_failure"].max()),
            f"{q}_streak_needed_success": int(up), f"{q}_streak_needed_failure": int(down),
            f"{q}_reach_max": streaks.fraction_reaching(t["longest_success"], up),
            f"{q}_reach_min": streaks.fraction_reaching(t["longest_failure"], down),
            f"{q}_replay_error": float((t["replayed"] - t[f"{q}_final"]).abs().max()),
        })
        s = allocation.summarise(exp, q, rng(q))
        s["span"] = bimodality.relative_span(rb[f"{q}_final"], rb["run_id"], r["p_min"], r["p_max"])
        out.update({f"{q}_at_min": s["at_min"] / s["n"], f"{q}_at_max": s["at_max"] / s["n"],
                    f"{q}_bc": s["bimodality_coefficient"], f"{q}_dip_p": s["dip_pvalue"], f"{q}_span": s["span"]})
        summaries[f"{q}_final"] = s
    _, b = foragers.binomial(exp, rng("foragers"))
    summaries["foragers"] = b
    e = b["equivalence"]
    out.update({"forager_gof_p": b["gof_pvalue"], "forager_p_hat": b["p_hat"], "forager_dispersion": b["dispersion_index"],
                "forager_d_low": e["low"], "forager_d_high": e["high"], "forager_smallest_margin": e["smallest_margin"],
                "forager_equivalence_p": e["pvalue_equivalence"], "forager_difference_p": e["pvalue_difference"],
                "forager_decision": e["decision"]})
    if exp.modified:
        p = preference.summarise(exp, rng("preference"))
        summaries["preference"] = p
        out.update({"kappa": p["kappa"], "kappa_p": p["kappa_pvalue"], **{f"recall_{c}": v for c, v in p["recall"].items()}})
    for cid, *_, kind, key in verdicts.specs(exp.name, exp.modified):
        out[f"{cid}_verdict"] = verdicts.verdict(kind, summaries[key])
    return out


_WORK: list = []   # the work of ``table``, inherited by forked workers (the cells are not pickled)


def _cell_rows(i: int) -> list[dict]:
    handle, e_index, cell, unit, seed = _WORK[i]
    exp = handle.load()           # this cell's rows only: memory is set by the largest cell
    rows = []
    for f in design.FACTORS:
        stopped = exp.until(f * unit)
        rows.append({"experiment": exp.name, "cell": cell, "t": f * unit, "factor": f, **inputs(exp.config),
                     **row(stopped, lambda name: _rng(seed, e_index, cell, f, name))})
    return rows


def unit_of(exp) -> float:
    """The read-out unit of a regime cell (an ``Experiment`` or a ``load.Cell``): its duration /
    ``design.SPAN`` (the paper's duration in a full run; record.every is the same unit)."""
    return float(exp.config["timing"]["duration"]) / design.SPAN


def table(root, experiments: Sequence[str] = tuple(design.EXPERIMENTS), seed: int = 0, n_jobs: Optional[int] = None,
          skip_corrupt: bool = False) -> pd.DataFrame:
    """The cells table of ``experiments`` (the module docstring), sorted by experiment, cell and t.

    Raises:
        MissingData: an experiment has no runs, or an incomplete or corrupt run.
    """
    work = []
    for e_index, name in enumerate(experiments):
        found: list[Cell] = cell_list(root, name, skip_corrupt=skip_corrupt)
        defaults = compose(name)
        ids = cell_ids([c.config for c in found], defaults, len(found))
        for exp, cell in zip(found, ids):
            work.append((exp, e_index, cell, unit_of(exp), seed))
    _WORK[:] = work
    try:
        if (n_jobs or 1) > 1 and len(work) > 1:
            with futures.ProcessPoolExecutor(n_jobs, mp_context=multiprocessing.get_context("fork")) as pool:
                parts = list(pool.map(_cell_rows, range(len(work)), chunksize=max(1, len(work) // (4 * n_jobs))))
        else:
            parts = [_cell_rows(i) for i in range(len(work))]
    finally:
        _WORK.clear()
    rows = [r for p in parts for r in p]
    if not rows:
        raise MissingData(f"store {root} has no cells of {', '.join(experiments)}")
    df = pd.DataFrame(rows)
    for cid in CLAIMS:
        col = f"{cid}_verdict"
        df[col] = df[col].astype(object).where(df[col].notna(), None) if col in df else None
    return df.sort_values(["experiment", "cell", "t"], kind="stable").reset_index(drop=True)

