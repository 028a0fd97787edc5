"""Init and run for a batch of B independent trials (paper Sec. II and IV).

``run(models, seeds)`` simulates one trial per seed, all in one vectorised step loop
(``phases.step``), and returns one ``TrialRecord`` per seed: robot table, event log, trajectory
samples and object log as columns of numpy arrays. The trials of a batch share the array shapes
(``Model.shape_key``) and may differ in every other parameter (``params``). Hydra and the store
are not imported here.

Randomness: trial ``b`` owns ``SeedSequence(seeds[b])``, spawned into three streams: ``init``
(capabilities, start positions, first objects), ``step`` (a fixed 5 uniforms per robot per
step, drawn in blocks) and ``respawn`` (new object positions, consumed only at deliveries, or at
appearances under ``supply=rate``, whose Poisson counts per step and type come from a fourth
child, spawn key 3, drawn for the whole run at the start); under ``algorithm=threshold`` a fifth
child, spawn key 4, draws the robots' thresholds; under ``swarm.schedule`` a sixth, spawn key 5,
chooses the robots that fail (docs/model.md sec. 7), for the whole run at the start. The
values a trial sees never depend on the other trials of the batch, so a trial's records are
identical alone or at any position of any batch, mixed or not.

Layout: ``state.Swarm``, rows ``b*N + n``; object rows are ``b*M + j``. A step updates the state
in place (a new array per phase costs a copy, which a small batch cannot afford); an observer is
handed ``Swarm.view()`` copies, and the loop's own ``Objects`` (updated in place).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from . import neighbours, phases, policies, rules
from .arena import Arena
from .model import Model
from .phases import (ARRIVE, CHANGE_KINDS, EVENT_KINDS, FAIL, JOIN, LEAVE, OBJECT_EVENTS, PICKED,  # noqa: F401
                     PICKUP_FAILURE, PICKUP_SUCCESS, PLACED, TIMEOUT, Change, NestParams, Params, RuleParams,
                     ThresholdParams, World)
from .state import INACTIVE, RESTING, Objects, Swarm

# Columns of the per-step uniform draws.
U_LEAVE, U_TYPE, U_NOISE, U_BOUNCE, U_PICK = range(5)
N_DRAWS = 5
# Candidate positions drawn at once when placing objects (one ``Arena.sample_floor`` call).
# Part of the model's random streams, not a tuning knob: another value gives other layouts.
POOL = 64
# Memory cap of one block of step draws and the values derived from it (float64 elements);
# any block gives the same numbers. Tuning constants of the contact search: neighbours.py.
_BLOCK_ELEMENTS = 1 << 22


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
    nest: Optional[dict] = None   # per trajectory sample: step, energy, robots_out, on_floor


class Draws(NamedTuple):
    """The uniforms of one step, (K,) each; ``noise`` as the (cos, sin) of the noise angle."""

    leave: np.ndarray
    type: np.ndarray
    noise: tuple
    bounce: np.ndarray
    pick: np.ndarray
    supply: Optional[np.ndarray] = None   # (B, 2) appearances per trial and type (supply=rate), else None
    change: Optional[Change] = None       # what the schedules change at the end of the step, else None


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

    def __init__(self, seeds: Sequence[int], n_robots: int, block: int, supply: Optional[Sequence[Model]] = None):
        # Children 0-2 are the same whatever the number spawned, so the fourth (supply=rate only),
        # the fifth (algorithm=threshold only) and the sixth (swarm.schedule only) leave the other
        # streams, and every record of the paper's model, as they were.
        children = [np.random.SeedSequence(int(s)).spawn(6) for s in seeds]
        self.init = [np.random.Generator(np.random.PCG64(c[0])) for c in children]
        # algorithm=threshold: the thresholds (docs/model.md sec. 6), from the fifth child.
        self.policy = [np.random.Generator(np.random.PCG64(c[4])) for c in children]
        self.step = [np.random.Generator(np.random.PCG64(c[1])) for c in children]
        self.respawn = [np.random.Generator(np.random.PCG64(c[2])) for c in children]
        self.n = n_robots
        # supply=rate: the appearances of every step, (n_steps, B, 2), from the fourth stream.
        # Placement positions come from the ``respawn`` stream, which the rate supply does not
        # otherwise use.
        # The rate of every step from supply.schedule (an unscheduled rate is one entry at 0):
        # numpy's Poisson draws per element, so an array of equal rates draws what the rate does.
        self.supply = None
        if supply is not None:
            self.supply = np.stack([np.random.Generator(np.random.PCG64(c[3])).poisson(
                at_every_step(m.supply_schedule, m.n_steps) * m.cfg.timing.dt, size=(m.n_steps, 2)).astype(np.int32)
                for c, m in zip(children, supply)], axis=1)
        self.children = children
        # Any block length gives the same numbers; cap it so a block stays a few tens of MB.
        self.block = max(1, min(block, _BLOCK_ELEMENTS // (9 * max(1, len(seeds) * n_robots))))

    def change(self, b: int) -> np.random.Generator:
        """swarm.schedule: trial b's generator of the robots that fail (docs/model.md sec. 7), the sixth stream."""
        return np.random.Generator(np.random.PCG64(self.children[b][5]))

    def block_draws(self, k: int) -> np.ndarray:
        """(k, N_DRAWS, B*N) uniforms in [0, 1) for the next k steps.

        C order: a block of k steps is exactly k consecutive single-step draws of each trial.
        """
        raw = np.stack([g.random((k, N_DRAWS, self.n)) for g in self.step], axis=2)
        return raw.reshape(k, N_DRAWS, -1)


