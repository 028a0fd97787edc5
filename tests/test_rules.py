"""The learning rules (paper Sec. IV, Algorithms 1 and 2) on hand-made sequences with known answers.

Values are dyadic fractions where exact answers are asserted, so float rounding cannot hide or
fake a difference.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forage import rules

# p0 = 1/2, delta = 1/16, bounds [1/8, 3/4]: every value below is exact in binary.
P0, P_MIN, P_MAX, DELTA = 0.5, 0.125, 0.75, 0.0625
# outcome, P after it, (n_succ, n_fail) after it
TABLE = [
    (True, 0.5625, (1, 0)),    # 0.5 + 1/16
    (True, 0.6875, (2, 0)),    # + 2/16
    (True, 0.75, (3, 0)),      # min(3/4, 0.6875 + 3/16 = 0.875): clamped at p_max
    (False, 0.6875, (0, 1)),   # failure resets n_succ; 3/4 - 1/16 (from the clamped value)
    (False, 0.5625, (0, 2)),   # - 2/16
    (False, 0.375, (0, 3)),    # - 3/16
    (False, 0.125, (0, 4)),    # - 4/16 = 1/8 exactly p_min
    (False, 0.125, (0, 5)),    # max(1/8, 1/8 - 5/16): clamped at p_min
    (True, 0.1875, (1, 0)),    # success resets n_fail; 1/8 + 1/16
    (False, 0.125, (0, 1)),    # max(1/8, 3/16 - 1/16)
]


def _step_array(p, ns, nf, ok):
    return rules.vdr(p, ns, nf, np.array(ok), np.array(not ok), P_MIN, P_MAX, DELTA)


def test_vdr_hand_made_sequence():
    p, ns, nf = np.array(P0), np.array(0), np.array(0)
    for ok, want_p, want_counts in TABLE:
        p, ns, nf = _step_array(p, ns, nf, ok)
        assert float(p) == want_p
        assert (int(ns), int(nf)) == want_counts


def test_vdr_sequence_hand_made():
    assert rules.vdr_sequence([ok for ok, _, _ in TABLE], P0, P_MIN, P_MAX, DELTA) == [p for _, p, _ in TABLE]
    assert rules.vdr_sequence([], P0, P_MIN, P_MAX, DELTA) == []


def test_vdr_no_event_leaves_state_unchanged():
    p, ns, nf = rules.vdr(np.array([0.3, 0.4]), np.array([2, 0]), np.array([0, 3]),
                          np.array([False, False]), np.array([False, False]), P_MIN, P_MAX, DELTA)
    np.testing.assert_array_equal(p, [0.3, 0.4])
    np.testing.assert_array_equal(ns, [2, 0])
    np.testing.assert_array_equal(nf, [0, 3])


def test_vdr_does_not_modify_its_arguments():
    p, ns, nf = np.array([0.5, 0.5]), np.array([1, 0]), np.array([0, 1])
    succ, fail = np.array([True, False]), np.array([False, True])
    before = [a.copy() for a in (p, ns, nf, succ, fail)]
    out = rules.vdr(p, ns, nf, succ, fail, P_MIN, P_MAX, DELTA)
    for a, b in zip((p, ns, nf, succ, fail), before):
        np.testing.assert_array_equal(a, b)
    assert all(o is not a for o in out for a in (p, ns, nf))


def test_vdr_counters_persist_across_bound():
    # At the bound the success streak keeps counting: the next step size is still n * delta.
    p, ns, nf = np.array(P_MAX), np.array(0), np.array(0)
    for _ in range(4):
        p, ns, nf = _step_array(p, ns, nf, True)
    assert (float(p), int(ns), int(nf)) == (P_MAX, 4, 0)
    p, ns, nf = _step_array(p, ns, nf, False)
    assert (float(p), int(ns), int(nf)) == (P_MAX - DELTA, 0, 1)


def _replay_masked(outcomes: np.ndarray, present: np.ndarray):
    """Array rule over a (T, R) grid where row r has an event at t only if present[t, r]."""
    T, R = outcomes.shape
    p, ns, nf = np.full(R, P0), np.zeros(R, np.int64), np.zeros(R, np.int64)
    trace = np.empty((T, R))
    for t in range(T):
        p, ns, nf = rules.vdr(p, ns, nf, present[t] & outcomes[t], present[t] & ~outcomes[t], P_MIN, P_MAX, DELTA)
        trace[t] = p
    return trace


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.lists(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=12, max_size=12), min_size=1, max_size=40))
def test_array_rule_equals_scalar_replay(grid):
    # grid[t][r] = (event present, success): several independent robots, events at different steps.
    g = np.array(grid, dtype=bool)
    present, outcomes = g[..., 0], g[..., 1]
    trace = _replay_masked(outcomes, present)
    for r in range(present.shape[1]):
        seq = rules.vdr_sequence(list(outcomes[present[:, r], r]), P0, P_MIN, P_MAX, DELTA)
        np.testing.assert_array_equal(trace[present[:, r], r], seq)  # exact, not approximate
        assert all(P_MIN <= v <= P_MAX for v in seq)


def test_vdr_bounds_broadcast_per_type():
    # Trailing type axis: different bounds per type broadcast against (..., 2).
    p = np.array([[0.1, 0.1]])
    p_new, _, _ = rules.vdr(p, np.zeros((1, 2), int), np.array([[5, 5]]), np.zeros((1, 2), bool),
                            np.ones((1, 2), bool), np.array([0.05, 0.0]), np.array([1.0, 1.0]), np.array([0.01, 0.01]))
    np.testing.assert_allclose(p_new, [[0.05, 0.04]])  # 0.1 - 6 * 0.01, bounded below by 0.05 for type 1 only


# ---------------------------------------------------------------------------------------------
# The per-type rule (Algorithm 2): rules.vdr with a trailing type axis and one-hot masks.


def _typed(p, ns, nf, kind: int, ok: bool, p_min=P_MIN, p_max=P_MAX, delta=DELTA):
    """One event of object type ``kind`` (1 or 2) for a single robot, as trial.run applies it."""
    onehot = np.array([kind == 1, kind == 2])
    return rules.vdr(p, ns, nf, onehot & ok, onehot & (not ok), p_min, p_max, delta)


def test_per_type_rule_hand_made():
    p, ns, nf = np.array([P0, P0]), np.zeros(2, int), np.zeros(2, int)
    # Type 2: two failures, so n_fail_2 = 2.
    for _ in range(2):
        p, ns, nf = _typed(p, ns, nf, 2, False)
    assert p.tolist() == [P0, P0 - DELTA - 2 * DELTA] and nf.tolist() == [0, 2]
    p2, ns2, nf2 = p[1], ns[1], nf[1]
    # Type-1 events of both outcomes: type 2's P and counters are untouched, its failure streak
    # is not reset by a type-1 success.
    for ok in (True, True, False, True):
        p, ns, nf = _typed(p, ns, nf, 1, ok)
        assert (p[1], ns[1], nf[1]) == (p2, ns2, nf2)
    assert p[0] == P0 + 3 * DELTA  # S (+1), S (+2), F (-1), S (+1, new streak)
    assert (ns[0], nf[0]) == (1, 0)
    # The type-2 failure streak resumes at 3: step of 3 * delta.
    p, ns, nf = _typed(p, ns, nf, 2, False)
    assert p[1] == p2 - 3 * DELTA and nf[1] == 3
    # And type 1 is untouched by that type-2 event.
    assert p[0] == P0 + 3 * DELTA and ns[0] == 1


def test_per_type_rule_equals_scalar_replay_per_type():
    rng = np.random.default_rng(7)
    kinds = rng.integers(1, 3, size=200)
    oks = rng.random(200) < 0.45
    p, ns, nf = np.array([P0, P0]), np.zeros(2, int), np.zeros(2, int)
    trace = []
    for k, ok in zip(kinds, oks):
        p, ns, nf = _typed(p, ns, nf, int(k), bool(ok))
        trace.append(p.copy())
    trace = np.array(trace)
    for k in (1, 2):
        sel = kinds == k
        np.testing.assert_array_equal(trace[sel, k - 1], rules.vdr_sequence(list(oks[sel]), P0, P_MIN, P_MAX, DELTA))


# ---------------------------------------------------------------------------------------------
# streak_to_bound and the assignment probability.


@pytest.mark.parametrize("distance, delta, k", [
    (0.0, 0.1, 0), (-1.0, 0.1, 0), (1.0, 0.0, -1),
    (6.0, 1.0, 3),    # 1 + 2 + 3 = 6 exactly
    (6.5, 1.0, 4),
    (1.0, 1.0, 1),
    (0.078, 0.0015, 10),  # Set II P1, p_min to p_max: 52 deltas need 1 + ... + 10 = 55
])
def test_streak_to_bound_hand_made(distance, delta, k):
    assert rules.streak_to_bound(distance, delta) == k


def test_streak_to_bound_is_the_smallest_streak():
    for units in range(1, 200):
        for delta in (1.0, 0.5, 0.25):
            d = units * delta / 3  # not always a triangular number of deltas
            k = rules.streak_to_bound(d, delta)
            assert delta * k * (k + 1) / 2 >= d
            assert delta * (k - 1) * k / 2 < d


@pytest.mark.parametrize("p_initial, p_min, p_max, delta", [
    (0.04, 0.002, 0.08, 0.0003),   # Table IV (Set I, P1)
    (0.04, 0.002, 0.08, 0.0015),   # Table VIII (Set II, P1)
    (0.075, 0.002, 0.15, 0.0025),  # Table IX (Set II, P_obj-k)
])
def test_streak_to_bound_matches_vdr_on_paper_tables(p_initial, p_min, p_max, delta):
    up = rules.streak_to_bound(p_max - p_initial, delta)
    down = rules.streak_to_bound(p_initial - p_min, delta)
    ups = rules.vdr_sequence([True] * (up + 1), p_initial, p_min, p_max, delta)
    downs = rules.vdr_sequence([False] * (down + 1), p_initial, p_min, p_max, delta)
    assert ups[up - 1] == p_max and ups[up - 2] < p_max
    assert downs[down - 1] == p_min and downs[down - 2] > p_min


def test_assignment_probability():
    pobj = np.array([[0.075, 0.075], [0.03, 0.09], [0.15, 0.002]])
    np.testing.assert_allclose(rules.assignment_probability(pobj), [0.5, 0.25, 0.15 / 0.152])
    assert rules.assignment_probability(np.ones((3, 4, 2))).shape == (3, 4)
