"""Init, step and run for a batch of B independent trials (paper Sec. II and IV).

``run(model, seeds)`` simulates one trial per seed, all in one vectorised step loop, and returns
one ``TrialRecord`` per seed: robot table, event log, trajectory samples and object log as
columns of numpy arrays. Hydra and the store are not imported here.

Randomness: trial ``b`` owns ``SeedSequence(seeds[b])``, spawned into three streams: ``init``
(capabilities, start positions, first objects), ``step`` (a fixed 5 uniforms per robot per
step, drawn in blocks) and ``respawn`` (new object positions, consumed only at deliveries). The
values a trial sees never depend on the other trials of the batch, so a trial's records are
identical alone or at any position of any batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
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


class _Streams:
    """Per-trial generators; step draws come in blocks of ``block`` steps."""

    def __init__(self, seeds: Sequence[int], n_robots: int, block: int):
        self.children = [np.random.SeedSequence(int(s)).spawn(3) for s in seeds]
        self.init = [np.random.Generator(np.random.PCG64(c[0])) for c in self.children]
        self.step = [np.random.Generator(np.random.PCG64(c[1])) for c in self.children]
        self.respawn = [np.random.Generator(np.random.PCG64(c[2])) for c in self.children]
        self.n, self.block = n_robots, block
        self._buf = None
        self._k = block

    def draws(self):
        """(B, N_DRAWS, N) uniforms in [0, 1) for the next step."""
        if self._k == self.block:
            # C order: a block of K steps is exactly K consecutive single-step draws.
            self._buf = np.stack([g.random((self.block, N_DRAWS, self.n)) for g in self.step], axis=1)
            self._k = 0
        u = self._buf[self._k]
        self._k += 1
        return u


def _place_objects(arena: Arena, rng, kinds, r_obj, gap, existing=None):
    """Non-overlapping uniform positions on the floor for objects of ``kinds`` (sequential).

    A cell hash keeps it O(M). ``existing`` (K, 2) are positions already on the floor.
    """
    cell = 2 * r_obj + gap
    grid: dict = {}
    placed = []
    if existing is not None:
        for p in existing:
            grid.setdefault((int(p[0] // cell), int(p[1] // cell)), []).append(p)
    margin = r_obj + gap
    pool = np.empty((0, 2))
    for _ in range(len(kinds)):
        while True:
            if len(pool) == 0:
                pool = arena.sample_floor(rng, 64, margin)
            p, pool = pool[0], pool[1:]
            cx, cy = int(p[0] // cell), int(p[1] // cell)
            near = [q for dx in (-1, 0, 1) for dy in (-1, 0, 1) for q in grid.get((cx + dx, cy + dy), ())]
            if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 >= cell * cell for q in near):
                grid.setdefault((cx, cy), []).append(p)
                placed.append(p)
                break
    return np.array(placed).reshape(-1, 2)


def _unit(v):
    n = np.sqrt(np.einsum("...k,...k->...", v, v))[..., None]
    return v / np.where(n > 0, n, 1.0)


def _random_away(u, away):
    """Uniform random heading in the half-plane pointing along ``away`` (the bounce, Sec. II-A-2)."""
    a = 2 * np.pi * u
    h = np.stack([np.cos(a), np.sin(a)], axis=-1)
    flip = np.einsum("...k,...k->...", h, away) < 0
    return np.where(flip[..., None], -h, h)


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
    opos = np.empty((B, M, 2))
    for b, rng in enumerate(streams.init):
        cap[b] = rng.uniform(lo, hi, size=(N, 2))
        pos[b] = arena.sample_nest(rng, N, cfg.robot.radius)
        a = rng.random(N) * 2 * np.pi
        head[b] = np.stack([np.cos(a), np.sin(a)], axis=-1)
        opos[b] = _place_objects(arena, rng, kinds, cfg.swarm.object_radius, cfg.robot.clearance)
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


class _Log:
    """Append-only event and object logs; split per trial at the end."""

    def __init__(self):
        self.ev = {k: [] for k in ("b", "robot", "step", "kind", "object_type", "object", "p1", "pobj1", "pobj2", "x", "y")}
        self.ob = {k: [] for k in ("b", "object", "object_type", "step", "x", "y", "kind")}

    def events(self, mask, kind, step, swarm: Swarm, object_type, obj):
        b, n = np.nonzero(mask)
        if len(b) == 0:
            return
        e = self.ev
        e["b"].append(b); e["robot"].append(n)
        e["step"].append(np.full(len(b), step)); e["kind"].append(np.broadcast_to(kind, mask.shape)[b, n])
        e["object_type"].append(object_type[b, n]); e["object"].append(obj[b, n])
        e["p1"].append(swarm.p1[b, n]); e["pobj1"].append(swarm.pobj[b, n, 0]); e["pobj2"].append(swarm.pobj[b, n, 1])
        e["x"].append(swarm.pos[b, n, 0]); e["y"].append(swarm.pos[b, n, 1])

    def objects(self, b, j, kinds, step, pos, kind):
        o = self.ob
        b = np.atleast_1d(b); j = np.atleast_1d(j)
        o["b"].append(b); o["object"].append(j); o["object_type"].append(kinds[j])
        o["step"].append(np.full(len(b), step)); o["x"].append(pos[:, 0]); o["y"].append(pos[:, 1])
        o["kind"].append(np.full(len(b), kind))

    @staticmethod
    def split(cols: dict, B: int):
        cat = {k: (np.concatenate(v) if v else np.empty(0)) for k, v in cols.items()}
        b = cat.pop("b").astype(np.int64)
        order = np.argsort(b, kind="stable")
        bounds = np.searchsorted(b[order], np.arange(B + 1))
        return [{k: v[order[bounds[i]:bounds[i + 1]]] for k, v in cat.items()} for i in range(B)]


def run(model: Model, seeds: Sequence[int], block: int = 128,
        observer: Optional[Callable[[int, Swarm, Objects], None]] = None) -> list[TrialRecord]:
    """Simulate one trial per seed as one batch.

    Args:
        model: validated parameters (``Model.from_config``); the seed inside it is ignored.
        seeds: one seed per trial.
        block: steps of random draws fetched at once (does not change the results).
        observer: called as ``observer(step, swarm, objects)`` after every step (tests only).
    """
    cfg = model.cfg
    arena = Arena.from_config(cfg.arena)
    streams = _Streams(seeds, model.n_robots, block)
    swarm, objs = init(model, streams, arena)
    B, N = swarm.p1.shape
    M = len(objs.kind)
    rb = cfg.robot
    step_len = rb.speed * cfg.timing.dt
    r_robot = 2 * rb.radius + rb.clearance
    r_object = rb.radius + cfg.swarm.object_radius + rb.clearance
    r_nest = arena.nest_radius + rb.radius + rb.clearance
    lv = cfg.algorithm.leave
    pmin_o, pmax_o, delta_o = (np.array(v) for v in (model.pobj_min, model.pobj_max, model.pobj_delta))
    types = np.array([1, 2], dtype=np.int8)
    bb = np.arange(B)[:, None]

    log = _Log()
    for b in range(B):
        log.objects(np.full(M, b), np.arange(M), objs.kind, 0, objs.pos[b], PLACED)
    n_rec = model.n_steps // model.record_every + 1
    traj = {k: np.empty((n_rec, B, N), dt) for k, dt in
            (("step", np.int64), ("x", float), ("y", float), ("phase", np.int8), ("carrying", np.int8),
             ("p1", float), ("pobj1", float), ("pobj2", float))}

    def record(i, step):
        traj["step"][i] = step
        traj["x"][i] = swarm.pos[..., 0]; traj["y"][i] = swarm.pos[..., 1]
        traj["phase"][i] = swarm.phase; traj["carrying"][i] = swarm.carrying
        traj["p1"][i] = swarm.p1; traj["pobj1"][i] = swarm.pobj[..., 0]; traj["pobj2"][i] = swarm.pobj[..., 1]

    def update_pobj(success, failure, kind):
        # Sec. IV-B, Algorithm 2: VDR on P_obj-k of the event's type only; other type untouched.
        onehot = kind[..., None] == types
        swarm.pobj, swarm.n_succ_obj, swarm.n_fail_obj = rules.vdr(
            swarm.pobj, swarm.n_succ_obj, swarm.n_fail_obj,
            success[..., None] & onehot, failure[..., None] & onehot, pmin_o, pmax_o, delta_o)

    record(0, 0)
    delivered = np.zeros((B, 2), np.int64)
    minus1 = np.full((B, N), -1, np.int32)
    zero8 = np.zeros((B, N), np.int8)
    for step in range(1, model.n_steps + 1):
        u = streams.draws()

        # Sec. II, IV: a resting robot leaves the nest with probability P1 per control step.
        leaving = (swarm.phase == RESTING) & (u[:, U_LEAVE] < swarm.p1)
        if leaving.any():
            swarm.phase = np.where(leaving, SEARCHING, swarm.phase).astype(np.int8)
            swarm.timer = np.where(leaving, model.search_steps, swarm.timer)
            swarm.trips = swarm.trips + leaving
            if model.modified:
                # Sec. IV-B: assigned type k with probability P_obj-k / (P_obj-1 + P_obj-2).
                k = np.where(u[:, U_TYPE] < rules.assignment_probability(swarm.pobj), 1, 2).astype(np.int8)
                swarm.assigned = np.where(leaving, k, swarm.assigned).astype(np.int8)
            log.events(leaving, LEAVE, step, swarm, swarm.assigned, minus1)

        searching = swarm.phase == SEARCHING
        returning = swarm.phase == RETURNING
        active = searching | returning
        # Sense: contacts at the current positions.
        other = neighbours.nearest_robot(swarm.pos, active, r_robot)
        any_obj, obj, still = neighbours.nearest_object(swarm.pos, objs.pos, objs.on_floor, r_object, swarm.ignore)
        swarm.ignore = np.where(still, swarm.ignore, -1).astype(np.int32)

        # Sec. II-A-3: contact with an object while searching: attempt a pick-up (modified: only
        # objects of the assigned type; others are obstacles).
        touching = searching & (obj >= 0)
        okind = objs.kind[np.maximum(obj, 0)]
        attempt = touching & ((okind == swarm.assigned) if model.modified else True)
        obstacle = touching & ~attempt
        cap = np.take_along_axis(swarm.capability, (np.maximum(okind, 1) - 1)[..., None].astype(np.intp), axis=2)[..., 0]
        grab = attempt & (u[:, U_PICK] < cap)
        picked, failed = grab, attempt & ~grab
        if grab.sum() > 1:
            # Two robots grabbing one object in one step: the lower robot index gets it; the
            # other attempt has no effect and no event (docs/model.md).
            gb, gn = np.nonzero(grab)
            key = gb * M + obj[gb, gn]
            _, first = np.unique(key, return_index=True)
            picked = np.zeros_like(grab)
            picked[gb[first], gn[first]] = True
        if attempt.any():
            if picked.any():
                pb, pn = np.nonzero(picked)
                pj = obj[pb, pn]
                objs.on_floor[pb, pj] = False
                log.objects(pb, pj, objs.kind, step, objs.pos[pb, pj], PICKED)
                swarm.phase = np.where(picked, RETURNING, swarm.phase).astype(np.int8)
                swarm.carrying = np.where(picked, okind, swarm.carrying).astype(np.int8)
                swarm.carried = np.where(picked, obj, swarm.carried).astype(np.int32)
            swarm.ignore = np.where(failed, obj, swarm.ignore).astype(np.int32)
            if model.pickup_per_attempt:
                update_pobj(picked, failed, okind)
            done = picked | failed
            log.events(done, np.where(picked, PICKUP_SUCCESS, PICKUP_FAILURE), step, swarm,
                       np.where(done, okind, 0), np.where(done, obj, -1))

        # Searching motion (Sec. II-A): bounce off objects, robots, the nest and the wall, else
        # move forward with the heading perturbed by noise.
        pos, head = swarm.pos, swarm.heading
        still_searching = searching & ~picked
        obj_away = _unit(pos - objs.pos[bb, np.maximum(obj, 0)])
        rob_away = _unit(pos - pos[bb, np.maximum(other, 0)])
        radial = _unit(pos)
        gap = arena.wall_gap(pos)
        normal = arena.wall_normal(pos)
        hit_obj = failed | obstacle
        hit_rob = ~hit_obj & (other >= 0)
        r2 = np.einsum("bnk,bnk->bn", pos, pos)
        hit_nest = ~hit_obj & ~hit_rob & (r2 < r_nest * r_nest) & (np.einsum("bnk,bnk->bn", head, radial) < 0)
        hit_wall = (gap < rb.radius + rb.clearance) & (np.einsum("bnk,bnk->bn", head, normal) > 0)
        away = np.where(hit_wall[..., None], -normal,
               np.where(hit_obj[..., None], obj_away, np.where(hit_rob[..., None], rob_away, radial)))
        bounce = still_searching & (hit_obj | hit_rob | hit_nest | hit_wall)
        ang = (2 * u[:, U_NOISE] - 1) * rb.heading_noise
        c, s = np.cos(ang), np.sin(ang)
        noisy = np.stack([head[..., 0] * c - head[..., 1] * s, head[..., 0] * s + head[..., 1] * c], axis=-1)
        new_head = np.where(bounce[..., None], _random_away(u[:, U_BOUNCE], away), noisy)

        # Returning motion (Sec. II-B): head for the origin; off a robot, the opposed direction;
        # along an object's edge, on the side nearer the nest; the nest boundary is free.
        to_nest = -radial
        any_away = _unit(pos - objs.pos[bb, np.maximum(any_obj, 0)])
        tangent = np.stack([-any_away[..., 1], any_away[..., 0]], axis=-1)
        tangent = np.where((np.einsum("bnk,bnk->bn", tangent, to_nest) < 0)[..., None], -tangent, tangent)
        ret_head = np.where((returning & (other >= 0))[..., None], rob_away,
                   np.where((returning & (any_obj >= 0))[..., None], tangent, to_nest))
        heading = np.where(still_searching[..., None], new_head,
                  np.where((returning | picked)[..., None], ret_head, head))
        moving = (still_searching | returning | picked)[..., None]
        swarm.heading = heading
        swarm.pos = arena.clamp(np.where(moving, pos + step_len * heading, pos), rb.radius)

        # Sec. II, Table III: the search timer runs out -> failure, return home.
        swarm.timer = np.where(swarm.phase == SEARCHING, swarm.timer - 1, swarm.timer)
        timeout = (swarm.phase == SEARCHING) & (swarm.timer <= 0)
        if timeout.any():
            swarm.phase = np.where(timeout, RETURNING, swarm.phase).astype(np.int8)
            swarm.ignore = np.where(timeout, -1, swarm.ignore).astype(np.int32)
            swarm.failures = swarm.failures + timeout
            # Algorithm 1: VDR failure for P1; trip mode: P_obj failure of the assigned type.
            swarm.p1, swarm.n_succ, swarm.n_fail = rules.vdr(
                swarm.p1, swarm.n_succ, swarm.n_fail, False, timeout, lv.p_min, lv.p_max, lv.delta)
            if model.modified and not model.pickup_per_attempt:
                update_pobj(False, timeout, swarm.assigned)
            log.events(timeout, TIMEOUT, step, swarm, swarm.assigned, minus1)

        # Sec. II-B: entering the nest ends the trip; a carried object is delivered (success).
        r2 = np.einsum("bnk,bnk->bn", swarm.pos, swarm.pos)
        arrive = (swarm.phase == RETURNING) & (r2 < arena.nest_radius ** 2)
        if arrive.any():
            deliver = arrive & (swarm.carrying > 0)
            carried_type, carried_obj = swarm.carrying.copy(), swarm.carried.copy()
            swarm.phase = np.where(arrive, RESTING, swarm.phase).astype(np.int8)
            swarm.successes = swarm.successes + deliver
            swarm.p1, swarm.n_succ, swarm.n_fail = rules.vdr(
                swarm.p1, swarm.n_succ, swarm.n_fail, deliver, False, lv.p_min, lv.p_max, lv.delta)
            if model.modified and not model.pickup_per_attempt:
                update_pobj(deliver, False, carried_type)
            swarm.carrying = np.where(arrive, 0, swarm.carrying).astype(np.int8)
            swarm.carried = np.where(arrive, -1, swarm.carried).astype(np.int32)
            swarm.assigned = np.where(arrive, 0, swarm.assigned).astype(np.int8)
            log.events(arrive, ARRIVE, step, swarm, np.where(deliver, carried_type, zero8),
                       np.where(deliver, carried_obj, -1))
            if deliver.any():
                # Sec. III-A: a delivered object reappears at a random free place, same type.
                db, dn = np.nonzero(deliver)
                for b, n in zip(db, dn):
                    j = carried_obj[b, n]
                    k = objs.kind[j]
                    delivered[b, k - 1] += 1
                    p = _place_objects(arena, streams.respawn[b], objs.kind[j:j + 1], cfg.swarm.object_radius,
                                       rb.clearance, existing=objs.pos[b][objs.on_floor[b]])
                    objs.pos[b, j] = p[0]
                    objs.on_floor[b, j] = True
                    log.objects(b, j, objs.kind, step, p, PLACED)

        if step % model.record_every == 0:
            if not np.isfinite(swarm.pos).all():
                raise SimulationError(f"non-finite robot position at step {step}")
            if not np.isfinite(swarm.p1).all():
                raise SimulationError(f"non-finite P1 at step {step}")
            record(step // model.record_every, step)
        if observer is not None:
            observer(step, swarm, objs)

    events = _Log.split(log.ev, B)
    objects = _Log.split(log.ob, B)
    p1_0 = float(lv.p_initial)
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
        tr = {k: v[:, b, :].reshape(-1) for k, v in traj.items()}
        tr["step"] = np.repeat(traj["step"][:, b, 0], N)
        tr["robot"] = np.tile(np.arange(N), n_rec)
        out.append(TrialRecord(seed=int(seed), robots=robots, events=events[b], trajectories=tr,
                               objects=objects[b], n_steps=model.n_steps,
                               delivered=(int(delivered[b, 0]), int(delivered[b, 1]))))
    return out