def at_every_step(schedule, n_steps: int) -> np.ndarray:
    """docs/model.md sec. 7: (n_steps, ...) a schedule's value at steps 1..n_steps; an entry made
    at the end of step k holds from step k + 1 on."""
    ks = [k for k, _ in schedule[1:]] + [n_steps]
    return np.repeat(np.array([v for _, v in schedule], float), np.diff([0] + ks), axis=0)


def roster(schedule, n_robots: int, rng) -> list[tuple[int, list, list]]:
    """docs/model.md sec. 7: the robots of one trial that fail and join, [(step, fail, join)] after
    the start (robots 0..n0-1 active at it). A decrease fails robots chosen at random among the
    active ones (``rng.choice`` of the ascending active rows, without replacement); an increase
    brings in the lowest never-active robots. A failed robot does not rejoin."""
    n0 = schedule[0][1]
    active, fresh = list(range(n0)), list(range(n0, n_robots))
    out = []
    for k, n in schedule[1:]:
        fail, join = [], []
        if n < len(active):
            fail = sorted(rng.choice(np.array(active), len(active) - n, replace=False).tolist())
            active = [i for i in active if i not in set(fail)]
        elif n > len(active):
            join, fresh = fresh[:n - len(active)], fresh[n - len(active):]
            active = sorted(active + join)
        out.append((k, fail, join))
    return out


def changes(models: Sequence[Model], streams: "_Streams") -> dict:
    """step -> ``phases.Change``: the group's and P1's schedules of a batch, merged over its trials."""
    N = models[0].n_robots
    acc: dict = {}
    for b, m in enumerate(models):
        if m.swarm_schedule is not None:
            for k, fail, join in roster(m.swarm_schedule, N, streams.change(b)):
                e = acc.setdefault(k, ([], [], [], []))
                e[0].extend(b * N + i for i in fail)
                e[1].extend(b * N + i for i in join)
        for k, p in (m.leave_schedule or ())[1:]:
            e = acc.setdefault(k, ([], [], [], []))
            e[2].extend(range(b * N, (b + 1) * N))
            e[3].extend([p] * N)
    rows = lambda x: np.array(x, np.int64)
    return {k: Change(rows(f), rows(j), rows(r), np.array(p, float)) for k, (f, j, r, p) in acc.items()}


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
    return _place_initial_batch([arena], [rng], n, r_obj, gap)[0]


