"""A plain verdict per claim of the paper, computed from the summary numbers and stated thresholds.

Verdicts are ``reproduced``, ``not reproduced`` or, where the evidence points both ways,
``inconclusive`` (bimodality) or ``partly reproduced`` (preferences). The rules:

- Two peaks (task allocation, Sec. V-A, V-B; sub-task allocation per type): reproduced when
  the jittered dip test rejects unimodality (dip_pvalue < ALPHA) and Sarle's coefficient exceeds
  5/9; not reproduced when neither holds; inconclusive otherwise.
- Binomial forager counts ("very similar"): reproduced when the Monte-Carlo goodness-of-fit
  test does not reject Binomial(N, p_hat) (gof_pvalue >= ALPHA), not reproduced otherwise. With
  20 runs the test has little power: "not rejected" is all a reproduction can show.
- Preferences follow capabilities ("most of the robots that are supposed to be ... are marked
  ..."): reproduced when, for each expected class, more than RECALL of its robots take that
  class and kappa is significantly above 0 (permutation p < ALPHA); partly reproduced when only
  kappa is significant; not reproduced otherwise.
"""
from __future__ import annotations

import math

from . import layout
from .stats import BC_UNIFORM

ALPHA = 0.05
RECALL = 0.5
THRESHOLDS = {"alpha": ALPHA, "bimodality_coefficient": BC_UNIFORM, "recall": RECALL}

LABELS = {"set1": "Set I", "set2": "Set II"}


def _f(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


def two_peaks(s: dict) -> tuple[str, str]:
    """Verdict and reason for a bimodality claim from a ``*_final`` summary."""
    p, bc = s["dip_pvalue"], s["bimodality_coefficient"]
    dip_says = p is not None and p < ALPHA
    bc_says = bc is not None and not math.isnan(bc) and bc > BC_UNIFORM
    verdict = "reproduced" if dip_says and bc_says else "not reproduced" if not (dip_says or bc_says) else "inconclusive"
    why = (f"dip p = {_f(p)} ({'<' if dip_says else '>='} {ALPHA}); "
           f"BC = {_f(bc)} ({'>' if bc_says else '<='} 5/9 = {BC_UNIFORM:.3f}); "
           f"{s['at_min']} of {s['n']} at p_min, {s['at_max']} at p_max")
    return verdict, why


def binomial(s: dict) -> tuple[str, str]:
    """Verdict and reason for "forager counts follow the binomial" from the foragers summary."""
    p = s["gof_pvalue"]
    verdict = "reproduced" if p >= ALPHA else "not reproduced"
    why = (f"Monte-Carlo GoF p = {_f(p)} ({'>=' if p >= ALPHA else '<'} {ALPHA}); p_hat = {_f(s['p_hat'])}; "
           f"dispersion index = {_f(s['dispersion_index'])} (p = {_f(s['dispersion_pvalue'])}); "
           f"Poisson-binomial GoF p = {_f(s['poisson_binomial']['gof_pvalue'])}; fits: {s['fits']}")
    return verdict, why


def preferences(s: dict) -> tuple[str, str]:
    """Verdict and reason for "preferences follow capabilities" from the preference summary."""
    rec = s["recall"]
    kappa_ok = s["kappa_pvalue"] is not None and s["kappa_pvalue"] < ALPHA and s["kappa"] > 0
    if any(v is None or math.isnan(v) for v in rec.values()):
        verdict = "inconclusive"
    elif all(v > RECALL for v in rec.values()) and kappa_ok:
        verdict = "reproduced"
    elif kappa_ok:
        verdict = "partly reproduced"
    else:
        verdict = "not reproduced"
    why = (f"recall loafer {_f(rec['loafer'])}, type1 {_f(rec['type1'])}, type2 {_f(rec['type2'])} (need > {RECALL} each); "
           f"accuracy {_f(s['accuracy'])}; kappa {_f(s['kappa'])} (permutation p = {_f(s['kappa_pvalue'])})")
    return verdict, why


def claims(experiment: str, summary: dict) -> list[dict]:
    """Every claim of the paper that applies to this experiment, with its verdict."""
    label = LABELS.get(experiment, experiment)
    fig = lambda kind: layout.figure_name(kind, experiment)
    todo = [("task_allocation", f"Task allocation occurs in {label}: the final P1 has two peaks", "V-A" if experiment == "set1" else "V-B",
             fig("p1"), two_peaks, "p1_final"),
            ("binomial_foragers", f"The number of foragers per run in {label} follows the binomial distribution",
             "V-A" if experiment == "set1" else "V-B", fig("foragers"), binomial, "foragers")]
    if summary.get("algorithm") == "modified":
        todo[1:1] = [(f"subtask_type{k}", f"Sub-task allocation for type {k} in {label}: the final P_obj-{k} has two peaks",
                      "V-B", fig(f"pobj{k}"), two_peaks, f"pobj{k}_final") for k in (1, 2)]
        todo.append(("preferences", f"Robot preferences in {label} follow their capabilities (Figure 8 regions)", "V-B",
                     fig("preference"), preferences, "preference"))
    out = []
    for cid, text, sec, figure, judge, key in todo:
        verdict, why = judge(summary[key])
        out.append({"id": cid, "experiment": experiment, "claim": text, "paper_section": sec, "figure": figure,
                    "verdict": verdict, "because": why})
    return out
