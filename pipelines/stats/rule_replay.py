"""The learning rules replayed on outcome sequences: final values, the streak a bound needs, and
robots whose outcomes are independent draws. The rules are ``forage.rules`` (numpy only), the
functions the simulator applies, so a value replayed here is the simulator's."""
from __future__ import annotations

import numpy as np

from forage import rules

BOUND_TOLERANCE = 1e-12  # a probability this close to p_min or p_max is at the bound
MAX_STREAK = 1000        # needed_streak: longest streak replayed before calling a bound unreachable



def at_bounds(x, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """(at p_min, at p_max) masks of ``x`` (n,): within ``BOUND_TOLERANCE`` of the bound, since
    a rule's steps add up in floating point and P can stop a few ulps short of a bound that the
    arithmetic of delta says it reached."""
    x = np.asarray(x, dtype=float)
    return x <= lo + BOUND_TOLERANCE, x >= hi - BOUND_TOLERANCE


def replay_final(outcomes, lengths, p_initial: float, p_min: float, p_max: float, delta: float,
                 rule: rules.Rule | str = "vdr") -> np.ndarray:
    """P after each of many outcome sequences, every sequence replayed through ``rule`` at once.

    Outcome k of every sequence that has one is passed to the rule in one call; a sequence that
    has ended is not passed. Each value is the simulator's, bit for bit (``forage.rules.replay``
    of that one sequence: the same rule, the same float operations).

    Args:
        outcomes: (..., T) bool, True = success.
        lengths: outcomes per sequence, broadcast against (...); outcome k counts only if
            k < length (<= T).
        p_initial, p_min, p_max, delta: the rule's parameters.
        rule: a ``forage.rules`` learning rule, or its name for ``forage.rules.get``.

    Returns:
        (...) final P; p_initial for an empty sequence.
    """
    rule = rules.get(rule) if isinstance(rule, str) else rule
    outcomes = np.asarray(outcomes, dtype=bool)
    shape, T = outcomes.shape[:-1], outcomes.shape[-1]
    lengths = np.broadcast_to(np.asarray(lengths, dtype=np.int64), shape).ravel()
    # Longest sequences first, so the sequences with a k-th outcome are a leading slice.
    order = np.argsort(-lengths, kind="stable")
    ok = outcomes.reshape(len(lengths), T)[order]
    remaining = -lengths[order]
    n = ok.shape[0]
    p = np.full(n, np.float64(p_initial))
    n_succ, n_fail = np.zeros(n, np.int64), np.zeros(n, np.int64)
    for k in range(min(T, int(lengths.max(initial=0)))):
        m = int(np.searchsorted(remaining, -k, side="left"))  # sequences with length > k
        p[:m], n_succ[:m], n_fail[:m] = rule(p[:m], n_succ[:m], n_fail[:m], ok[:m, k], p_min, p_max, delta)
    out = np.empty(n)
    out[order] = p
    return out.reshape(shape)


def needed_streak(rule: rules.Rule | str, p_initial: float, p_min: float, p_max: float, delta: float,
                  success: bool, longest: int = MAX_STREAK) -> int:
    """Consecutive successes (``success``) or failures that take P from p_initial to p_max
    (p_min) under ``rule``: 0 if already there, -1 if never (within ``longest`` outcomes).

    The VDR's is the closed form ``forage.rules.streak_to_bound``: k successes add
    delta k (k + 1) / 2. Any other rule is replayed (``forage.rules.replay``) until P is within
    ``BOUND_TOLERANCE`` of the bound.
    """
    rule = rules.get(rule) if isinstance(rule, str) else rule
    distance = p_max - p_initial if success else p_initial - p_min
    if rule is rules.vdr:
        return rules.streak_to_bound(distance, delta)
    if distance <= BOUND_TOLERANCE:
        return 0
    path = np.array(rules.replay([success] * longest, p_initial, p_min, p_max, delta, rule))
    low, high = at_bounds(path, p_min, p_max)
    reached = np.flatnonzero(high if success else low)
    return int(reached[0]) + 1 if reached.size else -1


def independent_finals(q, n_outcomes, params: dict, rng: np.random.Generator, replicates: int,
                       rule: rules.Rule | str = "vdr") -> np.ndarray:
    """Final values of robots whose outcomes are independent Bernoulli(q) draws, replayed by ``rule``.

    Each robot keeps its own success probability q and its own number of outcomes, starts at
    p_initial with both counters at 0, and is updated by the rule with its bounds, as the
    simulator applies it (``replay_final``, the bounded simulation of ``pipelines.studies.drift``).

    Args:
        q: (M,) success probabilities; n_outcomes: (M,) outcomes per robot (0: stays at p_initial).
        params: p_initial, p_min, p_max, delta.

    Returns:
        (replicates, M) final values.
    """
    q = np.asarray(q, dtype=float)
    n = np.asarray(n_outcomes, dtype=np.int64)
    outcomes = rng.random((replicates, len(q), int(n.max(initial=0)))) < q[None, :, None]
    values = [params[k] for k in ("p_initial", "p_min", "p_max", "delta")]
    return replay_final(outcomes, n[None, :], *values, rule)