def _place_initial_batch(arenas, rngs, n: int, r_obj: float, gap: float) -> np.ndarray:
    """(B, n, 2): ``_place_initial`` for one arena and one generator per trial.

    The first round of candidates of every trial is accepted in one call (pairs only within a
    trial); a trial that needs more candidates continues alone, as the one-trial loop would.
    """
    dist = 2 * r_obj + gap
    pools = [_FloorPools(arena, rng, r_obj + gap) for arena, rng in zip(arenas, rngs)]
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


class Log:
    """Append-only event and object logs, gathered at the time of the event; split per trial."""

    def __init__(self, N: int, M: int, threshold: bool = False):
        self.N, self.M = N, M
        self.threshold = threshold   # events carry the robot's threshold (algorithm=threshold)
        self.ev: list = []
        self.ob: list = []
        self.th: list = []

    def events(self, kind, step: int, idx, object_type, obj, st: Swarm):
        """Events of robots ``idx`` (flat, ascending): kind scalar or (E,), object local or -1."""
        # Scalar kinds and objects are expanded when the log is split, not at every event.
        self.ev.append((kind, step, idx, object_type, obj,
                        st.p1.take(idx), st.pobj.take(idx, axis=0), st.xy.take(idx, axis=1)))
        if self.threshold:
            self.th.append(st.threshold.take(idx))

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
        if self.threshold:
            out["threshold"] = cat(self.th, float)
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
# Parameters and initial state


def params(models: Sequence[Model]) -> Params:
    """The ``phases.Params`` of a batch, one model per trial (all sharing ``shape_key``)."""
    m0 = models[0]
    N = m0.n_robots
    rb = m0.cfg.robot
    per_row = lambda f, dt=float: np.repeat(np.array([f(m) for m in models], dt), N, axis=0)
    per_trial = lambda f: np.array([f(m.cfg.nest, m.cfg.timing.dt) for m in models], float)
    lv = lambda m: m.cfg.algorithm.leave
    nest = lambda m: m.cfg.arena.nest_radius
    step_len = per_row(lambda m: m.cfg.robot.speed * m.cfg.timing.dt)
    r_object = rb.radius + m0.cfg.swarm.object_radius + rb.clearance
    rate = (1 - 1e-9) / step_len
    return Params(
        modified=m0.modified, per_attempt=m0.pickup_per_attempt,
        leave_rule=rules.get(getattr(m0, "leave_rule", "vdr")), pickup_rule=rules.get(getattr(m0, "pickup_rule", None) or "vdr"),
        assign=rules.get_assignment(getattr(m0, "assign", "proportional")),
        leave=RuleParams(per_row(lambda m: lv(m).p_min), per_row(lambda m: lv(m).p_max), per_row(lambda m: lv(m).delta)),
        pickup=RuleParams(per_row(lambda m: m.pobj_min), per_row(lambda m: m.pobj_max), per_row(lambda m: m.pobj_delta)),
        search_steps=per_row(lambda m: m.search_steps, np.int32),
        step_len=step_len,
        noise=per_row(lambda m: m.cfg.robot.heading_noise),
        r_nest2=per_row(lambda m: (nest(m) + rb.radius + rb.clearance) ** 2),
        nest2=per_row(lambda m: nest(m) ** 2),
        radius=rb.radius, r_robot=2 * rb.radius + rb.clearance,
        r_object=r_object, wall_margin=rb.radius + rb.clearance,
        place_dist=2 * m0.cfg.swarm.object_radius + rb.clearance,
        clear_rate=rate, clear_offset=r_object * rate + 1,
        respawn=m0.supply == "respawn", cap=m0.n_objects,
        nest=NestParams(energy_initial=per_trial(lambda n, dt: n.energy_initial),
                        per_item=per_trial(lambda n, dt: n.energy_per_item),
                        dt_resting=per_trial(lambda n, dt: dt * n.cost_resting), dt_out=per_trial(lambda n, dt: dt * n.cost_out)),
        threshold=_threshold_params(models, per_row) if m0.threshold else None,
        changes=m0.swarm_schedule is not None,
    )


