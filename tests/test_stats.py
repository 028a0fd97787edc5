"""Each statistic of pipelines.stats (every family module) against a known answer."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from forage import rules
from pipelines.stats import (agreement, bimodality, bootstrap, equivalence, goodness_of_fit, poisson_binomial, pvalues,
                             rule_replay, streak_lengths)


def rng(seed=0):
    return np.random.default_rng(seed)


# --- bimodality -------------------------------------------------------------------------------

def test_bimodality_coefficient_by_hand():
    # x = 0,0,0,1,1,1: skewness 0; g2 = m4/m2^2 - 3 = -2; G2 = ((n+1) g2 + 6)(n-1)/((n-2)(n-3)) = -10/3;
    # BC = 1 / (-10/3 + 3 * 25 / 12) = 12/35.
    assert bimodality.bimodality_coefficient([0, 0, 0, 1, 1, 1]) == pytest.approx(12 / 35)


def test_bimodality_coefficient_of_known_shapes():
    g = rng(1)
    assert bimodality.bimodality_coefficient(g.normal(size=20000)) == pytest.approx(1 / 3, abs=0.02)
    assert bimodality.bimodality_coefficient(g.uniform(size=20000)) == pytest.approx(5 / 9, abs=0.02)
    two_peaks = np.concatenate([g.normal(0, 1, 500), g.normal(8, 1, 500)])
    assert bimodality.bimodality_coefficient(two_peaks) > 0.8


def test_bimodality_coefficient_undefined_for_constant_or_tiny_samples():
    assert math.isnan(bimodality.bimodality_coefficient([0.04] * 50))
    assert math.isnan(bimodality.bimodality_coefficient([1.0, 2.0, 3.0]))


def test_dip_test_separates_one_and_two_peaks():
    g = rng(2)
    _, p_one = bimodality.dip_test(g.normal(size=300))
    _, p_two = bimodality.dip_test(np.concatenate([g.normal(0, 1, 150), g.normal(6, 1, 150)]))
    assert p_one > 0.2
    assert p_two < 0.001
    assert bimodality.dip_test([0.04] * 30) == (0.0, 1.0)


def test_jitter_removes_lattice_ties_without_hiding_two_peaks():
    g = rng(3)
    delta = 0.0003
    lattice = 0.04 + delta * (g.binomial(20, 0.5, size=300) - 10)  # one peak, heavy ties
    _, p_raw = bimodality.dip_test(lattice)
    p_jit, ps = bimodality.jittered_dip_pvalue(lattice, delta, rng(4))
    assert p_raw < 0.05 < p_jit
    assert len(ps) == 25 and p_jit == np.median(ps)
    peaks = 0.04 + delta * np.concatenate([g.binomial(6, 0.5, 150) - 40, g.binomial(6, 0.5, 150) + 40])
    assert bimodality.jittered_dip_pvalue(peaks, delta, rng(5))[0] < 0.01


def test_jitter_is_seeded():
    x = np.repeat([0.01, 0.02, 0.03], 20)
    assert bimodality.jittered_dip_pvalue(x, 0.001, rng(7))[0] == bimodality.jittered_dip_pvalue(x, 0.001, rng(7))[0]


def test_bound_counts():
    c = bimodality.bound_counts([0.002, 0.002, 0.005, 0.04, 0.075, 0.08], 0.002, 0.08, 0.0078)
    assert (c["at_min"], c["near_min"], c["at_max"], c["near_max"]) == (2, 3, 1, 2)


# --- counts against a model -------------------------------------------------------------------

def test_pooled_bins_by_hand():
    m = goodness_of_fit.pooled_bins([0.5, 0.6, 5, 2, 2, 0.2], 1.0)
    assert m.tolist() == [[1, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 1]]
    assert goodness_of_fit.pooled_bins([0.1, 0.1], 5.0).tolist() == [[1], [1]]


def test_pearson_by_hand():
    pools = np.eye(3)
    assert goodness_of_fit.pearson([3, 5, 2], [2, 6, 2], pools) == pytest.approx(1 / 2 + 1 / 6)
    merged = goodness_of_fit.pooled_bins([2, 6, 2], 8)  # first two pooled, the last joins them
    assert goodness_of_fit.pearson([3, 5, 2], [2, 6, 2], merged) == pytest.approx(0.0)


def test_dispersion_index_by_hand():
    # counts 0 and 15 of 15: mean 7.5, p 0.5, sample variance 112.5, N p (1 - p) 3.75.
    assert goodness_of_fit.dispersion_index([0, 15], 15) == pytest.approx(30.0)
    assert math.isnan(goodness_of_fit.dispersion_index([0, 0, 0], 15))


def test_binomial_gof_accepts_a_binomial_sample_and_rejects_an_overdispersed_one():
    g = rng(10)
    sample = g.binomial(15, 0.4, size=200)
    ok = goodness_of_fit.binomial_gof(sample, 15, rng(11), n_boot=2000)
    assert ok["p_hat"] == pytest.approx(sample.mean() / 15)
    assert ok["gof_pvalue"] > 0.05 and ok["dispersion_pvalue"] > 0.05
    assert ok["dispersion_index"] == pytest.approx(1.0, abs=0.25)
    mixed = np.concatenate([g.binomial(15, 0.1, 100), g.binomial(15, 0.8, 100)])
    bad = goodness_of_fit.binomial_gof(mixed, 15, rng(12), n_boot=2000)
    assert bad["gof_pvalue"] < 0.01 and bad["dispersion_pvalue"] < 0.01 and bad["dispersion_index"] > 3
    assert bad["p_hat"] == pytest.approx(mixed.mean() / 15)
    assert bad["expected"].sum() == pytest.approx(200)


def test_binomial_gof_is_calibrated_under_the_null():
    # With p re-estimated in every replicate, p-values under H0 fall below 0.1 about 10 % of the time.
    g = rng(20)
    ps = [goodness_of_fit.binomial_gof(g.binomial(15, 0.45, size=20), 15, g, n_boot=300)["gof_pvalue"] for _ in range(150)]
    assert 0.03 < np.mean(np.array(ps) < 0.1) < 0.2


def test_binomial_pmf_and_chi2_dof():
    assert goodness_of_fit.binomial_pmf(3, 0.5).tolist() == pytest.approx([1 / 8, 3 / 8, 3 / 8, 1 / 8])
    r = goodness_of_fit.binomial_gof(rng(0).binomial(15, 0.5, size=400), 15, rng(1), n_boot=200)
    assert r["chi2_dof"] == r["chi2_bins"] - 2 and r["chi2_dof"] > 3


# --- logistic fit and Poisson-binomial --------------------------------------------------------

def test_fit_logistic_recovers_coefficients():
    g = rng(30)
    X = np.column_stack([np.ones(20000), g.uniform(size=(20000, 2))])
    beta = np.array([-1.0, 2.0, -0.5])
    y = (g.random(20000) < 1 / (1 + np.exp(-X @ beta))).astype(float)
    assert poisson_binomial.fit_logistic(X, y, ridge=0.0) == pytest.approx(beta, abs=0.12)


def test_fit_logistic_batched_equals_one_by_one():
    g = rng(31)
    X = np.column_stack([np.ones(200), g.uniform(size=(200, 2))])
    Y = (g.random((3, 200)) < 0.4).astype(float)
    batched = poisson_binomial.fit_logistic(X, Y)
    for b in range(3):
        assert batched[b] == pytest.approx(poisson_binomial.fit_logistic(X, Y[b]), abs=1e-8)


def test_fit_logistic_stays_finite_when_separable():
    X = np.column_stack([np.ones(6), [0.1, 0.2, 0.3, 0.7, 0.8, 0.9]])
    assert np.isfinite(poisson_binomial.fit_logistic(X, [0, 0, 0, 1, 1, 1])).all()


def test_poisson_binomial_pmf_by_hand_and_binomial_limit():
    assert poisson_binomial.poisson_binomial_pmf([0.5, 0.2]).tolist() == pytest.approx([0.4, 0.5, 0.1])
    assert poisson_binomial.poisson_binomial_pmf(np.full(15, 0.3)) == pytest.approx(sps.binom.pmf(np.arange(16), 15, 0.3))
    batch = poisson_binomial.poisson_binomial_pmf(np.array([[[0.5, 0.2]], [[1.0, 0.0]]]))
    assert batch.shape == (2, 1, 3) and batch[1, 0].tolist() == [0.0, 1.0, 0.0]


def test_poisson_binomial_gof_on_data_from_its_own_model():
    g = rng(40)
    caps = g.uniform(size=(40, 15, 2))
    p = 1 / (1 + np.exp(-(-2 + 3 * caps[..., 0] + 1 * caps[..., 1])))
    status = (g.random((40, 15)) < p).astype(float)
    r = poisson_binomial.poisson_binomial_gof(status, caps, rng(41), n_boot=300)
    assert r["gof_pvalue"] > 0.05
    assert r["capability_lr_pvalue"] < 1e-6
    assert r["aic_logistic"] < r["aic_constant"]
    assert r["expected"].sum() == pytest.approx(40)
    flat = (g.random((40, 15)) < 0.4).astype(float)
    assert poisson_binomial.poisson_binomial_gof(flat, caps, rng(42), n_boot=100)["capability_lr_pvalue"] > 0.01


# --- agreement --------------------------------------------------------------------------------

def test_confusion_matrix_accuracy_and_kappa_by_hand():
    classes = ("a", "b", "c")
    cells = [("a", "a", 10), ("a", "b", 2), ("a", "c", 3), ("b", "a", 1), ("b", "b", 12), ("b", "c", 2),
             ("c", "b", 3), ("c", "c", 17)]
    exp = [e for e, o, n in cells for _ in range(n)]
    obs = [o for e, o, n in cells for _ in range(n)]
    t = agreement.confusion_matrix(exp, obs, classes)
    assert t.tolist() == [[10, 2, 3], [1, 12, 2], [0, 3, 17]]
    assert agreement.accuracy(t) == pytest.approx(39 / 50)
    # p_o = 0.78; p_e = (15*11 + 15*17 + 20*22) / 50^2 = 0.344; kappa = 0.436 / 0.656.
    assert agreement.cohen_kappa(t) == pytest.approx(0.436 / 0.656)
    assert agreement.cohen_kappa([[20, 5], [10, 15]]) == pytest.approx(0.4)
    assert agreement.cohen_kappa([[5, 0], [0, 5]]) == pytest.approx(1.0)


def test_kappa_permutation_pvalue():
    g = rng(50)
    classes = ("a", "b", "c")
    exp = g.choice(classes, size=150)
    runs = np.repeat(np.arange(10), 15).astype(str)
    assert agreement.kappa_permutation_pvalue(exp, exp, runs, classes, rng(51), 500) == pytest.approx(1 / 501)
    noise = g.choice(classes, size=150)
    assert agreement.kappa_permutation_pvalue(exp, noise, runs, classes, rng(52), 500) > 0.05


def test_kappa_permutation_keeps_each_runs_labels():
    # One run all "a", one all "b", expected equal observed: shuffling within runs changes nothing.
    exp = np.array(["a"] * 5 + ["b"] * 5)
    runs = np.array(["r1"] * 5 + ["r2"] * 5)
    assert agreement.kappa_permutation_pvalue(exp, exp, runs, ("a", "b"), rng(0), 100) == pytest.approx(1.0)


def test_spearman():
    r = agreement.spearman([1, 2, 3, 4, 5], [2, 4, 8, 16, 32])
    assert r["rho"] == pytest.approx(1.0) and r["n"] == 5
    assert math.isnan(agreement.spearman([1, 2, 3], [5, 5, 5])["rho"])


# --- streaks and the learning rules (forage.rules) -------------------------------------------

@pytest.mark.parametrize("p_initial, p_min, p_max, delta, up, down", [
    (0.04, 0.002, 0.08, 0.0003, 16, 16),    # Table IV (Set I, P1): 0.04 needs 136 deltas, 0.038 needs 120
    (0.04, 0.002, 0.08, 0.0015, 7, 7),      # Table VIII
    (0.075, 0.002, 0.15, 0.0025, 8, 8),     # Table IX
    (0.5, 0.125, 0.75, 0.0625, 3, 3),       # exact: 4 deltas up (1 + 2 + 3 > 4), 6 down (1 + 2 + 3)
    (0.75, 0.125, 0.75, 0.0625, 0, 4),      # already at p_max
])
def test_needed_streak_of_the_vdr_is_the_closed_form(p_initial, p_min, p_max, delta, up, down):
    got = [rule_replay.needed_streak("vdr", p_initial, p_min, p_max, delta, s) for s in (True, False)]
    assert got == [up, down]
    assert got == [rules.streak_to_bound(p_max - p_initial, delta), rules.streak_to_bound(p_initial - p_min, delta)]


def test_needed_streak_of_other_rules_by_replay():
    # constant delta: ceil(distance / delta) steps; dyadic values, so exact.
    assert rule_replay.needed_streak("constant", 0.5, 0.125, 0.75, 0.0625, True) == 4
    assert rule_replay.needed_streak(rules.constant, 0.5, 0.125, 0.75, 0.0625, False) == 6
    assert rule_replay.needed_streak("constant", 0.5, 0.125, 0.7, 0.0625, True) == 4     # 3.2 deltas
    assert rule_replay.needed_streak("constant", 0.04, 0.002, 0.08, 0.0015, True) == 27  # 26.7 deltas
    assert rule_replay.needed_streak("fixed", 0.5, 0.125, 0.75, 0.0625, True) == -1      # never
    assert rule_replay.needed_streak("fixed", 0.75, 0.125, 0.75, 0.0625, True) == 0      # already there


def test_replay_final_by_hand():
    seqs = [[True], [True] * 2, [True] * 3, [True] * 3 + [False], [True] * 3 + [False] * 2, []]
    lengths = [len(s) for s in seqs]
    padded = np.zeros((len(seqs), 5), bool)
    for i, s in enumerate(seqs):
        padded[i, :len(s)] = s
    out = rule_replay.replay_final(padded, lengths, 0.04, 0.0, 0.08, 0.01)
    assert out == pytest.approx([0.05, 0.07, 0.08, 0.07, 0.05, 0.04])
    # Outcomes past a sequence's length are not replayed; lengths broadcast over leading axes.
    ones = np.ones((2, 3, 4), bool)
    np.testing.assert_array_equal(rule_replay.replay_final(ones, np.array([0, 1, 4]), 0.5, 0.0, 1.0, 0.0625, "constant"),
                                  [[0.5, 0.5625, 0.75]] * 2)
    assert rule_replay.replay_final(np.zeros((3, 0), bool), 0, 0.5, 0.0, 1.0, 0.1).tolist() == [0.5] * 3


@pytest.mark.parametrize("rule", ["vdr", "constant", "fixed"])
@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(st.lists(st.lists(st.booleans(), max_size=30), min_size=1, max_size=12))
def test_replay_final_is_the_simulators_value_bit_for_bit(rule, seqs):
    lengths = np.array([len(s) for s in seqs])
    padded = np.ones((len(seqs), 30), bool)     # outcomes past a sequence's end must not count
    for i, s in enumerate(seqs):
        padded[i, :len(s)] = s
    params = (0.04, 0.002, 0.08, 0.0015)        # Table VIII: values that do round
    got = rule_replay.replay_final(padded, lengths, *params, rule)
    for g, s in zip(got, seqs):
        assert g == (rules.replay(s, *params, rule)[-1] if s else params[0])


def test_at_bounds():
    lo, hi = rule_replay.at_bounds([0.002, 0.002 + 1e-13, 0.0021, 0.08 - 1e-13, 0.0799, 0.08], 0.002, 0.08)
    assert lo.tolist() == [True, True, False, False, False, False]
    assert hi.tolist() == [False, False, False, True, False, True]


def test_longest_streaks():
    assert streak_lengths.longest_streaks([True, True, False, True, True, True, False, False]) == (3, 2)
    assert streak_lengths.longest_streaks([]) == (0, 0)
    assert streak_lengths.longest_streaks([False]) == (0, 1)


# --- sturdier statistics (issue 11) -------------------------------------------------------------


def test_relative_span_and_range_guard():
    x = np.array([0.0, 0.5, 0.2, 0.3, 1.0, 1.0])
    runs = np.array(["a", "a", "b", "b", "c", "c"])
    # spans 0.5, 0.1, 0.0 over a range of 2: mean 0.2 / 2 = 0.1
    assert bimodality.relative_span(x, runs, -1.0, 1.0) == pytest.approx(0.1)
    assert bimodality.wide_enough(0.5) and not bimodality.wide_enough(0.49)
    assert bimodality.wide_enough([0.2, 0.7]).tolist() == [False, True]


def test_range_guard_rejects_a_narrow_bell_and_passes_a_wide_bimodal_sample():
    rng = np.random.default_rng(0)
    lo, hi, runs = 0.002, 0.15, np.repeat(np.arange(20), 15)
    bell = np.round(rng.normal(0.075, 0.006, 300) / 0.0025) * 0.0025   # ~30 lattice values around p_initial
    wide = np.where(rng.random(300) < 0.5, lo, hi) + rng.normal(0, 0.003, 300)
    assert not bimodality.wide_enough(bimodality.relative_span(bell, runs, lo, hi))
    assert bimodality.wide_enough(bimodality.relative_span(wide, runs, lo, hi))


def test_holm_on_a_known_vector():
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted 0.005, 0.01, 0.03, 0.04 -> 4*0.005, 3*0.01, 2*0.03, 1*0.04 = 0.02, 0.03, 0.06, 0.06 (monotone)
    assert pvalues.holm(p) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert pvalues.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    out = pvalues.holm([0.01, np.nan, 0.02])   # NaN stays NaN and is not counted: m = 2
    assert np.isnan(out[1]) and out[[0, 2]] == pytest.approx([0.02, 0.02])


def test_run_bootstrap_ci_covers_the_truth_and_is_seeded():
    truth, R, n = 0.3, 40, 15
    cover = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        k = rng.binomial(n, truth, R)
        ci = bootstrap.run_bootstrap_ci(np.stack([k, np.full(R, n)], axis=1), lambda s: s[..., 0] / s[..., 1], rng, 500)
        assert ci["low"] <= ci["estimate"] <= ci["high"]
        cover += ci["low"] <= truth <= ci["high"]
    assert cover >= 34   # nominal 95 %: 38 of 40 expected
    per_run = np.stack([np.arange(10), np.full(10, 10)], axis=1)
    a = bootstrap.run_bootstrap_ci(per_run, lambda s: s[..., 0] / s[..., 1], np.random.default_rng(1), 200)
    b = bootstrap.run_bootstrap_ci(per_run, lambda s: s[..., 0] / s[..., 1], np.random.default_rng(1), 200)
    assert a == b and a["estimate"] == pytest.approx(0.45)


def test_kappa_of_tables_matches_cohen_kappa():
    t = np.array([[[5, 1, 0], [2, 6, 1], [0, 1, 4]], [[3, 0, 0], [0, 3, 0], [0, 0, 3]]])
    assert agreement.kappa_of_tables(t) == pytest.approx([agreement.cohen_kappa(t[0]), 1.0])
    assert np.isnan(agreement.kappa_of_tables(np.zeros((3, 3))))


def test_independent_finals_are_the_replayed_rule():
    rng = np.random.default_rng(0)
    finals = rule_replay.independent_finals([1.0, 0.0, 0.5], [3, 2, 0], {"p_initial": 0.5, "p_min": 0.0, "p_max": 1.0, "delta": 0.1},
                                      rng, 4, "vdr")
    # 3 successes under the VDR: +0.1 +0.2 +0.3, clipped at p_max 1; 2 failures: -0.1 -0.2; no outcome: p_initial
    assert finals.shape == (4, 3)
    assert finals[:, 0] == pytest.approx(1.0)
    assert finals[:, 1] == pytest.approx(0.2) and finals[:, 2] == pytest.approx(0.5)


def test_empirical_pvalue():
    assert pvalues.empirical_pvalue(5.0, [1, 2, 3, 6]) == pytest.approx(2 / 5)
    assert pvalues.empirical_pvalue(0.0, [1, 2, 3]) == pytest.approx(1.0)
    assert math.isnan(pvalues.empirical_pvalue(math.nan, [1, 2]))


def test_longest_streaks_by_group_equals_the_loop_per_group():
    rng = np.random.default_rng(5)
    lengths = rng.integers(0, 30, 200)
    lengths[:3] = 0                                   # empty groups, also at the start
    group = np.repeat(np.arange(len(lengths)), lengths)
    success = rng.random(len(group)) < rng.uniform(0.1, 0.9, len(lengths))[group]
    up, down = streak_lengths.longest_streaks_by_group(success, group, len(lengths))
    start = np.cumsum(lengths) - lengths
    want = [streak_lengths.longest_streaks(success[s:s + n]) for s, n in zip(start, lengths)]
    assert up.tolist() == [a for a, _ in want] and down.tolist() == [b for _, b in want]
    # A streak does not run on from one group into the next.
    up, down = streak_lengths.longest_streaks_by_group([True, True, True, True, False], [0, 0, 1, 1, 1], 3)
    assert up.tolist() == [2, 2, 0] and down.tolist() == [0, 1, 0]


# --- equivalence of the dispersion index to the binomial's -------------------------------------

def _decisions(p, d, m=equivalence.MARGIN, sets=600, seed=0, n=15, runs=20):
    g = rng(seed)
    counts = equivalence.draw_counts(n, p, d, (sets, runs), g)
    return np.array([r["decision"] for r in equivalence.equivalence(counts, n, m, g, n_boot=500, points=0)])


def test_count_family_has_the_mean_and_dispersion_asked_for():
    g = rng(50)
    for p in (0.4, 0.15):
        for d in (0.3, 1 / equivalence.MARGIN, 1.0, equivalence.MARGIN, 6.0):
            k = equivalence.draw_counts(15, p, d, (4000, 20), g)
            assert k.min() >= 0 and k.max() <= 15
            assert k.mean() / 15 == pytest.approx(p, abs=0.01)
            assert np.nanmean(equivalence.dispersion_of(k, 15)) == pytest.approx(d, rel=0.05)
    assert equivalence.smallest_dispersion(15, 0.4) == pytest.approx(0.0)     # 6 of 15: a count without spread
    assert equivalence.smallest_dispersion(15, 0.3) == pytest.approx(0.5 * 0.5 / (15 * 0.3 * 0.7))


@pytest.mark.parametrize("p", [0.4, 0.15])
def test_equivalence_size_at_the_margins_is_at_most_alpha(p):
    # Counts whose dispersion is exactly on a margin are declared equivalent at most alpha of the
    # time (binomial 3-sigma allowance for 600 data sets); the old rule ("GoF does not reject")
    # called most of them binomial.
    for d in (equivalence.MARGIN, 1 / equivalence.MARGIN):
        rate = np.mean(_decisions(p, d, seed=int(100 * p + 10 * d)) == "equivalent")
        assert rate <= pvalues.ALPHA + 3 * math.sqrt(pvalues.ALPHA * (1 - pvalues.ALPHA) / 600), (p, d, rate)


def test_equivalence_has_its_power_inside_the_margin():
    # The margin is chosen for 80 % power at D = 1 and 20 runs (chi-square approximation); on
    # binomial counts the test reaches at least that, and less half way to the margin.
    at_one = np.mean(_decisions(0.4, 1.0, seed=1) == "equivalent")
    half = np.mean(_decisions(0.4, math.sqrt(equivalence.MARGIN), seed=2) == "equivalent")
    assert at_one >= 0.75 and 0.1 < half < at_one
    # Far beyond the margin the test refutes; at the margin it refutes at most alpha.
    assert np.mean(_decisions(0.4, 8.0, seed=3) == "different") > 0.8
    assert np.mean(_decisions(0.4, equivalence.MARGIN, seed=4) == "different") <= pvalues.ALPHA + 0.027


def test_equivalence_interval_and_decision_agree():
    g = rng(60)
    m = equivalence.MARGIN
    for d in (0.2, 0.5, 1.0, 1.8, 2.6, 4.0, 9.0):
        for k in equivalence.draw_counts(15, 0.4, d, (3, 20), g):
            r = equivalence.equivalence(k, 15, m, g, n_boot=500)[0]
            assert r["low"] <= r["dispersion"] <= r["high"]
            inside, beyond = 1 / m < r["low"] and r["high"] < m, r["low"] > m or r["high"] < 1 / m
            assert (r["decision"] == "equivalent") == inside and (r["decision"] == "different") == beyond
            assert r["smallest_margin"] == pytest.approx(max(r["high"], 1 / r["low"], 1.0))
            assert (r["smallest_margin"] < m) == (r["decision"] == "equivalent")
    assert equivalence.equivalence([0, 0, 0], 15, m, g)[0]["decision"] == "undefined"
    assert equivalence.equivalence([15, 15], 15, m, g)[0]["decision"] == "undefined"


def test_margin_and_runs_needed_by_the_chi_square_approximation():
    m = equivalence.margin_for_power(20, 0.05, 0.8)
    assert equivalence.chi2_probabilities(1.0, [20], m, 0.05)[0][0] == pytest.approx(0.8, abs=1e-6)
    # The 2.4 is the one-sided (upper margin only) answer; both margins need a wider one.
    assert 2.6 < m < 2.7 and equivalence.MARGIN == round(m, 2)
    assert equivalence.runs_needed(1.0, m) <= 20
    near = [equivalence.runs_needed(d, m) for d in (1.5, 2.0, 2.3)]
    assert near == sorted(near) and near[0] > 20
    assert equivalence.runs_needed(m, m) is None and equivalence.runs_needed(float("nan"), m) is None
    assert equivalence.runs_needed(8.0, m) < 20


def test_vectorised_dip_pvalues_and_bimodality_coefficients_equal_the_scalar_ones():
    import diptest

    g = rng(70)
    x = np.concatenate([g.normal(size=(4, 120)), g.normal(2.5, 1, size=(4, 120))], axis=1)
    noise = g.uniform(-0.01, 0.01, size=(4, 5, 240))
    assert bimodality.jittered_dip_pvalues(x, noise) == pytest.approx(
        [np.median([diptest.diptest(r + e)[1] for e in jit]) for r, jit in zip(x, noise)], abs=1e-15)
    for n in (4, 30, 300, 5000):
        y = g.normal(size=n)
        assert bimodality.dip_pvalues([diptest.diptest(y)[0]], n)[0] == pytest.approx(diptest.diptest(y)[1], abs=1e-15)
    assert bimodality.bimodality_coefficients(x) == pytest.approx([bimodality.bimodality_coefficient(r) for r in x], rel=1e-12)
    assert math.isnan(bimodality.bimodality_coefficients(np.ones((1, 10)))[0])
