"""The learning rules (paper Sec. IV, Algorithms 1 and 2) on hand-made sequences with known answers.

A rule is ``rule(p, n_succ, n_fail, success, p_min, p_max, delta) -> (p, n_succ, n_fail)`` and
every entry passed to it has an outcome; an entry without an event is not passed at all.
Values are dyadic fractions where exact answers are asserted, so float rounding cannot hide or
fake a difference.
"""
from __future__ import annotations

import sys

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
# The constant-delta rule on the same outcomes plus two: the step is delta whatever the streak.
CONSTANT_TABLE = [
    (True, 0.5625, (1, 0)), (True, 0.625, (2, 0)), (True, 0.6875, (3, 0)),
    (True, 0.75, (4, 0)),      # 0.6875 + 1/16 = 3/4 exactly p_max
    (True, 0.75, (5, 0)),      # clamped at p_max; the streak still counts
    (False, 0.6875, (0, 1)), (False, 0.625, (0, 2)), (False, 0.5625, (0, 3)), (False, 0.5, (0, 4)),
    (True, 0.5625, (1, 0)),
    (False, 0.5, (0, 1)),
]
ALL_RULES = [rules.vdr, rules.constant, rules.fixed]


def _step(rule, p, ns, nf, ok):
    return rule(p, ns, nf, np.array(ok), P_MIN, P_MAX, DELTA)


@pytest.mark.parametrize("rule, table", [(rules.vdr, TABLE), (rules.constant, CONSTANT_TABLE)])
def test_rule_hand_made_sequence(rule, table):
    p, ns, nf = np.array(P0), np.array(0), np.array(0)
    for ok, want_p, want_counts in table:
        p, ns, nf = _step(rule, p, ns, nf, ok)
        assert float(p) == want_p
        assert (int(ns), int(nf)) == want_counts


def test_fixed_keeps_p_and_counts_the_streaks():
    p, ns, nf = np.array(P0), np.array(0), np.array(0)
    for ok, _, want_counts in TABLE:
        p, ns, nf = _step(rules.fixed, p, ns, nf, ok)
        assert float(p) == P0
        assert (int(ns), int(nf)) == want_counts
    assert rules.replay([True] * 30 + [False] * 30, P0, P_MIN, P_MAX, DELTA, "fixed") == [P0] * 60


def test_replay_hand_made():
    outcomes = [ok for ok, _, _ in TABLE]
    assert rules.replay(outcomes, P0, P_MIN, P_MAX, DELTA) == [p for _, p, _ in TABLE]
    assert rules.vdr_sequence(outcomes, P0, P_MIN, P_MAX, DELTA) == [p for _, p, _ in TABLE]
    assert rules.replay([ok for ok, _, _ in CONSTANT_TABLE], P0, P_MIN, P_MAX, DELTA, "constant") == \
        [p for _, p, _ in CONSTANT_TABLE]
    assert rules.replay([], P0, P_MIN, P_MAX, DELTA) == []


@pytest.mark.parametrize("rule", ALL_RULES)
def test_rule_does_not_modify_its_arguments(rule):
    p, ns, nf = np.array([0.5, 0.5, 0.25]), np.array([1, 0, 2]), np.array([0, 1, 0])
    succ = np.array([True, False, True])
    lo, hi, d = np.full(3, P_MIN), np.full(3, P_MAX), np.full(3, DELTA)
    before = [a.copy() for a in (p, ns, nf, succ, lo, hi, d)]
    out = rule(p, ns, nf, succ, lo, hi, d)
    for a, b in zip((p, ns, nf, succ, lo, hi, d), before):
        np.testing.assert_array_equal(a, b)
    assert all(o is not a for o in out for a in (p, ns, nf, succ))
    assert [o.shape for o in out] == [(3,)] * 3


