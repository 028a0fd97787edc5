"""The streak arithmetic (pipelines.stats.streak_lengths) and the given-data sensitivity indices (pipelines.stats.sensitivity_indices).

Known answers (enumeration of every outcome sequence, a slow explicit Markov chain, closed forms,
the analytic indices of the Ishigami function) and seeded Monte-Carlo checks.
"""
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import qmc

from pipelines.stats import sensitivity_indices, streak_lengths

QS = [0.0, 0.1, 0.3, 0.5, 0.77, 0.9, 1.0]


def rng(seed=0):
    return np.random.default_rng(seed)


# --- longest_run_probability -------------------------------------------------------------------

def brute_force(n, q, k):
    """Sum of q^s (1 - q)^(n - s) over the 2^n outcome sequences whose longest run of 1s is >= k."""
    seq = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
    run = np.zeros(2**n, dtype=int)
    longest = np.zeros(2**n, dtype=int)
    for j in range(n):
        run = (run + 1) * seq[:, j]
        longest = np.maximum(longest, run)
    s = seq.sum(axis=1)
    weight = np.float64(q) ** s * np.float64(1 - q) ** (n - s)
    return float(weight[longest >= k].sum())


def chain(n, q, k):
    """P(run of k in n trials) by the explicit chain: states 0..k-1 of the current run, absorbed at k."""
    state = np.zeros(k)
    state[0] = 1.0
    absorbed = 0.0
    for _ in range(n):
        absorbed += q * state[-1]
        state = np.concatenate([[(1 - q) * state.sum()], q * state[:-1]])
    return absorbed


@pytest.mark.parametrize("n", range(13))
def test_longest_run_probability_equals_enumeration(n):
    for k in sorted({1, 2, 3, 5, n, n + 1}):
        want = [brute_force(n, q, k) for q in QS]
        got = streak_lengths.longest_run_probability(n, QS, k)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15, err_msg=f"n={n} k={k}")
    # k > n: no run of k fits; q = 0: never a success; q = 1: a run of n.
    assert np.all(streak_lengths.longest_run_probability(n, QS, n + 1) == 0)
    assert all(streak_lengths.longest_run_probability(n, 0.0, k) == 0 for k in range(1, 5))
    assert streak_lengths.longest_run_probability(n, 1.0, max(n, 1)) == (1.0 if n >= 1 else 0.0)


def test_longest_run_probability_by_hand():
    # Strings of 10 bits with no 111: the tribonacci number 504.
    assert streak_lengths.longest_run_probability(10, 0.5, 3) == pytest.approx(1 - 504 / 1024, rel=1e-14)
    # k = 1: at least one success.
    q = np.array([0.01, 0.3, 0.99])
    np.testing.assert_allclose(streak_lengths.longest_run_probability(17, q, 1), 1 - (1 - q) ** 17, rtol=1e-13)
    # k <= 0: a run of no trials is always there, even in no trials.
    assert np.all(streak_lengths.longest_run_probability([0, 5], 0.2, 0) == 1)


def test_longest_run_probability_equals_explicit_chain_for_long_sequences():
    for k in (1, 4, 40):
        for q in (0.05, 0.5, 0.93):
            assert streak_lengths.longest_run_probability(300, q, k) == pytest.approx(chain(300, q, k), rel=1e-11, abs=1e-15)


def test_rare_run_keeps_its_relative_precision():
    # q^k = 1e-20: P = q^k (1 + (n - k)(1 - q)) up to O(n^2 q^2k); 1 - P(no run) would round to 0.
    q, k, n = 0.01, 10, 50
    assert streak_lengths.longest_run_probability(n, q, k) == pytest.approx(q**k * (1 + (n - k) * (1 - q)), rel=1e-12)


def test_longest_run_probability_broadcasts_n_against_q():
    q = np.array([0.2, 0.5, 0.5, 0.9])
    n = np.arange(31)
    grid = streak_lengths.longest_run_probability(n[:, None], q[None, :], 4)
    assert grid.shape == (31, 4)
    for i in (0, 3, 4, 17, 30):
        for j in range(4):
            assert grid[i, j] == streak_lengths.longest_run_probability(n[i], q[j], 4)
    assert streak_lengths.longest_run_probability(5, 0.5, 2).shape == ()
    np.testing.assert_array_equal(grid[:, 1], grid[:, 2])


