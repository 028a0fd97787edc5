"""Init, step and run for a batch of B independent trials (paper Sec. II and IV).

``run(model, seeds)`` simulates one trial per seed, all in one vectorised step loop, and returns
one ``TrialRecord`` per seed: robot table, event log, trajectory samples and object log as
columns of numpy arrays. Hydra and the store are not imported here.

Randomness: trial ``b`` owns ``SeedSequence(seeds[b])``, spawned into three streams: ``init``
(capabilities, start positions, first objects), ``step`` (a fixed 5 uniforms per robot per
step, drawn in blocks) and ``respawn`` (new object positions, consumed only at deliveries). The
values a trial sees never depend on the other trials of the batch, so a trial's records are
identical alone or at any position of any batch.

Layout: inside the loop robot arrays are flat, row ``b*N + n`` for robot n of trial b, and
object rows are ``b*M + j``. A step updates the robot and object arrays in place (a new array
per phase costs a copy, which a small batch cannot afford); the observer is therefore handed a
``Swarm`` of copies (``_State.swarm``), and the loop's own ``Objects``, updated in place.

Speed (docs/performance.md): at small batches a step costs numpy calls, not elements, so the
phases make few calls: rare transitions (leave, pick-up, time-out, arrival, bounce, contact
while returning) work on the index list of the robots concerned, not on whole-batch masks;
the object query runs only for robots whose *object clearance* has run out. The clearance is
a proven lower bound: a robot whose nearest floor object was at distance D at
step s moves at most one step length per step, so it cannot touch an object before step
s + floor((D - reach) / step length); objects only appear at respawns, which reset the bound of
the robots near the new object. Skipping a query therefore never changes a result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Optional, Sequence

import numpy as np

from . import neighbours, rules
from .arena import Arena
from .config import Model
from .state import RESTING, RETURNING, SEARCHING, Objects, Swarm

# Event kinds, in the order they are resolved within a step.
LEAVE, PICKUP_SUCCESS, PICKUP_FAILURE, TIMEOUT, ARRIVE = range(5)
EVENT_KINDS = ("leave", "pickup_success", "pickup_failure", "timeout", "arrive")
# Columns of the per-step uniform draws.
U_LEAVE, U_TYPE, U_NOISE, U_BOUNCE, U_PICK = range(5)
N_DRAWS = 5
PLACED, PICKED = 0, 1
OBJECT_EVENTS = ("placed", "picked")
# Candidate positions drawn at once when placing objects (one ``Arena.sample_floor`` call).
POOL = 64
# Candidates of a pool tested first at a respawn (the rest only if all of these are taken).
FIRST_CANDIDATES = 4
# Memory cap of one block of step draws and the values derived from it (float64 elements).
_BLOCK_ELEMENTS = 1 << 22
# Robot queries go by clearance (only robots that may be near another) above this B*N*N.
ROBOT_ROWS_MIN = 10_000
# Grid paths: cell sides in steps of clearance beyond the reach (docs/performance.md).
ROBOT_CELL_STEPS = 1
OBJECT_CELL_STEPS = 16


class SimulationError(RuntimeError):
    """The simulation state became invalid (e.g. non-finite); names the quantity and the step."""


@dataclass
class TrialRecord:
    seed: int
    robots: dict
    events: dict
    trajectories: dict
    objects: dict
    n_steps: int
    delivered: tuple[int, int]


# ---------------------------------------------------------------------------------------------
# Random streams


class _FloorPools:
    """The sequence of candidate pools ``arena.sample_floor(rng, POOL, margin)`` would return.

    Drawing the underlying uniforms in bulk gives the same numbers as drawing them pool by pool
    (a Generator's uniforms do not depend on how a request is split), and the pools are cut from
    them exactly as ``sample_floor`` cuts them: 2 * POOL candidates, keep those on the floor, top
    up with max(8, 2 * missing) more while fewer than POOL are kept, return the first POOL.
    """

    def __init__(self, arena: Arena, rng: np.random.Generator, margin: float, chunk: int = 8):
        self.arena, self.rng, self.margin = arena, rng, float(margin)
        self.lim = arena.half - margin
        self.rows = chunk * 2 * POOL
        self.tail = np.empty((0, 2))
        self.pools = np.empty((0, POOL, 2))
        self.i = 0

    def _refill(self):
        raw = np.concatenate([self.tail, self.rng.uniform(-self.lim, self.lim, size=(self.rows, 2))])
        ok = self.arena.on_floor(raw, self.margin)
        before = np.concatenate([[0], np.cumsum(ok)]).tolist()   # floor points before each row
        ok_idx = ok.nonzero()[0]
        # Nearly every pool is its first 2 * POOL candidates (at least POOL of them on the floor):
        # those pools in one go, the loop below from the first one that needs a top-up.
        span = 2 * POOL
        edges = np.asarray(before[::span])
        short = (np.diff(edges) < POOL).nonzero()[0]
        n_full = short[0] if short.size else edges.size - 1
        starts, c = edges[:n_full].tolist(), span * int(n_full)
        while True:
            end, take = c, 2 * POOL
            while end + take <= len(raw):
                end += take
                got = before[end] - before[c]
                if got >= POOL:
                    break
                take = max(8, 2 * (POOL - got))
            else:
                break                     # this pool runs past the rows drawn: next refill
            starts.append(before[c])
            c = end
        self.tail = raw[c:]
        self.pools = raw[ok_idx[np.add.outer(np.array(starts, np.int64), np.arange(POOL))]]
        self.i = 0

    def next(self) -> np.ndarray:
        """(POOL, 2) the next pool."""
        while self.i == len(self.pools):
            self._refill()
        self.i += 1
        return self.pools[self.i - 1]

    def candidates(self, n_pools: int) -> np.ndarray:
        return np.concatenate([self.next() for _ in range(n_pools)])


class _Streams:
    """Per-trial generators; step draws come in blocks of ``block`` steps."""

    def __init__(self, seeds: Sequence[int], n_robots: int, block: int):
        children = [np.random.SeedSequence(int(s)).spawn(3) for s in seeds]
        self.init = [np.random.Generator(np.random.PCG64(c[0])) for c in children]
        self.step = [np.random.Generator(np.random.PCG64(c[1])) for c in children]
        self.respawn = [np.random.Generator(np.random.PCG64(c[2])) for c in children]
        self.n = n_robots
        # Any block length gives the same numbers; cap it so a block stays a few tens of MB.
        self.block = max(1, min(block, _BLOCK_ELEMENTS // (9 * max(1, len(seeds) * n_robots))))

    def block_draws(self, k: int) -> np.ndarray:
        """(k, N_DRAWS, B*N) uniforms in [0, 1) for the next k steps.

        C order: a block of k steps is exactly k consecutive single-step draws of each trial.
        """
        raw = np.stack([g.random((k, N_DRAWS, self.n)) for g in self.step], axis=2)
        return raw.reshape(k, N_DRAWS, -1)


# ---------------------------------------------------------------------------------------------
# Object placement


def _accept_sequentially(pts, dist: float, group=None) -> np.ndarray:
    """Random sequential addition: candidate k is kept iff no kept candidate before it lies
    closer than ``dist`` (exactly the one-by-one rule), resolved in parallel rounds.

    Args:
        pts: (K, 2) candidates in drawing order.
        group: (K,) int trial of each candidate (None: one trial); trials are independent.
    Returns:
        (K,) bool kept.
    """
    i, j, _ = neighbours.pairs_within(pts, pts, dist, group, group)
    earlier = i < j                      # pair (earlier i, later j)
    i, j = i[earlier], j[earlier]
    state = np.zeros(len(pts), np.int8)  # 0 undecided, 1 kept, 2 rejected
    while True:
        undecided = state == 0
        if not undecided.any():
            return state == 1
        blocked = np.zeros(len(pts), bool)
        blocked[j[state[i] == 1]] = True
        waiting = np.zeros(len(pts), bool)
        waiting[j[state[i] == 0]] = True
        state[undecided & blocked] = 2
        state[undecided & ~blocked & ~waiting] = 1


def _place_initial(arena: Arena, rng, n: int, r_obj: float, gap: float) -> np.ndarray:
    """(n, 2) non-overlapping uniform positions on the floor, placed one after the other."""
    return _place_initial_batch(arena, [rng], n, r_obj, gap)[0]


def _place_initial_batch(arena: Arena, rngs, n: int, r_obj: float, gap: float) -> np.ndarray:
    """(B, n, 2): ``_place_initial`` for one generator per trial.

    The first round of candidates of every trial is accepted in one call (pairs only within a
    trial); a trial that needs more candidates continues alone, as the one-trial loop would.
    """
    dist = 2 * r_obj + gap
    pools = [_FloorPools(arena, rng, r_obj + gap) for rng in rngs]
    # Enough pools for the objects plus rejections; extra candidates are unused.
    cands = [p.candidates(math.ceil(1.25 * n / POOL) + 1) for p in pools]
    K = len(cands[0])
    kept = _accept_sequentially(np.concatenate(cands), dist, np.repeat(np.arange(len(rngs)), K)).reshape(-1, K)
    out = np.empty((len(rngs), n, 2))
    for b, (p, cand) in enumerate(zip(pools, cands)):
        idx = kept[b].nonzero()[0]
        while len(idx) < n:
            cand = np.concatenate([cand, p.candidates(math.ceil(1.25 * (n - len(idx)) / POOL) + 1)])
            idx = _accept_sequentially(cand, dist).nonzero()[0]
        out[b] = cand[idx[:n]]
    return out


def init(model: Model, streams: _Streams, arena: Arena):
    """Initial swarm and objects: robots resting in the nest (Sec. III-B), objects on the floor."""
    cfg = model.cfg
    B, N = len(streams.init), model.n_robots
    kinds = np.array([1] * model.n_objects[0] + [2] * model.n_objects[1], dtype=np.int8)
    M = len(kinds)
    lo, hi = cfg.swarm.capability
    cap = np.empty((B, N, 2))
    pos = np.empty((B, N, 2))
    head = np.empty((B, N, 2))
    for b, rng in enumerate(streams.init):
        cap[b] = rng.uniform(lo, hi, size=(N, 2))
        pos[b] = arena.sample_nest(rng, N, cfg.robot.radius)
        a = rng.random(N) * 2 * np.pi
        head[b] = np.stack([np.cos(a), np.sin(a)], axis=-1)
    # Each trial's objects come next in its own stream, so all trials can be placed together.
    opos = _place_initial_batch(arena, streams.init, M, cfg.swarm.object_radius, cfg.robot.clearance)
    zeros = lambda *s, dt=np.int64: np.zeros((B, N) + s, dtype=dt)
    pobj0 = np.broadcast_to(np.array(model.pobj_initial), (B, N, 2)).copy() if model.modified else np.full((B, N, 2), np.nan)
    swarm = Swarm(
        pos=pos, heading=head, phase=zeros(dt=np.int8), timer=zeros(dt=np.int32),
        assigned=zeros(dt=np.int8), carrying=zeros(dt=np.int8), carried=np.full((B, N), -1, np.int32),
        ignore=np.full((B, N), -1, np.int32), capability=cap,
        p1=np.full((B, N), float(cfg.algorithm.leave.p_initial)), n_succ=zeros(), n_fail=zeros(),
        pobj=pobj0, n_succ_obj=zeros(2), n_fail_obj=zeros(2),
        trips=zeros(), successes=zeros(), failures=zeros(),
    )
    return swarm, Objects(pos=opos, kind=kinds, on_floor=np.ones((B, M), bool))


# ---------------------------------------------------------------------------------------------
# Logs


class _Log:
    """Append-only event and object logs, gathered at the time of the event; split per trial."""

    def __init__(self, N: int, M: int):
        self.N, self.M = N, M
        self.ev: list = []
        self.ob: list = []

    def events(self, kind, step: int, idx, object_type, obj, st: "_State"):
        """Events of robots ``idx`` (flat, ascending): kind scalar or (E,), object local or -1."""
        # Scalar kinds and objects are expanded when the log is split, not at every event.
        self.ev.append((kind, step, idx, object_type, obj,
                        st.p1.take(idx), st.pobj.take(idx, axis=0), st.xy.take(idx, axis=1)))

    def objects(self, g, step: int, pos, kind: int):
        """Object events of flat objects ``g`` (b*M + j) at ``pos`` (E, 2)."""
        self.ob.append((g, step, pos, kind))

    def split_events(self, B: int):
        N = self.N
        cols = list(zip(*self.ev)) if self.ev else [[]] * 8
        lens = np.array([len(c) for c in cols[2]], np.int64)
        full = lambda xs: [np.full(n, v, np.int64) if np.ndim(v) == 0 else np.asarray(v, np.int64)
                           for v, n in zip(xs, lens.tolist())]
        cols[0], cols[4] = full(cols[0]), full(cols[4])
        cat = lambda xs, dt: np.concatenate(xs) if len(xs) else np.empty(0, dt)
        idx = cat(cols[2], np.int64)
        p = cat(cols[6], float).reshape(-1, 2)
        xy = np.concatenate(cols[7], axis=1) if len(cols[7]) else np.empty((2, 0))
        out = {"robot": idx % N, "step": np.repeat(np.array(cols[1], np.int64), lens),
               "kind": cat(cols[0], np.int64), "object_type": cat(cols[3], np.int8),
               "object": cat(cols[4], np.int64), "p1": cat(cols[5], float),
               "pobj1": p[:, 0], "pobj2": p[:, 1], "x": xy[0], "y": xy[1]}
        return self._split(idx // N, out, B)

    def split_objects(self, B: int, kinds):
        M = self.M
        cols = list(zip(*self.ob)) if self.ob else [[]] * 4
        lens = np.array([len(c) for c in cols[0]], np.int64)
        g = np.concatenate(cols[0]).astype(np.int64) if len(cols[0]) else np.empty(0, np.int64)
        xy = np.concatenate(cols[2]).reshape(-1, 2) if len(cols[2]) else np.empty((0, 2))
        out = {"object": g % M, "object_type": kinds[g % M], "step": np.repeat(np.array(cols[1], np.int64), lens),
               "x": xy[:, 0], "y": xy[:, 1], "kind": np.repeat(np.array(cols[3], np.int64), lens)}
        return self._split(g // M, out, B)

    @staticmethod
    def _split(b, cols: dict, B: int):
        order = np.argsort(b, kind="stable")
        bounds = np.searchsorted(b[order], np.arange(B + 1))
        return [{k: v[order[bounds[i]:bounds[i + 1]]] for k, v in cols.items()} for i in range(B)]


# ---------------------------------------------------------------------------------------------
# The step


@dataclass
class _State:
    """The swarm inside the loop: ``Swarm``'s fields with the (B, N) axes merged into one, and
    positions and headings as (2, B*N) coordinate rows ``xy``, ``h`` (one call moves or clamps
    both coordinates; calls on (K, 2) arrays are several times dearer), with ``x``, ``y``,
    ``hx``, ``hy`` views of their rows (``set_xy``, ``set_h`` keep them together)."""

    xy: np.ndarray
    h: np.ndarray
    x: np.ndarray
    y: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    phase: np.ndarray
    timer: np.ndarray
    assigned: np.ndarray
    carrying: np.ndarray
    carried: np.ndarray
    ignore: np.ndarray
    capability: np.ndarray
    p1: np.ndarray
    n_succ: np.ndarray
    n_fail: np.ndarray
    pobj: np.ndarray
    n_succ_obj: np.ndarray
    n_fail_obj: np.ndarray
    trips: np.ndarray
    successes: np.ndarray
    failures: np.ndarray
    # Last step up to which the robot is known to have no floor object within reach (see the
    # module docstring); +inf for a resting robot, which is not queried.
    clear_until: np.ndarray
    # The same for other active robots (pairs close in by at most two step lengths a step).
    robot_clear_until: np.ndarray

    _VECTORS = ("pos", "heading")

    @classmethod
    def from_swarm(cls, swarm: Swarm) -> "_State":
        B, N = swarm.phase.shape
        flat = {f.name: getattr(swarm, f.name).reshape((B * N,) + getattr(swarm, f.name).shape[2:]).copy()
                for f in fields(Swarm) if f.name not in cls._VECTORS}
        pos, head = swarm.pos.reshape(-1, 2), swarm.heading.reshape(-1, 2)
        xy, h = np.ascontiguousarray(pos.T), np.ascontiguousarray(head.T)
        return cls(xy=xy, h=h, x=xy[0], y=xy[1], hx=h[0], hy=h[1], **flat, clear_until=np.where(flat["phase"] == RESTING, np.inf, -np.inf),
                   robot_clear_until=np.full(B * N, -np.inf))

    def set_xy(self, xy):
        self.xy, self.x, self.y = xy, xy[0], xy[1]

    def set_h(self, h):
        self.h, self.hx, self.hy = h, h[0], h[1]

    def swarm(self, B: int, N: int) -> Swarm:
        """The state as a ``Swarm`` (B, N, ...) of new arrays (the loop updates its own in place)."""
        shaped = {f.name: getattr(self, f.name).reshape((B, N) + getattr(self, f.name).shape[1:]).copy()
                  for f in fields(Swarm) if f.name not in self._VECTORS}
        return Swarm(pos=np.stack([self.x, self.y], axis=-1).reshape(B, N, 2),
                     heading=np.stack([self.hx, self.hy], axis=-1).reshape(B, N, 2), **shaped)


def _unit(vx, vy, n2=None):
    """Vectors scaled to unit length (zero vectors stay zero); ``n2``: vx*vx + vy*vy if known."""
    n = np.sqrt(vx * vx + vy * vy if n2 is None else n2)
    n[n == 0] = 1.0
    return vx / n, vy / n


class _Stepper:
    """Constants of a run and the phases of one step, on the flat state (see module docstring).

    Every phase updates the state arrays it changes in place (masks and index lists computed
    from the state before a phase are fresh arrays, so an update never changes them).
    """

    def __init__(self, model: Model, arena: Arena, objs: Objects, B: int, N: int, log: _Log, pools):
        cfg, rb = model.cfg, model.cfg.robot
        self.model, self.arena, self.objs, self.log, self.pools = model, arena, objs, log, pools
        self.B, self.N, self.M = B, N, len(objs.kind)
        self.step_len = rb.speed * cfg.timing.dt
        self.radius = rb.radius
        self.r_robot = 2 * rb.radius + rb.clearance
        self.r_object = rb.radius + cfg.swarm.object_radius + rb.clearance
        r_nest = arena.nest_radius + rb.radius + rb.clearance
        self.r_nest2 = r_nest * r_nest
        self.nest2 = arena.nest_radius ** 2
        self.wall_margin = rb.radius + rb.clearance
        self.place_dist = 2 * cfg.swarm.object_radius + rb.clearance
        self.lv = cfg.algorithm.leave
        self.pmin_o, self.pmax_o, self.delta_o = (np.array(v) for v in (model.pobj_min, model.pobj_max, model.pobj_delta))
        # One set of P_obj bounds for both types (the paper's): scalars, no per-event gather.
        bounds = [np.atleast_1d(v) for v in (self.pmin_o, self.pmax_o, self.delta_o)]
        same = all(len(set(v.tolist())) == 1 for v in bounds)
        self.pobj_bounds = tuple(v[0] for v in bounds) if same else None
        self.trial = np.arange(B * N) // N
        self.rows = np.arange(B * N).reshape(B, N)     # the flat rows of each trial
        self.kind_flat = np.tile(objs.kind, B)
        # The object index answers the queries; its cell is a little larger than the reach so
        # that a query also bounds how long the robot stays clear of objects.
        self.contacts = neighbours.ObjectContacts(objs.pos, objs.on_floor, self.r_object, arena.half,
                                                  cell=self.r_object + OBJECT_CELL_STEPS * self.step_len)
        self.delivered = np.zeros((B, 2), np.int64)
        self._free_a = (1 - 1e-9) / self.step_len
        self._free_b = self.r_object * self._free_a + 1
        self._rfree_a = self._free_a / 2
        self._rfree_b = self.r_robot * self._rfree_a + 1
        # Robot clearance pays where the dense query is large (measured, docs/performance.md).
        self.robot_grid = N > neighbours.DENSE_MAX_ROBOTS
        self.robot_rows = self.robot_grid or B * N * N > ROBOT_ROWS_MIN
        # Grid cell of the robot index: a larger cell bounds the clearance further out, at the
        # cost of more candidates (the bound is at most (cell - reach) / (2 step lengths)).
        self.robot_cell = self.r_robot + 2 * ROBOT_CELL_STEPS * self.step_len
        # The dense query over the pairs of each trial, on the coordinate rows (the common case).
        self.robot_pairs = N <= neighbours.DENSE_MAX_ROBOTS and B * N * (N - 1) // 2 <= neighbours.PAIRS_MAX
        self._none = np.empty(0, np.int64)
        self.left = self._none
        self.ignoring = False      # some robot disregards an object (ignore >= 0)

    # Sec. II, IV: a resting robot leaves the nest with probability P1 per control step.
    def leave(self, st: _State, step: int, u_leave, u_type):
        li = ((st.phase == RESTING) & (u_leave < st.p1)).nonzero()[0]
        if li.size == 0:
            return
        st.phase[li] = SEARCHING
        st.timer[li] = self.model.search_steps
        st.trips[li] += 1
        # A resting robot is not queried for objects (see ``arrive``); now it is, at once.
        st.clear_until[li] = -np.inf
        self.left = li
        if self.model.modified:
            # Sec. IV-B: assigned type k with probability P_obj-k / (P_obj-1 + P_obj-2).
            p = rules.assignment_probability(st.pobj.take(li, axis=0))
            st.assigned[li] = np.where(u_type[li] < p, 1, 2)
        self.log.events(LEAVE, step, li, st.assigned[li], -1, st)

    def sense(self, st: _State, step: int, active):
        """Contacts at the current positions.

        Returns:
            other: (B*N,) flat index of the robot in contact, -1 none (neighbours.robot_contacts);
            q: robots queried for objects; any_q, hit_q: their contacts (ObjectContacts.query).
        """
        B, N = self.B, self.N
        if self.robot_rows:
            # Only active robots whose robot clearance ran out are queried. A robot that just
            # left the nest is new to the others: it and the robots that could reach it query.
            li, self.left = self.left, self._none
            xs, ys, act = st.x.reshape(B, N), st.y.reshape(B, N), active.reshape(B, N)
            if self.robot_grid:
                index = neighbours.RobotIndex(xs, ys, act, self.robot_cell)
                reset = index.near(li, self.robot_cell)
            elif li.size:
                rows = self.trial[li][:, None] * N + np.arange(N)
                reach = self.r_robot + (st.robot_clear_until[rows] - step + 1) * 2 * self.step_len
                dx, dy = st.x[rows] - st.x[li][:, None], st.y[rows] - st.y[li][:, None]
                reset = rows[dx * dx + dy * dy < reach * reach]
            if li.size:
                st.robot_clear_until[li] = -np.inf
                st.robot_clear_until[reset] = -np.inf
            rq = (active & (st.robot_clear_until < step)).nonzero()[0]
            if self.robot_grid:
                o, d2min = index.contacts(rq, self.r_robot)
            else:
                o, d2min = neighbours.robot_contacts_rows(xs, ys, act, self.r_robot, rq, method="dense")
            other = neighbours._none_found(B * N)
            other[rq] = o
            free = np.floor(np.sqrt(d2min) * self._rfree_a - self._rfree_b)
            free += step
            st.robot_clear_until[rq] = free
        elif self.robot_pairs:
            other = neighbours.robot_contacts_pairs_xy(st.xy, active, self.r_robot, B, N)
        else:
            other = neighbours.robot_contacts(st.x.reshape(B, N), st.y.reshape(B, N), active.reshape(B, N), self.r_robot)
        # Only robots whose object clearance ran out are queried; the others touch nothing.
        q = (st.clear_until < step).nonzero()[0]
        any_q, hit_q, still, d2min = self.contacts.query_xy(st.xy.take(q, axis=1), self.trial[q], st.ignore[q])
        # Steps the robot cannot reach an object in, less one for safety (module docstring).
        free = np.floor(np.sqrt(d2min) * self._free_a - self._free_b)
        free += step
        st.clear_until[q] = free
        keep = q[still]
        if keep.size or self.ignoring:
            # Sec. II-A-3: the object a robot failed on is disregarded until it is out of reach.
            ignore = np.full_like(st.ignore, -1)
            ignore[keep] = st.ignore[keep]
            st.ignore = ignore
            self.ignoring = keep.size > 0
        return other, q, any_q, hit_q

    def pick_up(self, st: _State, step: int, q, hit_q, u_pick):
        """Sec. II-A-3: a searching robot touching an object attempts a pick-up (modified: only
        objects of its assigned type; others are obstacles).

        Returns:
            (robots that bounce off an object, ascending; the flat object each bounces off).
        """
        sel = (hit_q >= 0) & (st.phase[q] == SEARCHING)
        t = q[sel]
        if t.size == 0:
            return t, t
        j = hit_q[sel]
        g = self.trial[t] * self.M + j
        kind = self.kind_flat[g]
        attempt = (kind == st.assigned[t]) if self.model.modified else np.ones(t.size, bool)
        grab = attempt & (u_pick[t] < st.capability.reshape(-1)[2 * t + kind - 1])
        picked = grab
        gi = grab.nonzero()[0]
        if gi.size > 1:
            # Two robots grabbing one object in one step: the lower robot index gets it; the
            # other attempt has no effect and no event (docs/model.md).
            _, first = np.unique(g[gi], return_index=True)
            if first.size < gi.size:
                picked = np.zeros_like(grab)
                picked[gi[first]] = True
        failed = attempt & ~grab
        bump = failed | ~attempt
        if not np.count_nonzero(attempt):
            return t[bump], g[bump]
        pk = picked.nonzero()[0]
        if pk.size:
            tp, gp = t[pk], g[pk]
            self.objs.on_floor.reshape(-1)[gp] = False
            self.contacts.picked(self.trial[tp], j[pk])
            self.log.objects(gp, step, self.objs.pos.reshape(-1, 2).take(gp, axis=0), PICKED)
            st.phase[tp] = RETURNING
            st.carrying[tp] = kind[pk]
            st.carried[tp] = j[pk]
        if np.count_nonzero(failed):
            st.ignore[t[failed]] = j[failed]
            self.ignoring = True
        done = picked | failed
        td = t[done]
        if self.model.pickup_per_attempt:
            self._update_pobj(st, td, kind[done], picked[done])
        self.log.events(np.where(picked[done], PICKUP_SUCCESS, PICKUP_FAILURE), step, td,
                        kind[done], j[done], st)
        return t[bump], g[bump]

    def _update_pobj(self, st: _State, idx, kind, success):
        """Sec. IV-B, Algorithm 2: VDR on P_obj-k of the event's type only; other type untouched.

        ``success``: (E,) bool outcome of each event, or one bool for all of them.
        """
        slot = 2 * idx + kind.astype(np.int64) - 1
        if self.pobj_bounds is not None:
            lo, hi, d = self.pobj_bounds
        else:
            k = kind - 1
            lo, hi, d = self.pmin_o[k], self.pmax_o[k], self.delta_o[k]
        args = st.pobj.take(slot), st.n_succ_obj.take(slot), st.n_fail_obj.take(slot)
        if isinstance(success, bool):
            p, ns, nf = rules.vdr(*args, success, not success, lo, hi, d)
        else:
            p, ns, nf = rules.vdr_outcomes(*args, success, lo, hi, d)
        st.pobj.put(slot, p)
        st.n_succ_obj.put(slot, ns)
        st.n_fail_obj.put(slot, nf)

    def move(self, st: _State, returning, active, bump, bump_obj, other, q, any_q, c, s, bx, by):
        """Searching motion (Sec. II-A) and returning motion (Sec. II-B) of every active robot.

        Args:
            returning, active: (B*N,) masks from before this step's pick-ups.
            bump, bump_obj: robots that bounce off an object, the flat object of each.
            other: (B*N,) robot contacts; q, any_q: object-query rows and their any-hit.
            c, s: (B*N,) cos and sin of the heading noise; bx, by: (B*N,) bounce headings
                (callables of the rows that need them).
        Returns:
            (B*N,) bool, the robots still searching.
        """
        xy, h = st.xy, st.h
        x, y, hx, hy = st.x, st.y, st.hx, st.hy
        still = st.phase == SEARCHING
        r2 = x * x
        r2 += y * y
        n = np.sqrt(r2)
        n[n == 0] = 1.0
        rxy = xy / n                      # the unit vector from the origin, as ``_unit``
        rx, ry = rxy[0], rxy[1]
        # No contact: forward, the heading turned by noise (hx*c - hy*s, hy*c + hx*s);
        # returning (or just loaded): to the origin; resting: unchanged.
        back = st.phase == RETURNING
        turned = h * c
        turned[0] -= hy * s
        turned[1] += hx * s
        nh = np.where(still, turned, np.where(back, -rxy, h))
        nx, ny = nh[0], nh[1]             # views: the contact cases below write into nh

        # Sec. II-A-2..5: bounce off an object just failed on or not of the assigned type, else
        # a robot, else the nest boundary (not carrying); off the wall in any case.
        gap = self.arena.wall_gap_rows(xy)
        has_other = other >= 0
        near = r2 < self.r_nest2
        near |= gap < self.wall_margin
        near |= has_other
        if bump.size:
            near[bump] = True
        cand = (still & near).nonzero()[0]
        if cand.size:
            chx, chy, crx, cry = hx[cand], hy[cand], rx[cand], ry[cand]
            if bump.size:
                ho = np.zeros(still.size, bool)
                ho[bump] = True
                ho = ho[cand]
                hr = ~ho & has_other[cand]
                hn = ~ho & ~hr
            else:
                ho = None
                hr = has_other[cand]
                hn = ~hr
            hn &= r2[cand] < self.r_nest2
            hn &= chx * crx + chy * cry < 0
            wall = gap[cand] < self.wall_margin
            bouncing = hr | hn
            if ho is not None:
                bouncing |= ho
            if np.count_nonzero(wall):
                wx, wy = self.arena.wall_normal_xy(x[cand], y[cand])
                wall &= chx * wx + chy * wy > 0
                bouncing |= wall
            bi = bouncing.nonzero()[0]
            if bi.size:
                rows = cand[bi]
                ax, ay = crx[bi], cry[bi]
                sel = hr[bi].nonzero()[0]
                if sel.size:
                    r, o = rows[sel], other[rows[sel]]
                    ax[sel], ay[sel] = _unit(x[r] - x[o], y[r] - y[o])
                if ho is not None:
                    sel = ho[bi].nonzero()[0]
                    if sel.size:
                        r = rows[sel]
                        og = bump_obj[bump.searchsorted(r)]
                        ax[sel], ay[sel] = _unit(x[r] - self.contacts.x[og], y[r] - self.contacts.y[og])
                if np.count_nonzero(wall):
                    sel = wall[bi].nonzero()[0]
                    ax[sel], ay[sel] = -wx[bi[sel]], -wy[bi[sel]]
                # A uniform heading in the half-plane pointing along ``away``.
                ux, uy = bx(rows), by(rows)
                flip = ux * ax + uy * ay < 0
                nx[rows] = np.where(flip, -ux, ux)
                ny[rows] = np.where(flip, -uy, uy)

        # Sec. II-B: returning, off a robot the opposed direction; along an object's edge, on
        # the side nearer the nest; the nest boundary is free.
        ret_contact = returning & has_other
        oq = q[any_q >= 0]
        if oq.size:
            ret_contact[oq] |= returning[oq]
        ri = ret_contact.nonzero()[0]
        if ri.size:
            o = other[ri]
            sel = (o >= 0).nonzero()[0]
            if sel.size:
                r = ri[sel]
                nx[r], ny[r] = _unit(x[r] - x[o[sel]], y[r] - y[o[sel]])
            r = ri[o < 0]
            if r.size:
                # Contact with an object only (a robot contact takes precedence).
                g = self.trial[r] * self.M + any_q[q.searchsorted(r)]
                ax, ay = _unit(x[r] - self.contacts.x[g], y[r] - self.contacts.y[g])
                tx, ty = -ay, ax
                flip = tx * -rx[r] + ty * -ry[r] < 0
                nx[r] = np.where(flip, -tx, tx)
                ny[r] = np.where(flip, -ty, ty)
        st.set_h(nh)
        moved = nh * self.step_len
        moved += xy
        st.set_xy(self.arena.clamp_rows(np.where(active, moved, xy), self.radius))
        return still

    def timeout(self, st: _State, step: int, still):
        """Sec. II, Table III: the search timer runs out -> failure, return home."""
        st.timer -= still
        ti = (still & (st.timer <= 0)).nonzero()[0]
        if ti.size == 0:
            return
        lv = self.lv
        st.phase[ti] = RETURNING
        st.ignore[ti] = -1
        st.failures[ti] += 1
        # Algorithm 1: VDR failure for P1; trip mode: P_obj failure of the assigned type.
        p, ns, nf = rules.vdr(st.p1[ti], st.n_succ[ti], st.n_fail[ti], False, True, lv.p_min, lv.p_max, lv.delta)
        st.p1[ti], st.n_succ[ti], st.n_fail[ti] = p, ns, nf
        if self.model.modified and not self.model.pickup_per_attempt:
            self._update_pobj(st, ti, st.assigned[ti], False)
        self.log.events(TIMEOUT, step, ti, st.assigned[ti], -1, st)

    def arrive(self, st: _State, step: int):
        """Sec. II-B: entering the nest ends the trip; a carried object is delivered (success)."""
        r2 = st.x * st.x
        r2 += st.y * st.y
        ai = ((st.phase == RETURNING) & (r2 < self.nest2)).nonzero()[0]
        if ai.size == 0:
            return
        lv = self.lv
        ctype, cobj = st.carrying[ai], st.carried[ai]
        deliver = ctype > 0
        di = ai[deliver]
        st.phase[ai] = RESTING
        # A resting robot is queried for objects only while it disregards one (``sense``).
        st.clear_until[ai] = np.where(st.ignore[ai] >= 0, st.clear_until[ai], np.inf)
        if di.size:
            st.successes[di] += 1
            p, ns, nf = rules.vdr(st.p1[di], st.n_succ[di], st.n_fail[di], True, False, lv.p_min, lv.p_max, lv.delta)
            st.p1[di], st.n_succ[di], st.n_fail[di] = p, ns, nf
            if self.model.modified and not self.model.pickup_per_attempt:
                self._update_pobj(st, di, ctype[deliver], True)
        st.carrying[ai] = 0
        st.carried[ai] = -1
        st.assigned[ai] = 0
        self.log.events(ARRIVE, step, ai, np.where(deliver, ctype, np.int8(0)), np.where(deliver, cobj, -1), st)
        if di.size:
            self.respawn(st, step, self.trial[di], cobj[deliver].astype(np.int64))

    def _first_free(self, pools, b):
        """(found, k): whether pool r of trial b[r] has a free candidate, and the first one.

        The first candidates are nearly always free: test FIRST_CANDIDATES of them, and the
        whole pool only for the rows where none of those is (the same first free candidate).
        """
        K = min(FIRST_CANDIDATES, pools.shape[1])
        free = ~self.contacts.occupied(pools[:, :K, 0], pools[:, :K, 1], b, self.place_dist)
        found = free.any(axis=1)
        k = free.argmax(axis=1)
        if K < pools.shape[1] and np.count_nonzero(found) < found.size:
            rest = (~found).nonzero()[0]
            free = ~self.contacts.occupied(pools[rest, :, 0], pools[rest, :, 1], b[rest], self.place_dist)
            found[rest], k[rest] = free.any(axis=1), free.argmax(axis=1)
        return found, k

    def respawn(self, st: _State, step: int, bs, js):
        """Sec. III-A: a delivered object reappears at a random free place, same type.

        Deliveries are placed in order within a trial (each sees the ones before it) and in
        parallel across trials: round r places the r-th delivery of every trial that has one.
        """
        objs, M, N = self.objs, self.M, self.N
        if bs.size == 1:
            # The common case: one delivery (one round, one trial; no sorting into rounds).
            self.delivered[bs[0], objs.kind[js[0]] - 1] += 1
            rounds = ((bs, js),)
        else:
            np.add.at(self.delivered, (bs, objs.kind[js] - 1), 1)
            first = np.searchsorted(bs, bs)                 # bs is ascending
            rank = np.arange(bs.size) - first
            rounds = [(bs[rank == r], js[rank == r]) for r in range(int(rank.max()) + 1)]
        near = []
        for b, j in rounds:
            if b.size == 1:
                pools, t = self.pools[b[0]], int(b[0])
                while True:
                    pool = pools.next()
                    # Nearly always the first candidate is free: it alone, then the pool.
                    if not self.contacts.occupied_at(pool[0, 0], pool[0, 1], t, self.place_dist):
                        k = 0
                        break
                    found, k = self._first_free(pool[None], b)
                    if found[0]:
                        k = int(k[0])
                        break
                px, py = pool[k:k + 1, 0].copy(), pool[k:k + 1, 1].copy()
                xy = pool[k:k + 1].copy()
            else:
                px, py = np.empty(b.size), np.empty(b.size)
                todo = np.arange(b.size)
                while todo.size:
                    pools = np.stack([self.pools[t].next() for t in b[todo].tolist()])     # (R, POOL, 2)
                    found, k = self._first_free(pools, b[todo])
                    done = found.nonzero()[0]
                    px[todo[done]] = pools[done, k[done], 0]
                    py[todo[done]] = pools[done, k[done], 1]
                    todo = todo[~found]
                xy = np.stack([px, py], axis=1)
            objs.pos[b, j] = xy
            objs.on_floor[b, j] = True
            self.contacts.placed(b, j, px, py)
            self.log.objects(b * M + j, step, xy, PLACED)
            # A robot of the trial that was clear of objects may now be near the new one (a
            # resting robot, clear_until = inf, is not queried: see ``arrive``).
            rows = self.rows[b].ravel()
            reach = self.r_object + (st.clear_until[rows] - step + 1) * self.step_len
            dx, dy = st.x[rows] - np.repeat(px, N), st.y[rows] - np.repeat(py, N)
            dx *= dx
            dy *= dy
            dx += dy
            near.append(rows[(dx < reach * reach) & (reach < np.inf)])
        near = near[0] if len(near) == 1 else np.concatenate(near)
        if near.size:
            st.clear_until[near] = np.minimum(st.clear_until[near], step)


def _check_finite(st: _State, objs: Objects, step: int, seeds: Sequence[int], N: int, modified: bool) -> None:
    """Guard (docs/reliability.md): stop at the first non-finite quantity, naming it, the step
    and the trial's seed. Run at every recorded step, before the values are recorded."""
    checks = [("robot position", st.xy), ("robot heading", st.h),
              ("P1", st.p1[None])]
    if modified:
        checks.append(("P_obj", st.pobj.T))
    for name, a in checks:
        bad = ~np.isfinite(a).all(axis=0)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SimulationError(f"non-finite {name} at step {step} (trial seed {seeds[row // N]}, robot {row % N})")
    bad = ~np.isfinite(objs.pos).all(axis=(1, 2))
    if bad.any():
        raise SimulationError(f"non-finite object position at step {step} (trial seed {seeds[int(np.flatnonzero(bad)[0])]})")


def run(model: Model, seeds: Sequence[int], block: int = 128,
        observer: Optional[Callable[[int, Swarm, Objects], None]] = None,
        progress: Optional[Callable[[int], None]] = None) -> list[TrialRecord]:
    """Simulate one trial per seed as one batch.

    Args:
        model: validated parameters (``Model.from_config``); the seed inside it is ignored.
        seeds: one seed per trial.
        block: steps of random draws fetched at once (does not change the results).
        observer: called as ``observer(step, swarm, objects)`` after every step (tests only);
            ``swarm`` is a copy made for the call, ``objects`` is the loop's own (updated in
            place: copy what you keep).
        progress: called as ``progress(steps_done)`` once per block of steps and at the end.
    Returns:
        one ``TrialRecord`` per seed, in the order of ``seeds``.
    """
    cfg = model.cfg
    arena = Arena.from_config(cfg.arena)
    streams = _Streams(seeds, model.n_robots, block)
    swarm, objs = init(model, streams, arena)
    B, N = swarm.p1.shape
    M = len(objs.kind)
    st = _State.from_swarm(swarm)
    log = _Log(N, M)
    margin = cfg.swarm.object_radius + cfg.robot.clearance
    pools = [_FloorPools(arena, g, margin) for g in streams.respawn]
    sim = _Stepper(model, arena, objs, B, N, log, pools)
    log.objects(np.arange(B * M), 0, objs.pos.reshape(-1, 2).copy(), PLACED)

    n_rec = model.n_steps // model.record_every + 1
    traj = {k: np.empty((n_rec, B * N), dt) for k, dt in
            (("x", float), ("y", float), ("phase", np.int8), ("carrying", np.int8),
             ("p1", float), ("pobj1", float), ("pobj2", float))}
    rec_steps = np.empty(n_rec, np.int64)

    def record(i, step):
        rec_steps[i] = step
        traj["x"][i] = st.x; traj["y"][i] = st.y
        traj["phase"][i] = st.phase; traj["carrying"][i] = st.carrying
        traj["p1"][i] = st.p1; traj["pobj1"][i] = st.pobj[:, 0]; traj["pobj2"][i] = st.pobj[:, 1]

    record(0, 0)
    noise = cfg.robot.heading_noise
    # Small batches: the bounce headings of a block in one go; large: only where needed.
    bulk_bounce = B * N <= 4096
    k = blk = streams.block
    for step in range(1, model.n_steps + 1):
        if k == blk:
            if progress is not None and step > 1:
                progress(step - 1)
            blk = min(streams.block, model.n_steps - step + 1)
            u = streams.block_draws(blk)
            ang = (2 * u[:, U_NOISE] - 1) * noise
            cos, sin = np.cos(ang), np.sin(ang)
            if bulk_bounce:
                a = 2 * np.pi * u[:, U_BOUNCE]
                bcos, bsin = np.cos(a), np.sin(a)
            k = 0
        uk = u[k]
        if bulk_bounce:
            bx, by = bcos[k].take, bsin[k].take
        else:
            ub = uk[U_BOUNCE]
            bx = lambda rows: np.cos(2 * np.pi * ub[rows])
            by = lambda rows: np.sin(2 * np.pi * ub[rows])

        sim.leave(st, step, uk[U_LEAVE], uk[U_TYPE])
        returning = st.phase == RETURNING
        active = st.phase != RESTING
        other, q, any_q, hit_q = sim.sense(st, step, active)
        bump, bump_obj = sim.pick_up(st, step, q, hit_q, uk[U_PICK])
        still = sim.move(st, returning, active, bump, bump_obj, other, q, any_q, cos[k], sin[k], bx, by)
        sim.timeout(st, step, still)
        sim.arrive(st, step)
        k += 1

        if step % model.record_every == 0:
            _check_finite(st, objs, step, seeds, N, model.modified)
            record(step // model.record_every, step)
        if observer is not None:
            observer(step, st.swarm(B, N), objs)

    if progress is not None:
        progress(model.n_steps)
    swarm = st.swarm(B, N)
    events = log.split_events(B)
    objects = log.split_objects(B, objs.kind)
    p1_0 = float(cfg.algorithm.leave.p_initial)
    traj3 = {k: v.reshape(n_rec, B, N) for k, v in traj.items()}
    out = []
    for b, seed in enumerate(seeds):
        robots = {
            "robot": np.arange(N), "capability_1": swarm.capability[b, :, 0], "capability_2": swarm.capability[b, :, 1],
            "p1_initial": np.full(N, p1_0), "p1_final": swarm.p1[b].copy(),
            "pobj1_initial": np.full(N, model.pobj_initial[0] if model.modified else np.nan),
            "pobj1_final": swarm.pobj[b, :, 0].copy(),
            "pobj2_initial": np.full(N, model.pobj_initial[1] if model.modified else np.nan),
            "pobj2_final": swarm.pobj[b, :, 1].copy(),
            "trips": swarm.trips[b].copy(), "successes": swarm.successes[b].copy(), "failures": swarm.failures[b].copy(),
        }
        tr = {"step": np.repeat(rec_steps, N)}
        tr.update({k: v[:, b, :].reshape(-1) for k, v in traj3.items()})
        tr["robot"] = np.tile(np.arange(N), n_rec)
        out.append(TrialRecord(seed=int(seed), robots=robots, events=events[b], trajectories=tr,
                               objects=objects[b], n_steps=model.n_steps,
                               delivered=(int(sim.delivered[b, 0]), int(sim.delivered[b, 1]))))
    return out
