"""The swarm state: a dataclass of arrays, B independent trials of N robots and M objects.

Units: metres, control steps. Robots and objects are rows; trials are the leading batch axis.
Invariants (checked by the tests): robots stay in the arena; resting robots are in the nest;
an object is either on the floor or carried by exactly one robot, so the count per type is
constant; P1 and P_obj-k stay within their bounds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RESTING, SEARCHING, RETURNING = 0, 1, 2
PHASES = ("resting", "searching", "returning")


@dataclass
class Swarm:
    pos: np.ndarray        # (B, N, 2) float
    heading: np.ndarray    # (B, N, 2) unit vectors
    phase: np.ndarray      # (B, N) int8: RESTING, SEARCHING, RETURNING
    timer: np.ndarray      # (B, N) int32 control steps left in the search
    assigned: np.ndarray   # (B, N) int8 object type assigned on leaving (0: any/none)
    carrying: np.ndarray   # (B, N) int8 type carried (0: none)
    carried: np.ndarray    # (B, N) int32 index of the carried object (-1: none)
    ignore: np.ndarray     # (B, N) int32 object just failed on, not retried while touching (-1)
    capability: np.ndarray # (B, N, 2) pick-up success probability per type
    p1: np.ndarray         # (B, N) P1, probability per control step of leaving the nest
    n_succ: np.ndarray     # (B, N) int consecutive trip successes
    n_fail: np.ndarray     # (B, N) int consecutive trip failures
    pobj: np.ndarray       # (B, N, 2) P_obj-1, P_obj-2 (NaN for the original algorithm)
    n_succ_obj: np.ndarray # (B, N, 2) int consecutive successes per type
    n_fail_obj: np.ndarray # (B, N, 2) int consecutive failures per type
    trips: np.ndarray      # (B, N) int leaves
    successes: np.ndarray  # (B, N) int deliveries
    failures: np.ndarray   # (B, N) int search timeouts


@dataclass
class Objects:
    pos: np.ndarray        # (B, M, 2) float
    kind: np.ndarray       # (M,) int8 type 1 or 2, the same in every trial
    on_floor: np.ndarray   # (B, M) bool (False while carried)