def test_longest_run_probability_agrees_with_monte_carlo():
    n, k, q, B = 200, 8, 0.6, 20000
    ok = (rng(8).random((B, n)) < q).astype(int)
    c = np.concatenate([np.zeros((B, 1), int), np.cumsum(ok, axis=1)], axis=1)
    seen = np.any(c[:, k:] - c[:, :-k] == k, axis=1)  # some window of k trials is all successes
    p_hat = seen.mean()
    p = float(streak_lengths.longest_run_probability(n, q, k))
    assert abs(p_hat - p) < 4 * math.sqrt(p * (1 - p) / B)


def test_longest_run_probability_is_monotone_in_n_and_q():
    q = np.linspace(0, 1, 201)
    for k in (1, 3, 20):
        grid = streak_lengths.longest_run_probability(np.arange(1001)[:, None], q[None, :], k)
        assert np.all(np.diff(grid, axis=0) >= 0)        # exact: P only accumulates
        assert np.all(np.diff(grid, axis=1) >= -1e-12)   # up to rounding
        assert np.all((grid >= 0) & (grid <= 1))


def test_longest_run_probability_rejects_bad_arguments():
    with pytest.raises(ValueError):
        streak_lengths.longest_run_probability(10, 1.2, 3)
    with pytest.raises(ValueError):
        streak_lengths.longest_run_probability(-1, 0.5, 3)
    with pytest.raises(ValueError):
        streak_lengths.longest_run_probability(2.5, 0.5, 3)


# --- trips_needed ------------------------------------------------------------------------------

@pytest.mark.parametrize("k, level", [(1, 0.5), (5, 0.5), (5, 0.9), (12, 0.25)])
def test_trips_needed_is_the_smallest_n(k, level):
    q = np.linspace(0, 1, 41)
    n = streak_lengths.trips_needed(q, k, level, n_max=20000)
    finite = np.isfinite(n)
    assert not finite[0] and finite[-20:].all()
    # Not reached: the probability after n_max trials is below the level (a rare streak, or q = 0).
    assert np.all(streak_lengths.longest_run_probability(20000, q[~finite], k) < level)
    nf = n[finite].astype(int)
    assert np.all(streak_lengths.longest_run_probability(nf, q[finite], k) >= level)
    assert np.all(streak_lengths.longest_run_probability(nf - 1, q[finite], k) < level)
    assert np.all(nf >= k)


def test_trips_needed_closed_form_for_k_1():
    # P = 1 - (1 - q)^n, so n = ceil(log(1 - level) / log(1 - q)) (q chosen away from integer ratios).
    q = np.array([0.1, 0.23, 0.6])
    np.testing.assert_array_equal(streak_lengths.trips_needed(q, 1, 0.5), np.ceil(np.log(0.5) / np.log(1 - q)))


def test_trips_needed_edges():
    for level in (0.25, 0.5, 1.0):
        assert streak_lengths.trips_needed(1.0, 7, level) == 7
    assert streak_lengths.trips_needed(0.0, 7) == np.inf
    assert streak_lengths.trips_needed(0.3, 5, 0.0) == 0
    # Not reached within n_max: inf, and the probability at n_max is indeed below the level.
    assert streak_lengths.trips_needed(0.2, 10, 0.5, n_max=1000) == np.inf
    assert streak_lengths.longest_run_probability(1000, 0.2, 10) < 0.5
    assert streak_lengths.trips_needed([[0.5, 0.0]], 3).shape == (1, 2)
    with pytest.raises(ValueError):
        streak_lengths.trips_needed(0.5, 3, level=1.5)


# --- first_order -------------------------------------------------------------------------------

def ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def test_first_order_recovers_the_ishigami_indices():
    g = rng(0)
    x = g.uniform(-np.pi, np.pi, size=(4096, 3))
    y = ishigami(x)
    res = [sensitivity_indices.first_order(x[:, i], y, g, bins=16) for i in range(3)]
    for r, want in zip(res, [0.3139, 0.4424, 0.0]):
        assert r["S_corrected"] == pytest.approx(want, abs=0.05)
        assert r["bins"] == 16 and r["n"] == 4096
        assert r["null_mean"] == pytest.approx(15 / 4095, rel=0.1)
    assert res[0]["p_value"] < 0.01 and res[1]["p_value"] < 0.01
    assert res[2]["p_value"] > 0.01