def test_vdr_counters_persist_across_bound():
    # At the bound the success streak keeps counting: the next step size is still n * delta.
    p, ns, nf = np.array(P_MAX), np.array(0), np.array(0)
    for _ in range(4):
        p, ns, nf = _step(rules.vdr, p, ns, nf, True)
    assert (float(p), int(ns), int(nf)) == (P_MAX, 4, 0)
    p, ns, nf = _step(rules.vdr, p, ns, nf, False)
    assert (float(p), int(ns), int(nf)) == (P_MAX - DELTA, 0, 1)
    # Three failures from p_max take 1 + 2 + 3 deltas; then the streak of 4 at p_min.
    for _ in range(3):
        p, ns, nf = _step(rules.vdr, p, ns, nf, False)
    assert (float(p), int(ns), int(nf)) == (P_MIN, 0, 4)


def _replay_rows(rule, outcomes: np.ndarray, present: np.ndarray):
    """The rule over a (T, R) grid, as the simulator applies it: at step t only the rows with an
    event (present[t, r]) are passed to the rule, the others keep their state."""
    T, R = outcomes.shape
    p, ns, nf = np.full(R, P0), np.zeros(R, np.int64), np.zeros(R, np.int64)
    trace = np.empty((T, R))
    for t in range(T):
        rows = np.flatnonzero(present[t])
        p[rows], ns[rows], nf[rows] = rule(p[rows], ns[rows], nf[rows], outcomes[t, rows], P_MIN, P_MAX, DELTA)
        trace[t] = p
    return trace


@pytest.mark.parametrize("rule", ALL_RULES)
@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(st.lists(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=12, max_size=12), min_size=1, max_size=40))
def test_array_rule_equals_scalar_replay(rule, grid):
    # grid[t][r] = (event present, success): several independent robots, events at different steps.
    g = np.array(grid, dtype=bool)
    present, outcomes = g[..., 0], g[..., 1]
    trace = _replay_rows(rule, outcomes, present)
    for r in range(present.shape[1]):
        seq = rules.replay(list(outcomes[present[:, r], r]), P0, P_MIN, P_MAX, DELTA, rule)
        np.testing.assert_array_equal(trace[present[:, r], r], seq)  # exact, not approximate
        assert all(P_MIN <= v <= P_MAX for v in seq)


def test_bounds_broadcast_per_type():
    # Trailing type axis: different bounds per type broadcast against (..., 2).
    p = np.array([[0.1, 0.1]])
    p_new, ns, nf = rules.vdr(p, np.zeros((1, 2), int), np.array([[5, 5]]), np.zeros((1, 2), bool),
                              np.array([0.05, 0.0]), np.array([1.0, 1.0]), np.array([0.01, 0.01]))
    np.testing.assert_allclose(p_new, [[0.05, 0.04]])  # 0.1 - 6 * 0.01, bounded below by 0.05 for type 1 only
    np.testing.assert_array_equal(nf, [[6, 6]])
    p_new, _, _ = rules.constant(p, np.zeros((1, 2), int), np.zeros((1, 2), int), np.array([[True, False]]),
                                 np.array([0.0, 0.095]), np.array([0.105, 1.0]), np.array([0.01, 0.01]))
    np.testing.assert_allclose(p_new, [[0.105, 0.095]])  # each clamped by its own type's bound


@pytest.mark.parametrize("rule", ALL_RULES)
def test_parameters_per_row_equal_one_replay_per_row(rule):
    # A mixed-parameter batch: one delta and one pair of bounds per row.
    rng = np.random.default_rng(3)
    outcomes = rng.random((60, 4)) < np.array([0.2, 0.5, 0.7, 0.9])
    lo, hi, d = np.array([0.125, 0.0, 0.25, 0.125]), np.array([0.75, 1.0, 0.5, 0.875]), np.array([1, 2, 4, 8]) / 64
    p, ns, nf = np.full(4, P0), np.zeros(4, np.int64), np.zeros(4, np.int64)
    trace = []
    for t in range(60):
        p, ns, nf = rule(p, ns, nf, outcomes[t], lo, hi, d)
        trace.append(p)
    trace = np.array(trace)
    for r in range(4):
        np.testing.assert_array_equal(trace[:, r], rules.replay(outcomes[:, r], P0, lo[r], hi[r], d[r], rule))


