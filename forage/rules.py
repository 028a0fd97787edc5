"""The learning rules of the paper, as pure functions on arrays.

``vdr`` is the Variable Delta Rule of Algorithm 1 (paper Sec. IV-A). The per-type rule of
Algorithm 2 (Sec. IV-B) is the same rule applied to P_obj-k with its own counters, so it is
``vdr`` on arrays with a trailing type axis of length 2: a success of type k touches only the
type-k slot, and the other type's counters are left as they were.

All arguments are left unchanged; new arrays are returned. Any leading shape works as long as
p, counters and masks broadcast together, and the bounds broadcast against them.
"""
from __future__ import annotations

import numpy as np


def vdr(p, n_succ, n_fail, success, failure, p_min, p_max, delta):
    """One VDR update where ``success`` or ``failure`` is set (never both).

    success: n_succ += 1; n_fail = 0; p = min(p_max, p + n_succ * delta)
    failure: n_fail += 1; n_succ = 0; p = max(p_min, p - n_fail * delta)

    Returns:
        (p, n_succ, n_fail), new arrays of the broadcast shape.
    """
    if success is True and failure is False:
        # Every entry a success (the trial loop's deliveries): the same arithmetic, fewer calls.
        n_succ = np.add(n_succ, 1)
        return np.minimum(p_max, p + n_succ * delta), n_succ, np.zeros_like(n_fail)
    if success is False and failure is True:
        n_fail = np.add(n_fail, 1)
        return np.maximum(p_min, p - n_fail * delta), np.zeros_like(n_succ), n_fail
    n_succ = np.where(success, n_succ + 1, np.where(failure, 0, n_succ))
    n_fail = np.where(failure, n_fail + 1, np.where(success, 0, n_fail))
    p = np.where(success, np.minimum(p_max, p + n_succ * delta), p)
    p = np.where(failure, np.maximum(p_min, p - n_fail * delta), p)
    return p, n_succ, n_fail


def vdr_outcomes(p, n_succ, n_fail, success, p_min, p_max, delta):
    """``vdr`` where every entry has an outcome: a success where ``success``, a failure elsewhere
    (the same values as ``vdr(..., success, ~success, ...)``, with fewer array operations)."""
    n_succ = np.where(success, n_succ + 1, 0)
    n_fail = np.where(success, 0, n_fail + 1)
    p = np.where(success, np.minimum(p_max, p + n_succ * delta), np.maximum(p_min, p - n_fail * delta))
    return p, n_succ, n_fail


def vdr_sequence(outcomes, p_initial, p_min, p_max, delta):
    """Replay a sequence of outcomes (True = success, False = failure) from the initial state.

    The obvious scalar loop; used to check the array rule and to replay stored events.

    Returns:
        list of P after each outcome.
    """
    p, n_succ, n_fail = p_initial, 0, 0
    out = []
    for ok in outcomes:
        if ok:
            n_succ, n_fail = n_succ + 1, 0
            p = min(p_max, p + n_succ * delta)
        else:
            n_fail, n_succ = n_fail + 1, 0
            p = max(p_min, p - n_fail * delta)
        out.append(p)
    return out


def streak_to_bound(distance: float, delta: float) -> int:
    """Smallest k with delta * k (k + 1) / 2 >= distance: consecutive outcomes to reach a bound."""
    if distance <= 0:
        return 0
    if delta <= 0:
        return -1
    k = int(np.ceil((-1 + np.sqrt(1 + 8 * distance / delta)) / 2))
    while delta * k * (k + 1) / 2 < distance:
        k += 1
    while k > 0 and delta * (k - 1) * k / 2 >= distance:
        k -= 1
    return k


def assignment_probability(pobj):
    """Probability of being assigned type 1 on leaving: P_obj-1 / (P_obj-1 + P_obj-2) (Sec. IV-B)."""
    return pobj[..., 0] / (pobj[..., 0] + pobj[..., 1])
