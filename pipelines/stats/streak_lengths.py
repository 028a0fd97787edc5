"""Streaks: the longest runs of successes and failures in outcome sequences, and the probability
that independent trials contain a run of k (the streak arithmetic)."""
from __future__ import annotations

import numpy as np


def longest_streaks(outcomes) -> tuple[int, int]:
    """(longest run of True, longest run of False) in a sequence of booleans."""
    best = {True: 0, False: 0}
    cur, last = 0, None
    for v in outcomes:
        v = bool(v)
        cur = cur + 1 if v == last else 1
        last = v
        best[v] = max(best[v], cur)
    return best[True], best[False]


def longest_streaks_by_group(success, group, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """``longest_streaks`` of every group at once.

    Args:
        success: (m,) booleans, each group's outcomes contiguous and in order.
        group: (m,) group index in [0, n_groups), non-decreasing.
    Returns:
        (longest run of True, longest run of False), each (n_groups,) int64; 0 for an empty group.
    """
    success, group = np.asarray(success, bool), np.asarray(group, np.int64)
    up, down = np.zeros(n_groups, np.int64), np.zeros(n_groups, np.int64)
    if len(success) == 0:
        return up, down
    new = np.ones(len(success), bool)
    new[1:] = (success[1:] != success[:-1]) | (group[1:] != group[:-1])
    first = np.flatnonzero(new)
    length = np.diff(np.append(first, len(success)))
    value, owner = success[first], group[first]
    np.maximum.at(up, owner[value], length[value])
    np.maximum.at(down, owner[~value], length[~value])
    return up, down


def _run_probability_path(q: np.ndarray, k: int, n_max: int) -> np.ndarray:
    """(n_max + 1, Q) P(a run of >= k successes within t trials), t = 0..n_max, for q (Q,), k >= 1.

    The Markov chain on the current run length (states 0..k-1, absorbed at k) is carried by the
    mass that enters state 0: after trial t the chain is in state j (j <= t) with probability
    u_{t-j} q^j, where u_t is the probability of a failure at trial t with no run of k yet
    (u_0 = 1 for the start). So the mass absorbed at trial t is f_t = q^k u_{t-k}, with
    u_{t-k} = (1 - q) A_{t-k-1} and A the mass not yet absorbed: O(n_max Q) work instead of
    O(n_max k Q). Only non-negative terms are summed into P, so a tiny probability keeps its
    relative precision; rounding errors in A follow the recurrence A_t = A_{t-1} - q^k (1 - q)
    A_{t-k-1}, whose roots are q and the chain's eigenvalues (all in [0, 1] in modulus), so they
    do not grow.
    """
    path = np.zeros((n_max + 1, len(q)))
    if k > n_max:
        return path
    alive = np.ones((n_max + 1, len(q)))
    qk = q**k
    c = qk * (1 - q)
    path[k], alive[k] = qk, 1 - qk  # the first k trials are all successes
    for t in range(k + 1, n_max + 1):
        f = c * alive[t - k - 1]  # no run before t - k, a failure at t - k, then k successes
        path[t] = path[t - 1] + f
        alive[t] = np.maximum(alive[t - 1] - f, 0.0)
    return np.minimum(path, 1.0)


def longest_run_probability(n, q, k: int) -> np.ndarray:
    """P(n independent Bernoulli(q) trials contain a run of at least k consecutive successes).

    Exact, by the dynamic programme over the current run length (a Markov chain with states
    0..k-1 and an absorbing state "a run of k seen"), vectorised over the distinct values of q;
    see ``_run_probability_path``. Work O(max(n) * distinct q), memory (max(n) + 1) * distinct q.
    For failures, pass 1 - q.

    Args:
        n: trials, int >= 0, or an array of them; broadcast against q.
        q: success probability in [0, 1], or an array of them.
        k: run length, int; k <= 0 gives probability 1 (a run of no trials is always there),
            k > n gives 0.

    Returns:
        Array of the broadcast shape of n and q (0-d for scalars): element [i] is the probability
        for n[i] trials at q[i]. The probability after every trial count 0..N at a grid of q is
        ``longest_run_probability(np.arange(N + 1)[:, None], q[None, :], k)``, shape (N + 1, Q).
    """
    n_arr, q_arr = np.asarray(n), np.asarray(q, dtype=float)
    if n_arr.size and (np.any(n_arr < 0) or np.any(n_arr != np.floor(n_arr))):
        raise ValueError(f"n must be integers >= 0, got {n!r}")
    if not np.all((q_arr >= 0) & (q_arr <= 1)):
        raise ValueError(f"q must lie in [0, 1], got {q!r}")
    n_arr, q_arr = np.broadcast_arrays(n_arr.astype(np.int64), q_arr)
    if k <= 0:
        return np.ones(n_arr.shape)
    qs, inv = np.unique(q_arr.ravel(), return_inverse=True)
    path = _run_probability_path(qs, int(k), int(n_arr.max(initial=0)))
    return path[n_arr.ravel(), inv.ravel()].reshape(n_arr.shape)


def trips_needed(q, k: int, level: float = 0.5, n_max: int = 10000) -> np.ndarray:
    """Smallest number of trials n with ``longest_run_probability(n, q, k) >= level``.

    The streak arithmetic: a robot whose trips succeed with probability q needs about this many
    trips for a ``level`` chance of at least one streak of k successes (pass 1 - q for a streak
    of failures). The probability is non-decreasing in n, so this is where it first crosses.

    Args:
        q: (Q,) success probabilities in [0, 1] (any shape; a scalar gives a 0-d array).
        k: streak length (k <= 0: 0 trials needed).
        level: the target probability, in [0, 1]; level 1 is reached only at q = 1 (where n = k)
            or where the probability rounds to 1.
        n_max: the longest number of trials considered.

    Returns:
        float array of q's shape: n, or np.inf where the level is not reached within n_max
        trials (q = 0, or a streak too rare for n_max).
    """
    if not 0 <= level <= 1:
        raise ValueError(f"level must lie in [0, 1], got {level!r}")
    q_arr = np.asarray(q, dtype=float)
    if not np.all((q_arr >= 0) & (q_arr <= 1)):
        raise ValueError(f"q must lie in [0, 1], got {q!r}")
    if k <= 0:
        return np.zeros(q_arr.shape)
    qs, inv = np.unique(q_arr.ravel(), return_inverse=True)
    reached = _run_probability_path(qs, int(k), int(n_max)) >= level
    first = np.where(reached.any(axis=0), np.argmax(reached, axis=0), np.inf)
    return first[inv].reshape(q_arr.shape)