def _threshold_params(models: Sequence[Model], per_row) -> ThresholdParams:
    """The ``phases.ThresholdParams`` of a batch of algorithm=threshold (docs/model.md sec. 6)."""
    th = lambda m: m.cfg.algorithm.threshold
    bounds = lambda m: th(m).bounds if th(m).bounds is not None else th(m).range
    return ThresholdParams(
        policy=policies.get(models[0].response), steepness=per_row(lambda m: th(m).steepness),
        reference=per_row(lambda m: m.cfg.nest.energy_initial), learn=models[0].learn_threshold,
        xi=per_row(lambda m: th(m).xi), phi=per_row(lambda m: th(m).phi),
        lo=per_row(lambda m: bounds(m)[0]), hi=per_row(lambda m: bounds(m)[1]), dt=per_row(lambda m: m.cfg.timing.dt))


def _row_arena(arenas: Sequence[Arena], N: int) -> Arena:
    """One Arena for the robot rows of a batch: the trials' sizes per row where they differ."""
    if len({(a.half, a.nest_radius) for a in arenas}) == 1:
        return arenas[0]
    return Arena(arenas[0].shape, np.repeat([a.half for a in arenas], N), np.repeat([a.nest_radius for a in arenas], N))


def init(models: Sequence[Model], streams: _Streams, arenas: Sequence[Arena]):
    """Initial swarm and objects: robots resting in the nest (Sec. III-B), objects on the floor.

    Returns:
        (Swarm, Objects).
    """
    m0 = models[0]
    B, N = len(streams.init), m0.n_robots
    slots = m0.object_slots
    kinds = np.array([1] * slots[0] + [2] * slots[1], dtype=np.int8)
    M = len(kinds)
    cap = np.empty((B, N, 2))
    pos = np.empty((B, N, 2))
    head = np.empty((B, N, 2))
    for b, (rng, m, arena) in enumerate(zip(streams.init, models, arenas)):
        lo, hi = m.cfg.swarm.capability
        cap[b] = rng.uniform(lo, hi, size=(N, 2))
        pos[b] = arena.sample_nest(rng, N, m.cfg.robot.radius)
        a = rng.random(N) * 2 * np.pi
        head[b] = np.stack([np.cos(a), np.sin(a)], axis=-1)
    # Each trial's objects come next in its own stream, so all trials can be placed together.
    # supply=rate starts with supply.initial objects per type, in the first slots of each type;
    # the other slots are off the floor (position 0, never read).
    n0 = m0.supply_initial
    on_floor = np.zeros(M, bool)
    on_floor[:n0[0]] = True
    on_floor[slots[0]:slots[0] + n0[1]] = True
    opos = np.zeros((B, M, 2))
    if on_floor.any():
        opos[:, on_floor] = _place_initial_batch(arenas, streams.init, int(on_floor.sum()), m0.cfg.swarm.object_radius,
                                                 m0.cfg.robot.clearance)
    K = B * N
    zeros = lambda *s, dt=np.int64: np.zeros((K,) + s, dtype=dt)
    threshold = np.full(K, np.nan)
    if m0.threshold:
        threshold = np.concatenate([rng.uniform(*m.cfg.algorithm.threshold.range, size=N)
                                    for rng, m in zip(streams.policy, models)])
    # No P1 under algorithm=threshold: the robots respond to the nest (docs/model.md sec. 6).
    p1 = np.repeat([p1_initial(m) for m in models], N)
    if m0.modified:
        pobj = np.repeat(np.array([m.pobj_initial for m in models], float), N, axis=0)
    else:
        pobj = np.full((K, 2), np.nan)
    phase = zeros(dt=np.int8)
    # swarm.schedule (docs/model.md sec. 7): robots n0.. of the pool are not active yet.
    for b, m in enumerate(models):
        if m.swarm_schedule is not None:
            phase[b * N + m.swarm_schedule[0][1]:(b + 1) * N] = INACTIVE
    swarm = Swarm(
        n_trials=B, n_robots=N,
        xy=np.ascontiguousarray(pos.reshape(K, 2).T), h=np.ascontiguousarray(head.reshape(K, 2).T),
        phase=phase, timer=zeros(dt=np.int32), assigned=zeros(dt=np.int8), carrying=zeros(dt=np.int8),
        carried=np.full(K, -1, np.int32), ignore=np.full(K, -1, np.int32), capability=cap.reshape(K, 2),
        p1=p1, n_succ=zeros(), n_fail=zeros(), pobj=pobj, n_succ_obj=zeros(2), n_fail_obj=zeros(2),
        threshold=threshold, trips=zeros(), successes=zeros(), failures=zeros(),
        clear_until=np.where(phase <= RESTING, np.inf, -np.inf), robot_clear_until=np.full(K, -np.inf),
    )
    return swarm, Objects(pos=opos, kind=kinds, on_floor=np.repeat(on_floor[None], B, axis=0))


