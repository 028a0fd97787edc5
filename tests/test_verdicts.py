"""The verdict rules on hand-made summaries, Holm over a family, and the independent-robots null."""
import numpy as np
import pytest

from pipelines.analyses import independent
from pipelines.report import verdicts
from pipelines.stats import bimodality, rule_replay


def _final(dip_p=0.001, bc=0.7, span=0.9, null=None):
    s = {"dip_pvalue": dip_p, "bimodality_coefficient": bc, "at_min": 10, "at_max": 12, "n": 300, "span": span}
    if null is not None:
        s["independent_null"] = null
    return s


def test_range_guard_overrides_the_dip_and_bc():
    assert verdicts.two_peaks(_final())[0] == "reproduced"
    verdict, why = verdicts.two_peaks(_final(span=0.2))
    assert verdict == "not reproduced" and "too narrow for two peaks" in why
    assert verdicts.two_peaks(_final(dip_p=0.002, bc=0.3, span=0.49))[0] == "not reproduced"
    assert verdicts.two_peaks(_final(dip_p=0.002, bc=0.3, span=0.5))[0] == "inconclusive"


def test_two_peaks_reason_says_whether_independent_robots_show_as_much():
    null = {"replicates": 300, "dip_empirical_pvalue": 0.003, "bc_empirical_pvalue": 0.01, "null_pass_fraction": 0.1,
            "exceeds_independent": True}
    assert "exceeds what independent robots show" in verdicts.two_peaks(_final(null=null))[1]
    null = {**null, "exceeds_independent": False}
    verdict, why = verdicts.two_peaks(_final(null=null))
    assert verdict == "reproduced" and "does not exceed" in why   # the null informs, it does not decide


def _equivalence(p_eq, p_diff=0.9, decision=None, d=1.3, low=0.8, high=2.1):
    decision = decision or ("equivalent" if p_eq < 0.05 else "different" if p_diff < 0.05 else "undecided")
    return {"dispersion": d, "low": low, "high": high, "level": 0.9, "smallest_margin": max(high, 1 / low),
            "pvalue_equivalence": p_eq, "pvalue_difference": p_diff, "decision": decision, "margin": verdicts.MARGIN}


def _foragers(eq):
    return {"gof_pvalue": 0.045, "p_hat": 0.4, "dispersion_index": eq["dispersion"], "dispersion_pvalue": 0.01,
            "poisson_binomial": {"gof_pvalue": 0.04}, "fits": "neither", "equivalence": eq,
            "fixed_threshold": {"gof_pvalue": 0.6, "p_hat": 0.2, "dispersion_index": 1.1}}


def _summaries(p_eq=0.045):
    s = {"algorithm": "original", "p1_final": _final(dip_p=0.03), "foragers": _foragers(_equivalence(p_eq))}
    s["verdicts"] = verdicts.claims("set1", s)
    return {"set1": s}


def test_each_claim_names_its_deciding_test_and_holm_rejudges_it():
    summaries = _summaries()
    v = summaries["set1"]["verdicts"]
    assert [(c["test"], c["pvalue"]) for c in v] == [("p1_final.dip_pvalue", 0.03),
                                                     ("foragers.equivalence.pvalue_equivalence", 0.045)]
    assert [c["verdict"] for c in v] == ["reproduced", "reproduced"]
    assert "fixed threshold P1 > p_initial GoF p = 0.6" in v[1]["because"]
    assert "GoF p = 0.045" in v[1]["because"] and "inside the margin" in v[1]["because"]
    verdicts.adjust(summaries)
    # Holm over {0.03, 0.045}: 2 * 0.03 = 0.06, max(0.06, 1 * 0.045) = 0.06
    assert [c["holm_pvalue"] for c in v] == pytest.approx([0.06, 0.06])
    # the dip no longer rejects (BC alone: inconclusive); equivalence is no longer shown (inconclusive)
    assert [c["holm_verdict"] for c in v] == ["inconclusive", "inconclusive"]
    m = summaries["set1"]["multiplicity"]
    assert m["family_size"] == 2 and m["changed"] == ["task_allocation", "binomial_foragers"]
    assert verdicts.adjust(summaries)["set1"]["verdicts"][0]["holm_pvalue"] == pytest.approx(0.06)   # idempotent


def test_binomial_verdict_follows_the_equivalence_test_not_the_gof():
    judge = lambda eq: verdicts.binomial(_foragers(eq))[0]
    assert judge(_equivalence(0.01)) == "reproduced"
    assert judge(_equivalence(0.6, p_diff=0.01, d=4.0, low=2.9, high=6.0)) == "not reproduced"
    assert judge(_equivalence(0.3, p_diff=0.4, d=2.0, low=1.2, high=3.5)) == "inconclusive"
    undefined = {**_equivalence(float("nan")), "decision": "undefined"}
    assert judge(undefined) == "inconclusive"
    # The report's case before issue 24: the GoF rejects (p 0.036) and Holm (p 0.144) called it
    # reproduced. Now a refuted claim stays refuted, and an undecided one undecided, under Holm.
    s = {"algorithm": "original", "p1_final": _final(dip_p=0.5, bc=0.3),
         "foragers": _foragers(_equivalence(0.7, p_diff=0.02, d=3.2, low=2.7, high=5.2))}
    s["verdicts"] = verdicts.claims("set1", s)
    verdicts.adjust({"set1": s})
    assert [(c["verdict"], c["holm_verdict"]) for c in s["verdicts"]][1] == ("not reproduced", "not reproduced")


