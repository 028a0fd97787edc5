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


def _summaries():
    fin = _final(dip_p=0.03)
    foragers = {"gof_pvalue": 0.045, "p_hat": 0.4, "dispersion_index": 2.0, "dispersion_pvalue": 0.01,
                "poisson_binomial": {"gof_pvalue": 0.04}, "fits": "neither",
                "fixed_threshold": {"gof_pvalue": 0.6, "p_hat": 0.2, "dispersion_index": 1.1}}
    s = {"algorithm": "original", "p1_final": fin, "foragers": foragers}
    s["verdicts"] = verdicts.claims("set1", s)
    return {"set1": s}


def test_each_claim_names_its_test_and_holm_rejudges_it():
    summaries = _summaries()
    v = summaries["set1"]["verdicts"]
    assert [(c["test"], c["pvalue"]) for c in v] == [("p1_final.dip_pvalue", 0.03), ("foragers.gof_pvalue", 0.045)]
    assert [c["verdict"] for c in v] == ["reproduced", "not reproduced"]
    assert "fixed threshold P1 > p_initial GoF p = 0.6" in v[1]["because"]
    verdicts.adjust(summaries)
    # Holm over {0.03, 0.045}: 2 * 0.03 = 0.06, max(0.06, 1 * 0.045) = 0.06
    assert [c["holm_pvalue"] for c in v] == pytest.approx([0.06, 0.06])
    # the dip no longer rejects (BC alone: inconclusive); the GoF no longer rejects (reproduced)
    assert [c["holm_verdict"] for c in v] == ["inconclusive", "reproduced"]
    m = summaries["set1"]["multiplicity"]
    assert m["family_size"] == 2 and m["changed"] == ["task_allocation", "binomial_foragers"]
    assert verdicts.adjust(summaries)["set1"]["verdicts"][0]["holm_pvalue"] == pytest.approx(0.06)   # idempotent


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