def p1_initial(m: Model) -> float:
    """P1 at the start: algorithm.leave.p_initial, the leave schedule's first value, NaN under thresholds."""
    if m.threshold:
        return np.nan
    return m.leave_schedule[0][1] if m.leave_schedule is not None else float(m.cfg.algorithm.leave.p_initial)


def _check_finite(st: Swarm, objs: Objects, step: int, seeds: Sequence[int], m0: Model) -> None:
    """Guard (docs/reliability.md): stop at the first non-finite quantity, naming it, the step
    and the trial's seed. Run at every recorded step, before the values are recorded."""
    N = st.n_robots
    checks = [("robot position", st.xy), ("robot heading", st.h)]
    checks.append(("threshold", st.threshold[None]) if m0.threshold else ("P1", st.p1[None]))
    if m0.modified:
        checks.append(("P_obj", st.pobj.T))
    for name, a in checks:
        bad = ~np.isfinite(a).all(axis=0)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SimulationError(f"non-finite {name} at step {step} (trial seed {seeds[row // N]}, robot {row % N})")
    bad = ~np.isfinite(objs.pos).all(axis=(1, 2))
    if bad.any():
        raise SimulationError(f"non-finite object position at step {step} (trial seed {seeds[int(np.flatnonzero(bad)[0])]})")


# ---------------------------------------------------------------------------------------------
# The run


def _as_models(model, n: int) -> list[Model]:
    models = [model] * n if isinstance(model, Model) else list(model)
    if len(models) != n:
        raise ValueError(f"{len(models)} models for {n} seeds")
    if len({m.shape_key() for m in models}) > 1:
        raise ValueError("the models of one batch must share Model.shape_key() (see its docstring for "
                         "what it holds)")
    return models


def _draws(streams: _Streams, noise, n_steps: int, plan: dict):
    """The ``Draws`` of steps 1..n_steps, fetched in blocks, with the step's ``Change`` of ``plan``."""
    step = 1
    while step <= n_steps:
        blk = min(streams.block, n_steps - step + 1)
        u = streams.block_draws(blk)
        ang = (2 * u[:, U_NOISE] - 1) * noise
        cos, sin = np.cos(ang), np.sin(ang)
        for k in range(blk):
            supply = None if streams.supply is None else streams.supply[step - 1]
            yield step, Draws(u[k, U_LEAVE], u[k, U_TYPE], (cos[k], sin[k]), u[k, U_BOUNCE], u[k, U_PICK], supply,
                              plan.get(step))
            step += 1


