"""A plain verdict per claim of the paper, computed from the summary numbers and stated thresholds.

Verdicts are ``reproduced``, ``not reproduced`` or, where the evidence points both ways or does
not decide, ``inconclusive`` (bimodality, binomial) or ``partly reproduced`` (preferences). The rules:

- Two peaks (task allocation, Sec. V-A, V-B; sub-task allocation per type): reproduced when
  the jittered dip test rejects unimodality (dip_pvalue < ALPHA) and Sarle's coefficient exceeds
  5/9; not reproduced when neither holds; inconclusive otherwise.
- Binomial forager counts ("very similar"): an equivalence test, not a test that fails to
  reject. The dispersion index D = var / (N p_hat (1 - p_hat)) of the counts is shown equivalent
  to the binomial's 1 within the margin [1/m, m], m = ``equivalence.MARGIN`` (the margin at which
  20 binomial runs are shown equivalent with 80 % probability), by two one-sided tests at ALPHA
  (``stats.equivalence``): reproduced when both reject (D's 90 % interval lies inside the margin),
  not reproduced when D's interval lies beyond a margin, inconclusive otherwise (and when every
  run has 0 or N foragers). The Monte-Carlo GoF p is reported, it does not decide.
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
- Multiplicity: verdicts are ordered ``VERDICT_ORDER`` (reproduced > partly reproduced >
  inconclusive > not reproduced). Each claim contributes the p-value that decides its favourable
  verdict (``TESTS``: two peaks the jittered dip p, binomial the equivalence (TOST) p, preferences
  the kappa permutation p). ``adjust`` Holm-adjusts them over the family of every claim of the
  experiments analysed together and judges each claim again with its adjusted p (``holm_pvalue``,
  ``holm_verdict``). Every rule is monotone in that p (a larger p never gives a more favourable
  verdict; a refutation is not adjusted), so a Holm verdict is never more favourable to the paper
  than its unadjusted twin (tests/test_verdicts.py checks it for every kind).
"""
from __future__ import annotations

import math

from ..base import paths, text
from ..base.nested import get
from ..stats.bimodality import BC_UNIFORM, MIN_SPAN, wide_enough
from ..stats.equivalence import MARGIN
from ..stats.pvalues import ALPHA, holm

RECALL = 0.5
THRESHOLDS = {"alpha": ALPHA, "bimodality_coefficient": BC_UNIFORM, "recall": RECALL, "min_span": MIN_SPAN,
              "equivalence_margin": MARGIN, "multiplicity": "holm"}
# The p-value that decides each kind of claim's favourable verdict (a dotted key of its summary):
# the p-value it contributes to the Holm family.
TESTS = {"two_peaks": "dip_pvalue", "binomial": "equivalence.pvalue_equivalence", "preferences": "kappa_pvalue"}
# From the most to the least favourable to the paper.
VERDICT_ORDER = ("reproduced", "partly reproduced", "inconclusive", "not reproduced")


def rank(verdict: str) -> int:
    """How favourable a verdict is to the paper: 3 for reproduced down to 0 for not reproduced."""
    return len(VERDICT_ORDER) - 1 - VERDICT_ORDER.index(verdict)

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
    eq = s["equivalence"]
    if eq["decision"] == "undefined":
        return "inconclusive"
    if eq["pvalue_difference"] is not None and eq["pvalue_difference"] < ALPHA:
        return "not reproduced"   # D's interval beyond a margin: a refutation, never adjusted
    return "reproduced" if p is not None and p < ALPHA else "inconclusive"


def _interval(eq: dict) -> str:
    return (f"D = {text.number(eq['dispersion'])}, {eq['level']:.0%} interval [{text.number(eq['low'])}, "
            f"{text.number(eq['high'])}]")


def binomial(s: dict) -> tuple[str, str]:
    """Verdict and reason for "forager counts follow the binomial" from the foragers summary."""
    eq = s["equivalence"]
    verdict = _binomial_verdict(s, eq["pvalue_equivalence"])
    if eq["decision"] == "undefined":
        why = f"every run has {'0' if s['p_hat'] == 0 else 'N'} foragers: no dispersion to compare"
    else:
        where = {"equivalent": "inside", "different": "beyond", "undecided": "across"}[eq["decision"]]
        why = (f"dispersion index {_interval(eq)}: {where} the margin [1/{MARGIN:g}, {MARGIN:g}]; equivalence (TOST) p = "
               f"{text.number(eq['pvalue_equivalence'])}, difference p = {text.number(eq['pvalue_difference'])}; shown "
               f"equivalent at any margin above {text.number(eq['smallest_margin'])}")
    why += (f"; p_hat = {text.number(s['p_hat'])}; reported, not deciding: Monte-Carlo GoF p = {text.number(s['gof_pvalue'])}, "
            f"Poisson-binomial GoF p = {text.number(s['poisson_binomial']['gof_pvalue'])}")
    fx = s.get("fixed_threshold")
    if fx:
        why += f"; verdict from the paper's midpoint rule; with the fixed threshold P1 > p_initial GoF p = {text.number(fx['gof_pvalue'])}"
        if "equivalence" in fx and fx["equivalence"]["decision"] != "undefined":
            why += f", {_interval(fx['equivalence'])} ({fx['equivalence']['decision']})"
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


def pvalue(kind: str, s: dict):
    """The p-value that decides a claim of ``kind``'s favourable verdict (``TESTS``), from its summary ``s``."""
    return get(s, TESTS[kind])


def verdict(kind: str, s: dict) -> str:
    """The verdict alone of a claim of ``kind`` from its summary ``s``, judged on the claim's own
    test p-value (``TESTS``): what ``claims`` reports, without the reasons (``studies.regime.table``)."""
    return JUDGES[kind][1](s, pvalue(kind, s))


def rejudge(kind: str, s: dict, p) -> str:
    """The verdict of a claim of ``kind`` judged with the p-value ``p`` in place of its own (Holm)."""
    return JUDGES[kind][1](s, p)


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
                    "test": f"{key}.{TESTS[kind]}", "pvalue": pvalue(kind, summary[key])})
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
        v["holm_verdict"] = rejudge(v["kind"], summaries[e][v["summary_key"]], pa)
    for e, s in summaries.items():
        s["multiplicity"] = {
            "method": "Holm step-down over the family of the p-values that decide each claim's favourable verdict; "
                      "each claim judged again with its adjusted p-value (never more favourable than unadjusted)",
            "alpha": ALPHA, "family": family, "family_size": int(sum(1 for p in raw if not math.isnan(p))),
            "changed": [v["id"] for v in s["verdicts"] if v["holm_verdict"] != v["verdict"]],
        }
    return summaries
