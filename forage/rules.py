"""Learning rules and type assignment: pure functions on arrays, looked up by name.

A *learning rule* updates a probability after a trip's (or an attempt's) outcome::

    rule(p, n_succ, n_fail, success, p_min, p_max, delta) -> (p, n_succ, n_fail)

``p`` is the probability, ``n_succ`` / ``n_fail`` the current success and failure streaks,
``success`` a bool array (True: success, False: failure; every entry has an outcome), and
``p_min``, ``p_max``, ``delta`` the rule's parameters (scalars, or arrays that broadcast
against ``p``: one value per row in a mixed-parameter batch). Arguments are left unchanged;
new arrays are returned. The same function is used by the simulator, the replay of the event
log and the pipelines, so a value computed anywhere is the value the simulator computed.

Shipped rules (``algorithm.leave.rule`` for P1, ``algorithm.pickup.rule`` for P_obj-k):

- ``vdr``: the Variable Delta Rule, Algorithm 1 (paper Sec. IV-A; docs/model.md sec. 3).
- ``constant``: P plus or minus ``delta``, bounded; the step does not grow with the streak
  (Labella et al.'s simpler rule; docs/model.md sec. 3.4).
- ``fixed``: no learning, P stays at its initial value (docs/model.md sec. 3.4).

All three keep the streak counters (they are part of the state and of the replay), whether or
not the step uses them. A user's rule is any function with the signature above, selected by its
import path, ``package.module:function`` (see docs/extending.md).

A *type assignment* (``algorithm.assign``, modified algorithm only, Sec. IV-B) maps the
(..., 2) P_obj-1, P_obj-2 values and one uniform draw per robot to the assigned type, 1 or 2.

This module imports numpy only: the pipelines use it without importing the simulator.
"""
from __future__ import annotations

import importlib
import inspect
from typing import Callable

import numpy as np

Rule = Callable[..., tuple]


def vdr(p, n_succ, n_fail, success, p_min, p_max, delta):
    """Algorithm 1 (Sec. IV-A): the step grows with the streak.

    success: n_succ += 1; n_fail = 0; p = min(p_max, p + n_succ * delta)
    failure: n_fail += 1; n_succ = 0; p = max(p_min, p - n_fail * delta)
    """
    n_succ = np.where(success, n_succ + 1, 0)
    n_fail = np.where(success, 0, n_fail + 1)
    p = np.where(success, np.minimum(p_max, p + n_succ * delta), np.maximum(p_min, p - n_fail * delta))
    return p, n_succ, n_fail


def constant(p, n_succ, n_fail, success, p_min, p_max, delta):
    """Constant delta: p = min(p_max, p + delta) on success, max(p_min, p - delta) on failure."""
    n_succ = np.where(success, n_succ + 1, 0)
    n_fail = np.where(success, 0, n_fail + 1)
    p = np.where(success, np.minimum(p_max, p + delta), np.maximum(p_min, p - delta))
    return p, n_succ, n_fail


def fixed(p, n_succ, n_fail, success, p_min, p_max, delta):
    """No learning: p keeps its value (the streaks are still counted)."""
    n_succ = np.where(success, n_succ + 1, 0)
    n_fail = np.where(success, 0, n_fail + 1)
    return np.array(p, dtype=float, copy=True), n_succ, n_fail


RULES: dict[str, Rule] = {"vdr": vdr, "constant": constant, "fixed": fixed}


def proportional(pobj, u):
    """Sec. IV-B: type 1 with probability P_obj-1 / (P_obj-1 + P_obj-2), else type 2."""
    return np.where(u < assignment_probability(pobj), 1, 2).astype(np.int8)


def uniform(pobj, u):
    """Baseline: a fair coin, whatever P_obj (shows what learning the type buys)."""
    return np.where(u < 0.5, 1, 2).astype(np.int8)


ASSIGNMENTS: dict[str, Callable] = {"proportional": proportional, "uniform": uniform}


SIGNATURES = {"learning rule": "p, n_succ, n_fail, success, p_min, p_max, delta",
              "type assignment": "pobj, u", "leave policy": "robot, nest, u, steepness"}


def lookup(name: str, builtins: dict, what: str, n_args: int):
    """A shipped function by name, or a user's by its import path, checked to take ``n_args``
    positional arguments (``SIGNATURES[what]``). Raises LookupError naming what is valid."""
    if name in builtins:
        return builtins[name]
    if not isinstance(name, str) or not name.strip():
        raise LookupError(f"a {what} is one of {', '.join(builtins)} or an import path 'package.module:function'")
    module, sep, attr = name.partition(":")
    if not sep:
        module, _, attr = name.rpartition(".")
    if not module or not attr:
        raise LookupError(f"unknown {what}; valid: {', '.join(builtins)}, or an import path 'package.module:function'")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except Exception as e:  # a user's module may raise anything on import
        raise LookupError(f"cannot import {what} {name!r} ({type(e).__name__}: {e}); valid: {', '.join(builtins)}, "
                          "or an import path 'package.module:function'") from None
    if not callable(obj):
        raise LookupError(f"{name!r} is not a function")
    try:
        inspect.signature(obj).bind(*range(n_args))
    except (TypeError, ValueError):
        raise LookupError(f"{name!r} does not take the {n_args} arguments of a {what} "
                          f"({SIGNATURES[what]})") from None
    return obj


def get(name: str) -> Rule:
    """The learning rule called ``name``: a shipped one, or ``package.module:function``.

    Raises:
        LookupError: naming what is valid.
    """
    return lookup(name, RULES, "learning rule", 7)


def get_assignment(name: str) -> Callable:
    """The type assignment called ``name`` (``proportional`` or ``uniform``)."""
    if name not in ASSIGNMENTS:
        raise LookupError(f"unknown type assignment; valid: {', '.join(ASSIGNMENTS)}")
    return ASSIGNMENTS[name]


def replay(outcomes, p_initial, p_min, p_max, delta, rule: Rule | str = vdr):
    """P after each outcome of a sequence (True = success), from the initial state.

    The rule itself applied one outcome at a time on 0-d arrays: the values the simulator
    computes for one robot, bit for bit. Used to check the event log and in the pipelines.

    Returns:
        list of float, P after each outcome.
    """
    rule = get(rule) if isinstance(rule, str) else rule
    p, n_succ, n_fail = np.float64(p_initial), np.int64(0), np.int64(0)
    out = []
    for ok in outcomes:
        p, n_succ, n_fail = rule(p, n_succ, n_fail, np.bool_(ok), p_min, p_max, delta)
        out.append(float(p))
    return out


def vdr_sequence(outcomes, p_initial, p_min, p_max, delta):
    """``replay`` with the VDR: P after each outcome."""
    return replay(outcomes, p_initial, p_min, p_max, delta, vdr)


def streak_to_bound(distance: float, delta: float) -> int:
    """Smallest k with delta * k (k + 1) / 2 >= distance: consecutive VDR outcomes to move P by
    ``distance`` (0 if distance <= 0; -1 if delta <= 0, the bound is never reached)."""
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
    pobj = np.asarray(pobj)
    return pobj[..., 0] / (pobj[..., 0] + pobj[..., 1])