def active_at_start(models: Sequence[Model], N: int) -> np.ndarray:
    """(B, N) bool: the robots active at the start (docs/model.md sec. 7)."""
    n0 = [N if m.swarm_schedule is None else m.swarm_schedule[0][1] for m in models]
    return np.arange(N)[None, :] < np.array(n0)[:, None]


def _world(models: Sequence[Model], par: Params, objs: Objects, arenas, streams: _Streams, N: int) -> World:
    """The objects' contact index, the robots' contact search, placement pools and the logs."""
    B, M = objs.on_floor.shape
    m0 = models[0]
    margin = m0.cfg.swarm.object_radius + m0.cfg.robot.clearance
    # The index's cell is a little larger than the reach, so that a query also bounds how long
    # the robot stays clear of objects.
    cell = par.r_object + neighbours.OBJECT_CELL_STEPS * float(par.step_len.max())
    log = Log(N, M, threshold=m0.threshold)
    g = np.flatnonzero(objs.on_floor.reshape(-1))
    log.objects(g, 0, objs.pos.reshape(-1, 2)[g].copy(), PLACED)
    return World(
        arena=_row_arena(arenas, N), objects=objs,
        index=neighbours.object_contacts(objs.pos, objs.on_floor, par.r_object, max(a.half for a in arenas), cell=cell),
        robots=neighbours.robot_search(B, N, par.r_robot, par.step_len),
        pools=[_FloorPools(a, g, margin) for a, g in zip(arenas, streams.respawn)],
        log=log, delivered=np.zeros((B, 2), np.int64), trial=np.arange(B * N) // N, kind_flat=np.tile(objs.kind, B),
        spent=np.zeros(B), present=np.count_nonzero(active_at_start(models, N), axis=1).astype(np.int64),
    )