def sobol_design(seed, noise=0.05):
    """64 cells of a scrambled Sobol sample over 5 inputs: a 4-level input, a 2-level input,
    three continuous ones; y = the 4-level input's level + N(0, noise^2)."""
    g = rng(seed)
    u = qmc.Sobol(d=5, scramble=True, rng=g).random(64)
    frame = pd.DataFrame({"level4": np.floor(4 * u[:, 0]), "level2": np.floor(2 * u[:, 1]),
                          "a": u[:, 2], "b": u[:, 3], "c": u[:, 4]})
    frame["y"] = frame["level4"] + noise * g.normal(size=64)
    return frame, g


def test_first_order_of_a_pure_level_effect_and_an_independent_input():
    frame, g = sobol_design(0)
    level = sensitivity_indices.first_order(frame["level4"], frame["y"], g)
    assert level["bins"] == 4 and level["n"] == 64
    assert level["S"] > 0.99 and level["S_corrected"] > 0.99
    assert level["p_value"] == pytest.approx(1 / 1001)
    # An input drawn independently of the design and of y.
    indep = sensitivity_indices.first_order(g.uniform(size=64), frame["y"], g)
    assert indep["bins"] == 8
    assert indep["null_mean"] == pytest.approx(7 / 63, abs=0.01)   # E = (G - 1) / (n - 1) exactly
    assert indep["S_corrected"] < 0.1
    assert indep["p_value"] > 0.05
    # The design's own 2-level input is stratified against the 4-level one: 8 cells per pair.
    two = sensitivity_indices.first_order(frame["level2"], frame["y"], g)
    assert two["bins"] == 2 and two["S_corrected"] < 0.1 and two["p_value"] > 0.05


def test_first_order_null_gives_uniform_pvalues():
    p = []
    for seed in range(200):
        frame, g = sobol_design(seed)
        p.append(sensitivity_indices.first_order(g.uniform(size=64), frame["y"], g, permutations=200)["p_value"])
    p = np.array(p)
    assert 0.01 <= np.mean(p < 0.05) <= 0.10
    assert 0.35 <= np.mean(p < 0.5) <= 0.65


def test_first_order_by_hand():
    # Group means 0.5 and 2.5 about 1.5: between 1, total variance 1.25.
    r = sensitivity_indices.first_order([0, 0, 1, 1], [0.0, 1.0, 2.0, 3.0], rng(), permutations=50)
    assert r["S"] == pytest.approx(0.8, rel=1e-14)
    assert r["bins"] == 2 and r["n"] == 4
    assert r["S_corrected"] == pytest.approx(max(0.0, (r["S"] - r["null_mean"]) / (1 - r["null_mean"])))
    # The p-value is (1 + m) / (P + 1) for a count m, the smallest possible 1 / (P + 1).
    m = r["p_value"] * 51 - 1
    assert m == pytest.approx(round(m)) and 0 <= round(m) <= 50


def test_group_by_levels_or_by_rank():
    np.testing.assert_array_equal(sensitivity_indices.group([3.0, 1.0, 3.0, 2.0], 8), [2, 0, 2, 1])
    labels = sensitivity_indices.group(rng(1).normal(size=10), 4)
    assert sorted(np.bincount(labels)) == [2, 2, 3, 3]
    # Ties ranked stably: the four 1s are ranks 1..4, split 2 | 2 by the boundary at rank 3.
    np.testing.assert_array_equal(sensitivity_indices.group([2, 1, 1, 1, 1, 0], 2), [1, 0, 0, 1, 1, 0])


def test_first_order_drops_missing_pairs():
    frame, _ = sobol_design(3)
    x, y = frame["a"].to_numpy().copy(), frame["y"].to_numpy().copy()
    x[[1, 5]] = np.nan
    y[[5, 9, 20]] = np.nan
    keep = np.isfinite(x) & np.isfinite(y)
    r = sensitivity_indices.first_order(x, y, rng(4))
    assert r["n"] == 60
    assert r == sensitivity_indices.first_order(x[keep], y[keep], rng(4))


