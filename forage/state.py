"""The swarm state: one dataclass of arrays, B independent trials of N robots as flat rows.

Robot n of trial b is row ``b*N + n`` of every robot array (K = B*N rows); positions and
headings are (2, K) coordinate rows (one numpy call moves or clamps both coordinates; calls on
(K, 2) arrays cost several times more). Objects are rows ``b*M + j`` of ``Objects``, M objects a
trial. Units: metres, control steps. Observers get ``Swarm.view()``: (B, N, ...) copies.

Invariants (checked by the tests): robots stay in the arena; resting robots are in the nest;
an object is either on the floor or carried by exactly one robot; an inactive robot
(``INACTIVE``, docs/model.md sec. 7) carries nothing and is in no contact; under the paper's supply the count per type is
constant (under ``supply=rate`` at most ``swarm.objects`` per type lie on the floor); P1 and
P_obj-k stay within their bounds (thresholds within theirs).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np

RESTING, SEARCHING, RETURNING = 0, 1, 2
PHASES = ("resting", "searching", "returning")
# docs/model.md sec. 7 (swarm.schedule): a robot of the pool that is not part of the swarm (not yet
# joined, or failed). Below RESTING, so ``phase > RESTING`` is "out of the nest" and
# ``phase == RESTING`` "in the nest" without a mask of its own; stored as the phase "inactive".
INACTIVE = -1


@dataclass
class Swarm:
    """B trials of N robots, K = B*N rows. Shapes are (K,) unless given."""

    n_trials: int
    n_robots: int
    xy: np.ndarray         # (2, K) float positions
    h: np.ndarray          # (2, K) unit headings
    phase: np.ndarray      # int8: RESTING, SEARCHING, RETURNING (INACTIVE: not part of the swarm)
    timer: np.ndarray      # int32 control steps left in the search
    assigned: np.ndarray   # int8 object type assigned on leaving (0: any/none)
    carrying: np.ndarray   # int8 type carried (0: none)
    carried: np.ndarray    # int32 local index of the carried object (-1: none)
    ignore: np.ndarray     # int32 object just failed on, not retried while touching (-1)
    capability: np.ndarray # (K, 2) pick-up success probability per type
    p1: np.ndarray         # P1, probability per control step of leaving the nest
    n_succ: np.ndarray     # int64 consecutive trip successes
    n_fail: np.ndarray     # int64 consecutive trip failures
    pobj: np.ndarray       # (K, 2) P_obj-1, P_obj-2 (NaN for the original algorithm)
    n_succ_obj: np.ndarray # (K, 2) int64 consecutive successes per type
    n_fail_obj: np.ndarray # (K, 2) int64 consecutive failures per type
    threshold: np.ndarray  # response threshold (algorithm=threshold, docs/model.md sec. 6; else NaN)
    trips: np.ndarray      # int64 leaves
    successes: np.ndarray  # int64 deliveries
    failures: np.ndarray   # int64 search timeouts
    # Bookkeeping of the contact queries (phases.sense): the last step up to which the robot is
    # proven to have no floor object (resp. no other active robot) within reach. +inf: resting
    # robot, not queried for objects; -inf: query at the next step.
    clear_until: np.ndarray
    robot_clear_until: np.ndarray

    def robots_out(self) -> np.ndarray:
        """(B,) robots of each trial out of the nest (searching or returning)."""
        return (self.phase > RESTING).reshape(self.n_trials, self.n_robots).sum(axis=1)

    @property
    def x(self):
        return self.xy[0]

    @property
    def y(self):
        return self.xy[1]

    def _by_trial(self, rows):
        """(2, K) coordinate rows as a writable (B, N, 2) view."""
        return np.moveaxis(rows.reshape(2, self.n_trials, self.n_robots), 0, -1)

    @property
    def pos(self):
        """(B, N, 2) positions, a writable view of ``xy``."""
        return self._by_trial(self.xy)

    @pos.setter
    def pos(self, value):
        self.pos[...] = value

    @property
    def heading(self):
        """(B, N, 2) headings, a writable view of ``h``."""
        return self._by_trial(self.h)

    @heading.setter
    def heading(self, value):
        self.heading[...] = value

    def view(self) -> SimpleNamespace:
        """Every field as a (B, N, ...) copy (``pos``, ``heading`` as (B, N, 2)), for observers."""
        B, N = self.n_trials, self.n_robots
        out = {f.name: getattr(self, f.name).reshape((B, N) + getattr(self, f.name).shape[1:]).copy()
               for f in fields(self) if f.name not in ("n_trials", "n_robots", "xy", "h")}
        return SimpleNamespace(pos=self.pos.copy(), heading=self.heading.copy(), **out)


@dataclass
class Objects:
    pos: np.ndarray        # (B, M, 2) float
    kind: np.ndarray       # (M,) int8 type 1 or 2, the same in every trial
    on_floor: np.ndarray   # (B, M) bool (False while carried)