def run(model, seeds: Sequence[int], block: int = 128,
        observer: Optional[Callable[[int, object, Objects], None]] = None,
        progress: Optional[Callable[[int], None]] = None) -> list[TrialRecord]:
    """Simulate one trial per seed as one batch.

    Args:
        model: one ``Model`` for every trial, or a list of Models, one per seed, sharing
            ``Model.shape_key()`` (a mixed-parameter batch); a Model's own seed is ignored.
        seeds: one seed per trial.
        block: steps of random draws fetched at once (does not change the results).
        observer: called as ``observer(step, swarm, objects)`` after every step (tests only);
            ``swarm`` is ``Swarm.view()``, (B, N, ...) copies; ``objects`` is the loop's own
            (updated in place: copy what you keep).
        progress: called as ``progress(steps_done)`` once per block of steps and at the end.
    Returns:
        one ``TrialRecord`` per seed, in the order of ``seeds``.
    """
    models = _as_models(model, len(seeds))
    m0 = models[0]
    arenas = [Arena.from_config(m.cfg.arena) for m in models]
    par = params(models)
    streams = _Streams(seeds, m0.n_robots, block, models if m0.supply == "rate" else None)
    st, objs = init(models, streams, arenas)
    B, N = st.n_trials, st.n_robots
    world = _world(models, par, objs, arenas, streams, N)
    log = world.log
    n_steps, every = m0.n_steps, m0.record_every
    n_rec = n_steps // every + 1
    traj = {k: np.empty((n_rec, B * N), dt) for k, dt in
            (("x", float), ("y", float), ("phase", np.int8), ("carrying", np.int8),
             ("p1", float), ("pobj1", float), ("pobj2", float)) + ((("threshold", float),) if m0.threshold else ())}
    nest = {k: np.empty((n_rec, B), dt) for k, dt in (("energy", float), ("robots_out", np.int64), ("on_floor", np.int64))}
    rec_steps = np.empty(n_rec, np.int64)

    def record(i, step):
        rec_steps[i] = step
        for k, v in (("x", st.x), ("y", st.y), ("phase", st.phase), ("carrying", st.carrying), ("p1", st.p1),
                     ("pobj1", st.pobj[:, 0]), ("pobj2", st.pobj[:, 1])):
            traj[k][i] = v
        if m0.threshold:
            traj["threshold"][i] = st.threshold
        nest["energy"][i] = phases.nest_energy(par, world)
        nest["robots_out"][i] = st.robots_out()
        nest["on_floor"][i] = objs.on_floor.sum(axis=1)

    record(0, 0)
    plan = changes(models, streams)
    for step, u in _draws(streams, par.noise, n_steps, plan):
        if progress is not None and step > 1 and (step - 1) % streams.block == 0:
            progress(step - 1)
        phases.step(par, st, world, step, u)
        if step % every == 0:
            _check_finite(st, objs, step, seeds, m0)
            record(step // every, step)
        if observer is not None:
            observer(step, st.view(), objs)
    if progress is not None:
        progress(n_steps)
    return _records(models, seeds, st, log, objs, traj, nest, rec_steps, world.delivered, plan)


def _records(models, seeds, st: Swarm, log: Log, objs: Objects, traj, nest, rec_steps, delivered, plan) -> list[TrialRecord]:
    """One TrialRecord per trial from the final state and the logs."""
    B, N = st.n_trials, st.n_robots
    n_rec = len(rec_steps)
    sw = st.view()
    events = log.split_events(B)
    objects = log.split_objects(B, objs.kind)
    traj3 = {k: v.reshape(n_rec, B, N) for k, v in traj.items()}
    out = []
    for b, (seed, m) in enumerate(zip(seeds, models)):
        p_obj = m.pobj_initial if m.modified else (np.nan, np.nan)
        robots = {
            "robot": np.arange(N), "capability_1": sw.capability[b, :, 0], "capability_2": sw.capability[b, :, 1],
            "p1_initial": np.full(N, p1_initial(m)), "p1_final": sw.p1[b].copy(),
            "pobj1_initial": np.full(N, p_obj[0]), "pobj1_final": sw.pobj[b, :, 0].copy(),
            "pobj2_initial": np.full(N, p_obj[1]), "pobj2_final": sw.pobj[b, :, 1].copy(),
            "trips": sw.trips[b].copy(), "successes": sw.successes[b].copy(), "failures": sw.failures[b].copy(),
        }
        if m.threshold:
            robots["threshold"] = traj3["threshold"][0, b].copy()
            robots["threshold_final"] = sw.threshold[b].copy()
        if m.swarm_schedule is not None:
            robots = _active_robots(robots, m, plan, b, N)
        tr = {"step": np.repeat(rec_steps, N)}
        tr.update({k: v[:, b, :].reshape(-1) for k, v in traj3.items()})
        tr["robot"] = np.tile(np.arange(N), n_rec)
        ne = {"step": rec_steps.copy(), **{k: v[:, b].copy() for k, v in nest.items()}}
        out.append(TrialRecord(seed=int(seed), robots=robots, events=events[b], trajectories=tr,
                               objects=objects[b], n_steps=m.n_steps,
                               delivered=(int(delivered[b, 0]), int(delivered[b, 1])), nest=ne))
    return out


def _active_robots(robots: dict, m: Model, plan: dict, b: int, N: int) -> dict:
    """docs/model.md sec. 7: the robots table of a trial under swarm.schedule: the robots that were
    ever active, with ``joined_s`` and ``failed_s`` (NaN: active from the start, never failed)."""
    dt = m.cfg.timing.dt
    joined, failed = np.full(N, np.nan), np.full(N, np.nan)
    for k in sorted(plan):
        ch = plan[k]
        joined[ch.join[ch.join // N == b] % N] = k * dt
        failed[ch.fail[ch.fail // N == b] % N] = k * dt
    ever = (np.arange(N) < m.swarm_schedule[0][1]) | ~np.isnan(joined)
    return {**{c: v[ever] for c, v in robots.items()}, "joined_s": joined[ever], "failed_s": failed[ever]}