# ---------------------------------------------------------------------------------------------
# The per-type rule (Algorithm 2): the rule applied to the slot of the event's type only.


def _typed(p, ns, nf, kind: int, ok: bool, p_min=P_MIN, p_max=P_MAX, delta=DELTA):
    """One event of object type ``kind`` (1 or 2) for a single robot: only that type's slot is
    passed to the rule, the other type keeps its P and counters."""
    p, ns, nf = p.copy(), ns.copy(), nf.copy()
    k = [kind - 1]
    p[k], ns[k], nf[k] = rules.vdr(p[k], ns[k], nf[k], np.array([ok]), p_min, p_max, delta)
    return p, ns, nf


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
        np.testing.assert_array_equal(trace[sel, k - 1], rules.replay(list(oks[sel]), P0, P_MIN, P_MAX, DELTA))


# ---------------------------------------------------------------------------------------------
# Looking rules up by name or import path.


def test_get_shipped_rules_and_import_paths(tmp_path, monkeypatch):
    assert rules.get("vdr") is rules.vdr and rules.get("constant") is rules.constant and rules.get("fixed") is rules.fixed
    assert rules.get("forage.rules:constant") is rules.constant
    assert rules.get("forage.rules.fixed") is rules.fixed
    # A user's rule from its own module: P halves its distance to the bound of the outcome.
    (tmp_path / "my_forage_rule.py").write_text(
        "import numpy as np\n"
        "def halve(p, n_succ, n_fail, success, p_min, p_max, delta):\n"
        "    n_succ = np.where(success, n_succ + 1, 0)\n"
        "    n_fail = np.where(success, 0, n_fail + 1)\n"
        "    return np.where(success, (p + p_max) / 2, (p + p_min) / 2), n_succ, n_fail\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "my_forage_rule", raising=False)
    halve = rules.get("my_forage_rule:halve")
    assert rules.replay([True, True, False], P0, P_MIN, P_MAX, DELTA, halve) == [0.625, 0.6875, 0.40625]
    assert rules.replay([True, True, False], P0, P_MIN, P_MAX, DELTA, "my_forage_rule:halve") == [0.625, 0.6875, 0.40625]


@pytest.mark.parametrize("name, match", [
    ("vdr2", "unknown learning rule"),                         # neither shipped nor a path
    ("", "learning rule"),
    ("forage.rules:nope", "cannot import"),                    # module exists, function does not
    ("no_such_module_xyz:vdr", "cannot import"),
    ("forage.rules:RULES", "not a function"),                  # exists but is a dict
])
def test_get_rejects_bad_names(name, match):
    with pytest.raises(LookupError, match=match) as e:
        rules.get(name)
    if "unknown" in match:
        assert "vdr, constant, fixed" in str(e.value)          # the message names what is valid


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
    (P0, P_MIN, P_MAX, DELTA),     # exact: 1 + 2 + 3 deltas reach p_min exactly
])
def test_streak_to_bound_matches_vdr_on_paper_tables(p_initial, p_min, p_max, delta):
    up = rules.streak_to_bound(p_max - p_initial, delta)
    down = rules.streak_to_bound(p_initial - p_min, delta)
    ups = rules.replay([True] * (up + 1), p_initial, p_min, p_max, delta)
    downs = rules.replay([False] * (down + 1), p_initial, p_min, p_max, delta)
    assert ups[up - 1] == p_max and ups[up - 2] < p_max
    assert downs[down - 1] == p_min and downs[down - 2] > p_min


def test_assignment_probability():
    pobj = np.array([[0.075, 0.075], [0.03, 0.09], [0.15, 0.002]])
    np.testing.assert_allclose(rules.assignment_probability(pobj), [0.5, 0.25, 0.15 / 0.152])
    assert rules.assignment_probability(np.ones((3, 4, 2))).shape == (3, 4)
