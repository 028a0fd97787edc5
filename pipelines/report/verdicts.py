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

Sturdier statistics beside these (issue 11):

- Range guard (two peaks): values whose mean per-run span is below MIN_SPAN of the rule's range
  p_max - p_min (``bimodality.wide_enough``, shared with ``studies.sensitivity_map``) are not two peaks
  whatever the dip and BC say: ``not reproduced``, the reason says so.
- Independent-robots null (two peaks): the reason says whether the observed dip statistic and BC
  exceed what robots learning independently with their own success rates show
  (``analyses.independent``); it does not change the verdict.
- Forager rule: the counts under a fixed threshold (P1 > p_initial) and their GoF p are given in
  the reason; the verdict is the paper's midpoint rule's.
- Multiplicity: each claim contributes one p-value (``TESTS``: two peaks the jittered dip p,
  binomial the GoF p, preferences the kappa permutation p). ``adjust`` Holm-adjusts them over
  the family of every claim of the experiments analysed together and judges each claim again
  with its adjusted p (``holm_pvalue``, ``holm_verdict``). For the binomial claim, where
  "reproduced" means "not rejected", the adjustment can only turn a rejection into a
  non-rejection: it protects against false rejections, not against low power.
"""
from __future__ import annotations

import math

from ..base import paths, text
from ..stats.bimodality import BC_UNIFORM, MIN_SPAN, wide_enough
from ..stats.pvalues import ALPHA, holm

RECALL = 0.5
THRESHOLDS = {"alpha": ALPHA, "bimodality_coefficient": BC_UNIFORM, "recall": RECALL, "min_span": MIN_SPAN,
              "multiplicity": "holm"}
# The p-value each kind of claim contributes to the family (a key of the claim's summary).
TESTS = {"two_peaks": "dip_pvalue", "binomial": "gof_pvalue", "preferences": "kappa_pvalue"}

LABELS = {"set1": "Set I", "set2": "Set II"}
# Every claim id ``specs`` can give, in report order.
CLAIM_IDS = ("task_allocation", "subtask_type1", "subtask_type2", "binomial_foragers", "preferences")


def _two_peaks_verdict(s: dict, p) -> str:
    if "span" in s and not wide_enough(s["span"]):
        return "not reproduced"
    bc = s["bimodality_coefficient"]
    dip_says = p is not None and p < ALPHA
    bc_says = bc is not None and not math.isnan(bc) and bc > BC_UNIFORM
    return "reproduced" if dip_says and bc_says else "not reproduced" if not (dip_says or bc_says) else "inconclusive"


def two_peaks(s: dict) -> tuple[str, str]:
    """Verdict and reason for a bimodality claim from a ``*_final`` summary."""
    p, bc = s["dip_pvalue"], s["bimodality_coefficient"]
    dip_says = p is not None and p < ALPHA
    bc_says = bc is not None and not math.isnan(bc) and bc > BC_UNIFORM
    verdict = _two_peaks_verdict(s, p)
    why = (f"dip p = {text.number(p)} ({'<' if dip_says else '>='} {ALPHA}); "
           f"BC = {text.number(bc)} ({'>' if bc_says else '<='} 5/9 = {BC_UNIFORM:.3f}); "
           f"{s['at_min']} of {s['n']} at p_min, {s['at_max']} at p_max")
    if "span" in s:
        narrow = not wide_enough(s["span"])
        why += (f"; mean per-run span {text.number(s['span'])} of p_max - p_min "
                f"({'<' if narrow else '>='} {MIN_SPAN}{': too narrow for two peaks, whatever the dip and BC say' if narrow else ''})")
    null = s.get("independent_null")
    if null:
        why += (f"; independent robots ({null['replicates']} replicates): dip statistic empirical p = "
                f"{text.number(null['dip_empirical_pvalue'])}, BC empirical p = {text.number(null['bc_empirical_pvalue'])}, "
                f"{text.number(100 * null['null_pass_fraction'])} % of replicates pass the test: the observed bimodality "
                f"{'exceeds' if null['exceeds_independent'] else 'does not exceed'} what independent robots show")
    return verdict, why


def _binomial_verdict(s: dict, p) -> str:
    return "reproduced" if p is not None and p >= ALPHA else "not reproduced"


def binomial(s: dict) -> tuple[str, str]:
    """Verdict and reason for "forager counts follow the binomial" from the foragers summary."""
    p = s["gof_pvalue"]
    verdict = _binomial_verdict(s, p)
    why = (f"Monte-Carlo GoF p = {text.number(p)} ({'>=' if p >= ALPHA else '<'} {ALPHA}); p_hat = {text.number(s['p_hat'])}; "
           f"dispersion index = {text.number(s['dispersion_index'])} (p = {text.number(s['dispersion_pvalue'])}); "
           f"Poisson-binomial GoF p = {text.number(s['poisson_binomial']['gof_pvalue'])}; fits: {s['fits']}")
    fx = s.get("fixed_threshold")
    if fx:
        why += (f"; verdict from the paper's midpoint rule; with the fixed threshold P1 > p_initial GoF p = "
                f"{text.number(fx['gof_pvalue'])} (p_hat = {text.number(fx['p_hat'])}, dispersion index = {text.number(fx['dispersion_index'])})")
    return verdict, why


def _preferences_verdict(s: dict, p) -> str:
    rec = s["recall"]
    kappa_ok = p is not None and p < ALPHA and s["kappa"] > 0
    if any(v is None or math.isnan(v) for v in rec.values()):
        return "inconclusive"
    if all(v > RECALL for v in rec.values()) and kappa_ok:
        return "reproduced"
    return "partly reproduced" if kappa_ok else "not reproduced"


def preferences(s: dict) -> tuple[str, str]:
    """Verdict and reason for "preferences follow capabilities" from the preference summary."""
    rec = s["recall"]
    verdict = _preferences_verdict(s, s["kappa_pvalue"])
    why = (f"recall loafer {text.number(rec['loafer'])}, type1 {text.number(rec['type1'])}, type2 {text.number(rec['type2'])} (need > {RECALL} each); "
           f"accuracy {text.number(s['accuracy'])}; kappa {text.number(s['kappa'])} (permutation p = {text.number(s['kappa_pvalue'])})")
    ci = s.get("kappa_ci")
    if ci:
        why += f", run-bootstrap {ci['level']:.0%} CI [{text.number(ci['low'])}, {text.number(ci['high'])}]"
    return verdict, why


JUDGES = {"two_peaks": (two_peaks, _two_peaks_verdict), "binomial": (binomial, _binomial_verdict),
          "preferences": (preferences, _preferences_verdict)}


def specs(experiment: str, modified: bool) -> list[tuple]:
    """(id, claim, paper section, figure, kind, summary key) of every claim that applies, in report order."""
    label = LABELS.get(experiment, experiment)
    fig = lambda kind: paths.figure_name(kind, experiment)
    sec = "V-A" if experiment == "set1" else "V-B"
    todo = [("task_allocation", f"Task allocation occurs in {label}: the final P1 has two peaks", sec, fig("p1"), "two_peaks", "p1_final"),
            ("binomial_foragers", f"The number of foragers per run in {label} follows the binomial distribution",
             sec, fig("foragers"), "binomial", "foragers")]
    if modified:
        todo[1:1] = [(f"subtask_type{k}", f"Sub-task allocation for type {k} in {label}: the final P_obj-{k} has two peaks",
                      "V-B", fig(f"pobj{k}"), "two_peaks", f"pobj{k}_final") for k in (1, 2)]
        todo.append(("preferences", f"Robot preferences in {label} follow their capabilities (Figure 8 regions)", "V-B",
                     fig("preference"), "preferences", "preference"))
    return todo


def verdict(kind: str, s: dict) -> str:
    """The verdict alone of a claim of ``kind`` from its summary ``s``, judged on the claim's own
    test p-value (``TESTS``): what ``claims`` reports, without the reasons (``studies.regime.table``)."""
    return JUDGES[kind][1](s, s[TESTS[kind]])


def claims(experiment: str, summary: dict) -> list[dict]:
    """Every claim of the paper that applies to this experiment, with its verdict.

    Each claim also names its test and raw p-value (``test``, ``pvalue``); ``adjust`` adds the
    Holm fields.
    """
    out = []
    for cid, claim, sec, figure, kind, key in specs(experiment, summary.get("algorithm") == "modified"):
        judged, why = JUDGES[kind][0](summary[key])
        out.append({"id": cid, "experiment": experiment, "claim": claim, "paper_section": sec, "figure": figure,
                    "verdict": judged, "because": why, "kind": kind, "summary_key": key,
                    "test": f"{key}.{TESTS[kind]}", "pvalue": summary[key][TESTS[kind]]})
    return out


def adjust(summaries: dict[str, dict]) -> dict:
    """Holm-adjust the claims' p-values over every claim of ``summaries`` (experiment -> summary,
    each with its ``verdicts``), in place: each verdict gets ``holm_pvalue`` and ``holm_verdict``
    (the claim judged again with the adjusted p), each summary a ``multiplicity`` record of the
    family. Returns ``summaries``."""
    rows = [(e, v) for e, s in summaries.items() for v in s["verdicts"]]
    raw = [float("nan") if v["pvalue"] is None else v["pvalue"] for _, v in rows]
    adj = holm(raw)
    family = [f"{e}.{v['id']}" for e, v in rows]
    for (e, v), pa in zip(rows, adj):
        pa = None if math.isnan(pa) else float(pa)
        v["holm_pvalue"] = pa
        v["holm_verdict"] = JUDGES[v["kind"]][1](summaries[e][v["summary_key"]], pa)
    for e, s in summaries.items():
        s["multiplicity"] = {
            "method": "Holm step-down over the family; each claim judged again with its adjusted p-value",
            "alpha": ALPHA, "family": family, "family_size": int(sum(1 for p in raw if not math.isnan(p))),
            "changed": [v["id"] for v in s["verdicts"] if v["holm_verdict"] != v["verdict"]],
        }
    return summaries