def test_first_order_undefined_cases():
    g = rng()
    for r in (sensitivity_indices.first_order(np.arange(10.0), np.full(10, 0.1), g),    # constant y
              sensitivity_indices.first_order(np.ones(10), np.arange(10.0), g),         # one group
              sensitivity_indices.first_order([0, 1, 1], [1.0, 2.0, 3.0], g),           # n < 4
              sensitivity_indices.first_order([0, 1, 0, 1, 2], [1.0, np.nan, np.nan, 2.0, np.nan], g)):
        assert math.isnan(r["S"]) and math.isnan(r["S_corrected"]) and math.isnan(r["p_value"])
    r = sensitivity_indices.first_order(np.arange(10.0), np.full(10, 0.1), g)
    assert r["n"] == 10 and r["bins"] == 8
    assert sensitivity_indices.first_order(np.ones(10), np.arange(10.0), g)["bins"] == 1
    assert sensitivity_indices.first_order([0, 1, 0, 1, 2], [1.0, np.nan, np.nan, 2.0, np.nan], g)["n"] == 2


# --- table -------------------------------------------------------------------------------------

def test_table_shape_order_and_determinism():
    frame, _ = sobol_design(5)
    frame["z"] = frame["a"] + frame["y"]
    frame.loc[[0, 7], "z"] = np.nan
    inputs, outputs = ["level4", "level2", "a"], ["z", "y"]
    t = sensitivity_indices.table(frame, inputs, outputs, rng(11), permutations=100)
    assert list(t.columns) == ["output", "input", "S", "S_corrected", "S_low", "S_high", "null_mean", "p_value",
                               "S_rbd", "S_rbd_low", "S_rbd_high", "bins", "n"]
    assert len(t) == 6
    assert list(zip(t["output"], t["input"])) == [(o, i) for o in outputs for i in inputs]
    assert list(t["n"]) == [62] * 3 + [64] * 3
    assert list(t["bins"]) == [4, 2, 8] * 2
    pd.testing.assert_frame_equal(t, sensitivity_indices.table(frame, inputs, outputs, rng(11), permutations=100))
    # The same draws, in the same order, as calling first_order pair by pair.
    g = rng(11)
    for row in t.itertuples():
        want = sensitivity_indices.first_order(frame[row.input], frame[row.output], g, permutations=100)
        assert (row.S, row.null_mean, row.p_value) == (want["S"], want["null_mean"], want["p_value"])
    other = sensitivity_indices.table(frame, inputs, outputs, rng(12), permutations=100)
    assert not np.array_equal(other["null_mean"], t["null_mean"])
    np.testing.assert_array_equal(other["S"], t["S"])


def _ishigami(n: int, seed: int):
    from scipy.stats import qmc

    x = -np.pi + 2 * np.pi * qmc.Sobol(3, scramble=True, seed=seed).random(n)
    return x, np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])


ISHIGAMI_S1 = np.array([0.3139, 0.4424, 0.0])      # a = 7, b = 0.1 (Ishigami & Homma 1990)


def test_on_ishigami_at_the_regime_size_the_correlation_ratio_beats_rbd_fast():
    """Side by side at n = 64 (the cells of one regime read-out): the hand-written estimator's
    error is smaller than SALib's RBD-FAST's on every input, and RBD-FAST's interval covers the
    truth; the reason forage keeps the former and reports the latter beside it (docs/analysis.md)."""
    hand, rbd, covered = [], [], []
    for r in range(30):
        x, y = _ishigami(64, r)
        g = rng(r)
        hand.append([sensitivity_indices.first_order(x[:, i], y, g, bins=8, permutations=100)["S"] for i in range(3)])
        f = [sensitivity_indices.rbd_fast(x[:, i], y, g) for i in range(3)]
        rbd.append([d["S_rbd"] for d in f])
        covered.append([d["S_rbd_low"] <= s <= d["S_rbd_high"] for d, s in zip(f, ISHIGAMI_S1)])
    rmse = lambda v: np.sqrt(((np.array(v) - ISHIGAMI_S1) ** 2).mean(axis=0))
    assert (rmse(hand) < rmse(rbd)).all(), (rmse(hand), rmse(rbd))
    assert np.mean(covered, axis=0).min() >= 0.8
    # Both see the order of importance: x2 > x1 > x3.
    for v in (hand, rbd):
        m = np.mean(v, axis=0)
        assert m[1] > m[0] > m[2]


def test_the_interval_of_the_corrected_index_brackets_it_and_shrinks_with_more_cells():
    widths = []
    for n in (64, 512):
        x, y = _ishigami(n, 3)
        r = sensitivity_indices.first_order(x[:, 1], y, rng(3), bins=8, permutations=100)
        assert r["S_low"] <= r["S_corrected"] <= r["S_high"]
        widths.append(r["S_high"] - r["S_low"])
    assert widths[1] < 0.6 * widths[0]