def _random_summary(kind, g):
    if kind == "two_peaks":
        return _final(dip_p=None, bc=float(g.uniform(0.2, 0.9)), span=float(g.uniform(0.3, 1.0)))
    if kind == "binomial":
        p_diff = float(g.choice([0.01, 0.2, 0.9]))
        eq = _equivalence(float(g.uniform()), p_diff=p_diff)
        if g.random() < 0.1:
            eq["decision"] = "undefined"
        return {"equivalence": eq}
    recall = {c: float(g.uniform(0.2, 0.9)) for c in ("loafer", "type1", "type2")}
    if g.random() < 0.1:
        recall["loafer"] = float("nan")
    return {"recall": recall, "kappa": float(g.uniform(-0.2, 0.6))}


@pytest.mark.parametrize("kind", sorted(verdicts.JUDGES))
def test_a_larger_p_never_gives_a_more_favourable_verdict(kind):
    # The Holm property for every claim kind: judged again with any larger p-value (as Holm's
    # adjusted p always is), no verdict moves up the order reproduced > partly > inconclusive > not.
    g = np.random.default_rng(5)
    moved = 0
    for _ in range(2000):
        s = _random_summary(kind, g)
        p = float(g.uniform(0, 0.1))
        p_adj = min(1.0, p * float(g.uniform(1, 8)))
        before, after = verdicts.rejudge(kind, s, p), verdicts.rejudge(kind, s, p_adj)
        assert verdicts.rank(after) <= verdicts.rank(before), (kind, s, p, p_adj, before, after)
        moved += before != after
    assert moved > 50   # the adjustment does change verdicts: the property is not vacuous


def test_holm_verdicts_are_never_more_favourable_over_random_families():
    g = np.random.default_rng(6)
    for _ in range(200):
        summaries = {}
        for e in ("set1", "set2"):
            s = {"algorithm": "modified", "foragers": _foragers(_equivalence(float(g.uniform(0, 0.2)),
                                                                             p_diff=float(g.choice([0.01, 0.5]))))}
            for q in ("p1", "pobj1", "pobj2"):
                s[f"{q}_final"] = _final(dip_p=float(g.uniform(0, 0.1)), bc=float(g.uniform(0.3, 0.8)))
            s["preference"] = {**_random_summary("preferences", g), "accuracy": 0.6, "kappa_pvalue": float(g.uniform(0, 0.05))}
            s["verdicts"] = verdicts.claims(e, s)
            summaries[e] = s
        verdicts.adjust(summaries)
        for s in summaries.values():
            for v in s["verdicts"]:
                assert verdicts.rank(v["holm_verdict"]) <= verdicts.rank(v["verdict"]), v


def test_holm_family_spans_experiments():
    summaries = {**_summaries(), "set3": _summaries()["set1"]}
    verdicts.adjust(summaries)
    assert summaries["set1"]["multiplicity"]["family_size"] == 4
    # {0.03, 0.03, 0.045, 0.045}: 4 * 0.03 = 0.12 is the largest term, every adjusted p is 0.12
    assert [c["holm_pvalue"] for c in summaries["set3"]["verdicts"]] == pytest.approx([0.12, 0.12])


def test_null_of_identical_robots_shows_no_excess_bimodality():
    rng = np.random.default_rng(0)
    params = {"p_initial": 0.04, "p_min": 0.002, "p_max": 0.08, "delta": 0.0015}
    M = 150
    q, n = np.full(M, 0.5), np.full(M, 30)
    null = independent.null_statistics(rule_replay.independent_finals(q, n, params, rng, 200, "vdr"), params["delta"], rng)
    # "observed": another draw of the same independent robots
    obs = rule_replay.independent_finals(q, n, params, np.random.default_rng(99), 1, "vdr")[0]
    out = independent.compare(float(__import__("diptest").dipstat(obs)), bimodality.bimodality_coefficient(obs), null, 0.05)
    assert not out["exceeds_independent"]
    assert out["dip_empirical_pvalue"] > 0.05 and out["bc_empirical_pvalue"] > 0.05


def test_null_flags_two_groups_that_identical_robots_cannot_make():
    rng = np.random.default_rng(1)
    params = {"p_initial": 0.04, "p_min": 0.002, "p_max": 0.08, "delta": 0.0015}
    q, n = np.full(200, 0.5), np.full(200, 30)
    null = independent.null_statistics(rule_replay.independent_finals(q, n, params, rng, 200, "vdr"), params["delta"], rng)
    obs = np.where(np.arange(200) < 100, params["p_min"], params["p_max"]) + rng.normal(0, 0.002, 200)
    out = independent.compare(float(__import__("diptest").dipstat(obs)), bimodality.bimodality_coefficient(obs), null, 0.05)
    assert out["exceeds_independent"] and out["dip_empirical_pvalue"] < 0.05
