"""The phases of one control step (paper Sec. II and IV), one function each.

``step`` calls them in the paper's order: ``leave``, ``sense``, ``pick_up``, ``move_searching``,
``move_returning``, ``advance``, ``timeout``, ``arrive``, ``deliver`` (which calls ``respawn``
under the paper's supply), under ``supply=rate``, ``appear``, then ``nest`` (the nest's
energy, beyond the paper: docs/model.md sec. 6), and at a step where a schedule changes something,
``change`` (robots fail and join, P1 is set: docs/model.md sec. 7). Each phase
is a function of the parameters (``Params``), the state (``state.Swarm``, updated in place), the
world around it (``World``: objects and their contact index, placement pools, the logs) and its
inputs (draws, contacts), and returns what a later phase needs as a small explicit result.
docs/model.md sec. 2 describes every rule; each function cites its section of the paper.

Parameters that do not change array shapes are one value per robot row (``Params``), so the
trials of one batch may differ in them (a mixed-parameter batch); the values a trial sees are
its own, so its records are the same alone or in any batch.

Speed (docs/performance.md): at small batches a step costs numpy calls, not elements, so rare
transitions (leave, pick-up, time-out, arrival, bounce, contact while returning) work on the
index list of the robots concerned, not on whole-batch masks, and the contact queries skip the
robots proven clear (``sense``): a robot whose nearest floor object was at distance D at step s
moves at most one step length a step, so it cannot touch an object before step
s + floor((D - reach) / step length); objects only appear at respawns and appearances (``_put``),
which reset the bound of the robots near the new object. Skipping a query therefore never changes a result.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from . import neighbours, policies
from .arena import Arena
from .state import INACTIVE, RESTING, RETURNING, SEARCHING, Objects, Swarm

# Event kinds, in the order they are resolved within a step.
LEAVE, PICKUP_SUCCESS, PICKUP_FAILURE, TIMEOUT, ARRIVE = range(5)
EVENT_KINDS = ("leave", "pickup_success", "pickup_failure", "timeout", "arrive")
# docs/model.md sec. 7 (swarm.schedule): a robot leaves the swarm or joins it, at the end of a step.
FAIL, JOIN = 5, 6
CHANGE_KINDS = ("fail", "join")
PLACED, PICKED = 0, 1
OBJECT_EVENTS = ("placed", "picked")


class RuleParams(NamedTuple):
    """Bounds and step of a learning rule, one value per row (and per type for P_obj)."""

    p_min: np.ndarray
    p_max: np.ndarray
    delta: np.ndarray


class NestParams(NamedTuple):
    """The nest's energy (docs/model.md sec. 6), one value per trial, (B,)."""

    energy_initial: np.ndarray
    per_item: np.ndarray         # energy of one delivered object
    dt_resting: np.ndarray       # energy one resting robot uses in a control step (dt * cost_resting)
    dt_out: np.ndarray           # energy one robot out uses in a control step (dt * cost_out)


class ThresholdParams(NamedTuple):
    """Response thresholds (algorithm=threshold, docs/model.md sec. 6), one value per row, (K,)."""

    policy: Callable             # forage.policies: which resting robots leave (step, sigmoid, a user's)
    steepness: np.ndarray        # n of the sigmoid response
    reference: np.ndarray        # nest.energy_initial: the deficit is max(0, reference - E)
    learn: bool                  # thresholds learnt (Theraulaz et al. 1998)
    xi: np.ndarray               # fall per second out
    phi: np.ndarray              # rise per second resting
    lo: np.ndarray               # bounds of the learnt threshold
    hi: np.ndarray
    dt: np.ndarray               # control step, seconds


@dataclass(frozen=True)
class Params:
    """The parameters of a batch in the units of the step (metres, control steps).

    Shapes: (K,) one value per robot row, (K, 2) per row and object type; plain floats are the
    same in every trial of a batch (they fix the contact geometry: ``Model.shape_key``).
    """

    modified: bool               # Sec. IV-B: object types, P_obj-k, type assignment
    per_attempt: bool            # P_obj-k updated at each pick-up attempt (else once per trip)
    leave_rule: Callable         # forage.rules: the rule updating P1 (Algorithm 1: vdr)
    pickup_rule: Callable        # the rule updating P_obj-k (Algorithm 2: vdr)
    assign: Callable             # type assignment on leaving (Sec. IV-B: proportional)
    leave: RuleParams            # (K,) P1's p_min, p_max, delta
    pickup: RuleParams           # (K, 2) P_obj-k's p_min, p_max, delta
    search_steps: np.ndarray     # (K,) int32 length of a search (Table III / VII)
    step_len: np.ndarray         # (K,) metres moved per step (robot.speed * timing.dt)
    noise: np.ndarray            # (K,) heading noise, radians (Sec. II-A-1)
    r_nest2: np.ndarray          # (K,) squared reach of the nest boundary (Sec. II-A-4)
    nest2: np.ndarray            # (K,) squared nest radius: inside it a robot has arrived
    radius: float                # robot radius (positions are clamped this far inside the wall)
    r_robot: float               # reach of a robot contact: 2 radius + clearance
    r_object: float              # reach of an object contact: radius + object radius + clearance
    wall_margin: float           # reach of the wall: radius + clearance
    place_dist: float            # respawn: minimum distance between object centres
    clear_rate: np.ndarray       # (K,) steps per metre of approach, shrunk by 1e-9 so rounding never overstates it
    clear_offset: np.ndarray     # (K,) steps to cover the object reach, plus one for safety (module docstring)
    respawn: bool = True         # supply=respawn (Sec. III-A); False: supply=rate, objects by ``appear``
    cap: tuple = ()              # supply=rate: most objects per type on the floor (swarm.objects)
    nest: NestParams = None      # the nest's energy (docs/model.md sec. 6)
    threshold: ThresholdParams = None   # algorithm=threshold; None: robots leave with P1
    changes: bool = False        # swarm.schedule: robots fail and join (docs/model.md sec. 7)


@dataclass
class World:
    """What the phases act on besides the swarm: objects, their index, placement, logs."""

    arena: Arena                 # geometry per robot row (``half``, ``nest_radius`` (K,) if mixed)
    objects: Objects             # (B, M) objects, updated in place
    index: neighbours.ObjectContacts   # contact index of the floor objects
    robots: Callable             # robot contacts (``neighbours.robot_search``)
    pools: list                  # per trial: placement candidates (``trial._FloorPools``)
    log: "object"                # ``trial.Log``: events and object events
    delivered: np.ndarray        # (B, 2) int64 deliveries per trial and type
    trial: np.ndarray            # (K,) trial of each robot row
    kind_flat: np.ndarray        # (B*M,) type of each object row
    spent: np.ndarray = None     # (B,) energy the robots of each trial have used (docs/model.md sec. 6)
    present: np.ndarray = None   # (B,) int64 robots of each trial part of the swarm (docs/model.md sec. 7)


class Contacts(NamedTuple):
    """What a robot touches at the start of a step (``sense``)."""

    other: np.ndarray            # (K,) flat row of the robot in contact, -1 none
    q: np.ndarray                # rows queried for objects (others are proven clear)
    any_q: np.ndarray            # (Q,) nearest floor object in reach of each queried row, -1
    hit_q: np.ndarray            # (Q,) the same disregarding the object the robot ignores


class Bumps(NamedTuple):
    """Searching robots that bounce off an object this step (``pick_up``), ascending."""

    rows: np.ndarray             # robot rows
    obj: np.ndarray              # flat object row (b*M + j) each bounces off


def _unit(vx, vy):
    """Vectors scaled to unit length (zero vectors stay zero)."""
    n = np.sqrt(vx * vx + vy * vy)
    n[n == 0] = 1.0
    return vx / n, vy / n


# ---------------------------------------------------------------------------------------------
# Leave, sense, pick up


def leave(par: Params, st: Swarm, world: World, t: int, u_leave, u_type):
    """Sec. II, IV-A: a resting robot leaves the nest with probability P1 per control step;
    under algorithm=threshold (docs/model.md sec. 6), when its leave policy responds (``respond``).

    Modified algorithm (Sec. IV-B): it is assigned an object type (``par.assign``).
    Returns:
        rows of the robots that left, ascending.
    """
    if par.threshold is None:
        li = ((st.phase == RESTING) & (u_leave < st.p1)).nonzero()[0]
    else:
        li = respond(par, st, world, t, u_leave)
    if li.size == 0:
        return li
    st.phase[li] = SEARCHING
    st.timer[li] = par.search_steps[li]
    st.trips[li] += 1
    # A resting robot is not queried for objects (see ``arrive``); now it is, at once.
    st.clear_until[li] = -np.inf
    if par.modified:
        st.assigned[li] = par.assign(st.pobj.take(li, axis=0), u_type[li])
    return li


def nest_energy(par: Params, world: World) -> np.ndarray:
    """docs/model.md sec. 6: (B,) E = E0 + energy per item x deliveries - energy used."""
    return par.nest.energy_initial + par.nest.per_item * world.delivered.sum(axis=1) - world.spent


def respond(par: Params, st: Swarm, world: World, t: int, u_leave):
    """docs/model.md sec. 6: the resting robots whose leave policy (``par.threshold.policy``)
    responds to their nest at the start of step ``t``; each sees its own state (``policies.Robot``)
    and its trial's (``policies.Nest``), and its leave uniform.

    Returns:
        rows of the robots that leave, ascending.
    """
    ri = (st.phase == RESTING).nonzero()[0]
    if ri.size == 0:
        return ri
    th = par.threshold
    b = world.trial[ri]
    energy = nest_energy(par, world)[b]
    robot = policies.Robot(threshold=st.threshold[ri], capability=st.capability[ri], trips=st.trips[ri],
                           successes=st.successes[ri], failures=st.failures[ri])
    nest = policies.Nest(energy=energy, stimulus=policies.stimulus(energy, th.reference[ri]),
                         robots_out=st.robots_out()[b], delivered=world.delivered.sum(axis=1)[b],
                         n_robots=world.present[b], time=(t - 1) * th.dt[ri])
    go = np.asarray(th.policy(robot, nest, u_leave[ri], th.steepness[ri]))
    if go.shape != ri.shape or go.dtype != bool:
        raise TypeError(f"the leave policy {getattr(th.policy, '__name__', th.policy)!r} returned {go.dtype} of shape "
                        f"{go.shape}; it must return one bool per resting robot, shape {ri.shape}")
    return ri[go]


def sense(par: Params, st: Swarm, world: World, step: int, active, left) -> Contacts:
    """Contacts at the current positions (docs/model.md sec. 2, phase 2).

    The nearest other active robot in reach, and for the robots whose object clearance ran
    out, the nearest floor object in reach. Sec. II-A-3: the object a robot failed on is
    disregarded until it is out of reach (``st.ignore`` is cleared once it is).
    """
    other = world.robots(st.xy, active, step, left, st.robot_clear_until)
    q = (st.clear_until < step).nonzero()[0]
    any_q, hit_q, still, d2min = world.index.query_xy(st.xy.take(q, axis=1), world.trial[q], st.ignore[q])
    # Steps the robot cannot reach an object in, less one for safety (module docstring).
    free = np.floor(np.sqrt(d2min) * par.clear_rate[q] - par.clear_offset[q])
    free += step
    st.clear_until[q] = free
    if np.count_nonzero(st.ignore >= 0):
        keep = q[still]
        ignore = np.full_like(st.ignore, -1)
        ignore[keep] = st.ignore[keep]
        st.ignore = ignore
    return Contacts(other, q, any_q, hit_q)


def pick_up(par: Params, st: Swarm, world: World, step: int, seen: Contacts, u_pick):
    """Sec. II-A-3: a searching robot touching an object attempts a pick-up, success with its
    capability for the object's type (modified, Sec. IV-B: only objects of its assigned type;
    others are obstacles). Two robots grabbing one object in one step: the lower row gets it,
    the other attempt has no effect and no event (docs/model.md).

    Returns:
        (Bumps of the robots that bounce off an object, the attempts' events as (kind (E,),
        rows, object type, local object) or None when there was no attempt).
    """
    sel = (seen.hit_q >= 0) & (st.phase[seen.q] == SEARCHING)
    t = seen.q[sel]
    none = Bumps(t, t)
    if t.size == 0:
        return none, None
    j = seen.hit_q[sel]
    M = world.objects.on_floor.shape[1]
    g = world.trial[t] * M + j
    kind = world.kind_flat[g]
    attempt = (kind == st.assigned[t]) if par.modified else np.ones(t.size, bool)
    grab = attempt & (u_pick[t] < st.capability.reshape(-1)[2 * t + kind - 1])
    picked = grab
    gi = grab.nonzero()[0]
    if gi.size > 1:
        _, first = np.unique(g[gi], return_index=True)
        if first.size < gi.size:
            picked = np.zeros_like(grab)
            picked[gi[first]] = True
    failed = attempt & ~grab
    bump = failed | ~attempt
    if not np.count_nonzero(attempt):
        return Bumps(t[bump], g[bump]), None
    pk = picked.nonzero()[0]
    if pk.size:
        tp, gp = t[pk], g[pk]
        world.objects.on_floor.reshape(-1)[gp] = False
        world.index.picked(world.trial[tp], j[pk])
        world.log.objects(gp, step, world.objects.pos.reshape(-1, 2).take(gp, axis=0), PICKED)
        st.phase[tp] = RETURNING
        st.carrying[tp] = kind[pk]
        st.carried[tp] = j[pk]
    if np.count_nonzero(failed):
        st.ignore[t[failed]] = j[failed]
    done = picked | failed
    td = t[done]
    if par.per_attempt:
        update_pobj(par, st, td, kind[done], picked[done])
    events = (np.where(picked[done], PICKUP_SUCCESS, PICKUP_FAILURE), td, kind[done], j[done])
    return Bumps(t[bump], g[bump]), events


def update_pobj(par: Params, st: Swarm, rows, kind, success):
    """Sec. IV-B, Algorithm 2: the pick-up rule on P_obj-k of the event's type only; the other
    type's value and streaks are left as they were.

    Args:
        rows: (E,) robot rows; kind: (E,) type 1 or 2; success: (E,) bool or one bool.
    """
    slot = 2 * rows + kind.astype(np.int64) - 1
    ok = np.broadcast_to(success, slot.shape)
    lo, hi, d = (v.reshape(-1).take(slot) for v in par.pickup)
    p, ns, nf = par.pickup_rule(st.pobj.take(slot), st.n_succ_obj.take(slot), st.n_fail_obj.take(slot), ok, lo, hi, d)
    st.pobj.put(slot, p)
    st.n_succ_obj.put(slot, ns)
    st.n_fail_obj.put(slot, nf)


def update_p1(par: Params, st: Swarm, rows, success: bool):
    """Sec. IV-A, Algorithm 1: the leave rule on P1 after a trip's outcome."""
    ok = np.full(rows.size, success)
    lo, hi, d = (v[rows] for v in par.leave)
    st.p1[rows], st.n_succ[rows], st.n_fail[rows] = par.leave_rule(st.p1[rows], st.n_succ[rows], st.n_fail[rows], ok, lo, hi, d)


# ---------------------------------------------------------------------------------------------
# Motion


class Where(NamedTuple):
    """Each robot relative to the nest and the wall at the start of the motion."""

    r2: np.ndarray               # (K,) squared distance to the origin (the nest's centre)
    radial: np.ndarray           # (2, K) unit vector from the origin (zero vector at it)
    gap: np.ndarray              # (K,) distance to the wall


def where(world: World, st: Swarm) -> Where:
    """``Where`` of every robot at the current positions."""
    r2 = st.x * st.x
    r2 += st.y * st.y
    n = np.sqrt(r2)
    n[n == 0] = 1.0
    return Where(r2, st.xy / n, world.arena.wall_gap_rows(st.xy))


class Scene(NamedTuple):
    """What a searching robot near something sees: the inputs of the bounce rules."""

    par: Params
    st: Swarm
    world: World
    seen: Contacts
    bumps: Bumps
    at: Where
    cand: np.ndarray             # searching rows near something, ascending
    hx: np.ndarray               # (C,) their heading
    hy: np.ndarray


# Sec. II-A-2..5: each rule returns, for the candidates ``sc.cand``, the positions ``sel`` in
# ``sc.cand`` where it applies and, for those, the direction pointing away from its obstacle.


def bounce_wall(sc: Scene):
    """Sec. II-A-5: heading into a wall within reach -> away from it (the inward normal; in a
    corner with both walls ahead, away from both)."""
    c = sc.cand
    sel = (sc.at.gap[c] < sc.par.wall_margin).nonzero()[0]
    if sel.size == 0:
        return sel, None, None
    r = c[sel]
    into, wx, wy = sc.world.arena.walls_ahead(sc.st.x[r], sc.st.y[r], sc.hx[sel], sc.hy[sel], sc.par.wall_margin, r)
    return sel[into], -wx[into], -wy[into]


def bounce_object(sc: Scene):
    """Sec. II-A-3: an object just failed on, or not of the assigned type -> away from it."""
    r = sc.bumps.rows
    if r.size == 0:
        return r, None, None
    sel = np.searchsorted(sc.cand, r)                   # every bumped robot is a candidate
    return sel, *_unit(sc.st.x[r] - sc.world.index.x[sc.bumps.obj], sc.st.y[r] - sc.world.index.y[sc.bumps.obj])


def bounce_robot(sc: Scene):
    """Sec. II-A-2: touching another robot -> away from it."""
    o = sc.seen.other[sc.cand]
    sel = (o >= 0).nonzero()[0]
    if sel.size == 0:
        return sel, None, None
    r, o = sc.cand[sel], o[sel]
    return sel, *_unit(sc.st.x[r] - sc.st.x[o], sc.st.y[r] - sc.st.y[o])


def bounce_nest(sc: Scene):
    """Sec. II-A-4: not carrying, at the nest boundary heading inwards -> away from the centre."""
    c = sc.cand
    rx, ry = sc.at.radial[0, c], sc.at.radial[1, c]
    sel = ((sc.at.r2[c] < sc.par.r_nest2[c]) & (sc.hx * rx + sc.hy * ry < 0)).nonzero()[0]
    return sel, rx[sel], ry[sel]


# The searching-motion contact rules, highest priority first: the first rule that applies to a
# robot decides what it bounces away from (docs/model.md sec. 2, phase 4). The wall overrides
# the others while the robot heads into it; an object comes before a robot, a robot before the
# nest boundary. To change the bounce rule, change this list or one of its entries.
BOUNCE_PRIORITY = (bounce_wall, bounce_object, bounce_robot, bounce_nest)


def move_searching(par: Params, st: Swarm, world: World, seen: Contacts, bumps: Bumps, at: Where, u_noise_cs, u_bounce):
    """Sec. II-A: the heading of every searching robot for this step.

    No contact: forward, the heading turned by the noise angle (II-A-1). In contact: a bounce,
    a uniform heading on the half-circle pointing away from the obstacle of the first rule of
    ``BOUNCE_PRIORITY`` that applies (the paper's "until not too close" runs across steps).

    Args:
        u_noise_cs: (cos, sin) of each row's noise angle; u_bounce: (K,) uniforms of the bounce.
    Returns:
        (2, K) new headings (rows not searching: their heading unchanged).
    """
    hx, hy = st.h[0], st.h[1]
    c, s = u_noise_cs
    searching = st.phase == SEARCHING
    turned = st.h * c
    turned[0] -= hy * s
    turned[1] += hx * s
    nh = np.where(searching, turned, st.h)
    near = at.r2 < par.r_nest2
    near |= at.gap < par.wall_margin
    near |= seen.other >= 0
    if bumps.rows.size:
        near[bumps.rows] = True
    cand = (searching & near).nonzero()[0]
    if cand.size == 0:
        return nh
    sc = Scene(par, st, world, seen, bumps, at, cand, hx[cand], hy[cand])
    taken = np.zeros(cand.size, bool)
    ax, ay = np.empty(cand.size), np.empty(cand.size)
    for rule in BOUNCE_PRIORITY:
        sel, rx, ry = rule(sc)
        if sel.size:
            free = ~taken[sel]
            sel = sel[free]
            ax[sel], ay[sel] = rx[free], ry[free]
            taken[sel] = True
    bi = taken.nonzero()[0]
    if bi.size:
        rows = cand[bi]
        a = 2 * np.pi * u_bounce[rows]
        ux, uy = np.cos(a), np.sin(a)
        flip = ux * ax[bi] + uy * ay[bi] < 0
        nh[0, rows] = np.where(flip, -ux, ux)
        nh[1, rows] = np.where(flip, -uy, uy)
    return nh


def move_returning(par: Params, st: Swarm, world: World, seen: Contacts, at: Where, returning, nh):
    """Sec. II-B: the heading of every returning robot, written into ``nh`` (2, K).

    Home to the origin (II-B-1); off a robot, the opposed direction (II-B-2); along an
    object's edge, on the side nearer the nest (II-B-3); the nest boundary is free (II-B-4).
    ``returning``: rows returning before this step's pick-ups (a robot that just picked up
    heads home without avoiding anything this step).
    """
    x, y = st.x, st.y
    nh = np.where(st.phase == RETURNING, -at.radial, nh)
    contact = returning & (seen.other >= 0)
    oq = seen.q[seen.any_q >= 0]
    if oq.size:
        contact[oq] |= returning[oq]
    ri = contact.nonzero()[0]
    if ri.size == 0:
        return nh
    o = seen.other[ri]
    sel = (o >= 0).nonzero()[0]
    if sel.size:
        r = ri[sel]
        nh[0, r], nh[1, r] = _unit(x[r] - x[o[sel]], y[r] - y[o[sel]])
    r = ri[o < 0]
    if r.size:
        # Contact with an object only (a robot contact takes precedence).
        M = world.objects.on_floor.shape[1]
        g = world.trial[r] * M + seen.any_q[seen.q.searchsorted(r)]
        ax, ay = _unit(x[r] - world.index.x[g], y[r] - world.index.y[g])
        tx, ty = -ay, ax
        flip = tx * -at.radial[0, r] + ty * -at.radial[1, r] < 0
        nh[0, r] = np.where(flip, -tx, tx)
        nh[1, r] = np.where(flip, -ty, ty)
    return nh


def advance(par: Params, st: Swarm, world: World, nh, active):
    """Every active robot turns to ``nh`` and moves one step length; positions are clamped
    inside the wall as a safety net (docs/model.md sec. 2, phase 5)."""
    st.h = nh
    moved = nh * par.step_len
    moved += st.xy
    st.xy = world.arena.clamp_rows(np.where(active, moved, st.xy), par.radius)


# ---------------------------------------------------------------------------------------------
# Time out, arrive, respawn


def timeout(par: Params, st: Swarm, searching):
    """Sec. II, Table III: the search timer runs out -> trip failure, return home.

    Args:
        searching: (K,) bool, the robots searching during this step's motion.
    Returns:
        rows that timed out, ascending.
    """
    st.timer -= searching
    ti = (searching & (st.timer <= 0)).nonzero()[0]
    if ti.size == 0:
        return ti
    st.phase[ti] = RETURNING
    st.ignore[ti] = -1
    st.failures[ti] += 1
    update_p1(par, st, ti, False)             # Algorithm 1: failure
    if par.modified and not par.per_attempt:
        update_pobj(par, st, ti, st.assigned[ti], False)
    return ti


def arrive(par: Params, st: Swarm):
    """Sec. II-B: entering the nest ends the trip; a carried object is delivered (success).

    Returns:
        (rows that arrived, the type and local object each delivered (0 and -1: none)).
    """
    r2 = st.x * st.x
    r2 += st.y * st.y
    ai = ((st.phase == RETURNING) & (r2 < par.nest2)).nonzero()[0]
    if ai.size == 0:
        return ai, ai, ai
    ctype, cobj = st.carrying[ai], st.carried[ai]
    deliver = ctype > 0
    di = ai[deliver]
    st.phase[ai] = RESTING
    # A resting robot is queried for objects only while it disregards one (``sense``).
    st.clear_until[ai] = np.where(st.ignore[ai] >= 0, st.clear_until[ai], np.inf)
    if di.size:
        st.successes[di] += 1
        update_p1(par, st, di, True)          # Algorithm 1: success
        if par.modified and not par.per_attempt:
            update_pobj(par, st, di, ctype[deliver], True)
    st.carrying[ai] = 0
    st.carried[ai] = -1
    st.assigned[ai] = 0
    return ai, np.where(deliver, ctype, np.int8(0)), np.where(deliver, cobj, -1)


def _first_free(par: Params, world: World, pools, b):
    """(found, k): whether pool r of trial b[r] has a free candidate, and the first one.

    The first candidates are nearly always free: test ``neighbours.FIRST_CANDIDATES`` of them,
    and the whole pool only for the rows where none of those is (the same first free candidate).
    """
    K = min(neighbours.FIRST_CANDIDATES, pools.shape[1])
    free = ~world.index.occupied(pools[:, :K, 0], pools[:, :K, 1], b, par.place_dist)
    found = free.any(axis=1)
    k = free.argmax(axis=1)
    if K < pools.shape[1] and np.count_nonzero(found) < found.size:
        rest = (~found).nonzero()[0]
        free = ~world.index.occupied(pools[rest, :, 0], pools[rest, :, 1], b[rest], par.place_dist)
        found[rest], k[rest] = free.any(axis=1), free.argmax(axis=1)
    return found, k


def _place(par: Params, world: World, b):
    """(R, 2) the first free candidate of the next pools of trials ``b`` (one each)."""
    if b.size == 1:
        # Nearly always the first candidate is free: test it alone before the pool.
        pool = world.pools[b[0]].next()
        if not world.index.occupied_at(pool[0, 0], pool[0, 1], int(b[0]), par.place_dist):
            return pool[:1].copy()
        found, k = _first_free(par, world, pool[None], b)
        if found[0]:
            return pool[int(k[0]):int(k[0]) + 1].copy()
    px, py = np.empty(b.size), np.empty(b.size)
    todo = np.arange(b.size)
    while todo.size:
        pools = np.stack([world.pools[t].next() for t in b[todo].tolist()])     # (R, POOL, 2)
        found, k = _first_free(par, world, pools, b[todo])
        done = found.nonzero()[0]
        px[todo[done]] = pools[done, k[done], 0]
        py[todo[done]] = pools[done, k[done], 1]
        todo = todo[~found]
    return np.stack([px, py], axis=1)


def deliver(par: Params, st: Swarm, world: World, step: int, bs, js):
    """Sec. III-A: the deliveries are counted; under the paper's supply the object reappears at
    once (``respawn``); under ``supply=rate`` it leaves the arena (its slot is free again for a
    new object of ``appear``).

    Args:
        bs: (D,) ascending trial of each delivery; js: (D,) local object delivered.
    """
    np.add.at(world.delivered, (bs, world.objects.kind[js] - 1), 1)
    if par.respawn:
        respawn(par, st, world, step, bs, js)


def respawn(par: Params, st: Swarm, world: World, step: int, bs, js):
    """Sec. III-A: a delivered object reappears at a random free place, same type."""
    _put(par, st, world, step, bs, js)


def appear(par: Params, st: Swarm, world: World, step: int, counts):
    """Beyond the paper (docs/model.md sec. 1, ``supply=rate``): new objects at random free places.

    ``counts`` (B, 2) are the step's Poisson draws of appearances per trial and type. While fewer
    than ``swarm.objects`` of a type lie on the floor, that many appear, at most as many as the
    floor lacks (the process is blocked at the cap). A type has ``swarm.objects`` + N object
    slots, so one that is neither on the floor nor carried is always there for a new object: it
    takes the lowest such slot, type 1 before type 2.
    """
    bk = counts.nonzero()
    if bk[0].size == 0:
        return
    objs = world.objects
    N = st.n_robots
    bs, js = [], []
    for b, k in zip(*(v.tolist() for v in bk)):
        of_type = objs.kind == k + 1
        room = par.cap[k] - np.count_nonzero(objs.on_floor[b] & of_type)
        n = min(int(counts[b, k]), room)
        if n <= 0:
            continue
        rows = slice(b * N, (b + 1) * N)
        held = np.zeros(of_type.size, bool)
        held[st.carried[rows][st.carrying[rows] > 0]] = True
        free = (of_type & ~objs.on_floor[b] & ~held).nonzero()[0]
        bs.append(np.full(n, b, np.int64))
        js.append(free[:n].astype(np.int64))
    if bs:
        _put(par, st, world, step, np.concatenate(bs), np.concatenate(js))


def _put(par: Params, st: Swarm, world: World, step: int, bs, js):
    """Objects ``js`` of trials ``bs`` onto the floor at random free places, logged as placed.

    Objects are placed in order within a trial (each sees the ones before it) and in parallel
    across trials: round r places the r-th object of every trial that has one.

    Args:
        bs: (D,) ascending trial of each object; js: (D,) local object.
    """
    objs = world.objects
    M, N = objs.on_floor.shape[1], st.n_robots
    rank = np.arange(bs.size) - np.searchsorted(bs, bs)
    near = []
    for r in range(int(rank.max()) + 1):
        b, j = bs[rank == r], js[rank == r]
        xy = _place(par, world, b)
        px, py = xy[:, 0].copy(), xy[:, 1].copy()
        objs.pos[b, j] = xy
        objs.on_floor[b, j] = True
        world.index.placed(b, j, px, py)
        world.log.objects(b * M + j, step, xy, PLACED)
        # A robot of the trial that was clear of objects may now be near the new one (a
        # resting robot, clear_until = inf, is not queried: see ``arrive``).
        rows = (b[:, None] * N + np.arange(N)).ravel()
        reach = par.r_object + (st.clear_until[rows] - step + 1) * par.step_len[rows]
        dx, dy = st.x[rows] - np.repeat(px, N), st.y[rows] - np.repeat(py, N)
        dx *= dx
        dy *= dy
        dx += dy
        near.append(rows[(dx < reach * reach) & (reach < np.inf)])
    near = np.concatenate(near)
    if near.size:
        st.clear_until[near] = np.minimum(st.clear_until[near], step)


def nest(par: Params, st: Swarm, world: World) -> None:
    """Beyond the paper (docs/model.md sec. 6): the energy the robots of each nest used in this
    step, with the phases after its leaves and arrivals (``cost_resting`` per resting robot,
    ``cost_out`` per robot out, per second) and, under algorithm=threshold with learning, every
    threshold (Theraulaz et al. 1998: ``policies.learn``)."""
    out = st.robots_out()
    # Robots not part of the swarm (docs/model.md sec. 7) cost nothing: present - out rest.
    world.spent += par.nest.dt_resting * (world.present - out) + par.nest.dt_out * out
    th = par.threshold
    if th is not None and th.learn:
        learnt = policies.learn(st.threshold, st.phase > RESTING, th.dt, th.xi, th.phi, th.lo, th.hi)
        if par.changes:
            learnt = np.where(st.phase == INACTIVE, st.threshold, learnt)
        st.threshold = learnt


# ---------------------------------------------------------------------------------------------
# The step


def step(par: Params, st: Swarm, world: World, t: int, u) -> None:
    """One control step of every trial: the phases in the paper's order (docs/model.md sec. 2).

    Args:
        t: the step number (1, 2, ...); u: the step's draws (``trial.Draws``).
    """
    log = world.log
    left = leave(par, st, world, t, u.leave, u.type)                    # Sec. II, IV-A/B; sec. 6
    if left.size:
        log.events(LEAVE, t, left, st.assigned[left], -1, st)
    returning = st.phase == RETURNING
    active = st.phase > RESTING
    seen = sense(par, st, world, t, active, left)                       # Sec. II-A, II-B
    bumps, events = pick_up(par, st, world, t, seen, u.pick)            # Sec. II-A-3, IV-B
    if events is not None:
        log.events(events[0], t, *events[1:], st)
    searching = st.phase == SEARCHING
    at = where(world, st)
    nh = move_searching(par, st, world, seen, bumps, at, u.noise, u.bounce)   # Sec. II-A
    nh = move_returning(par, st, world, seen, at, returning, nh)             # Sec. II-B
    advance(par, st, world, nh, active)
    ti = timeout(par, st, searching)                                    # Sec. II, Table III
    if ti.size:
        log.events(TIMEOUT, t, ti, st.assigned[ti], -1, st)
    ai, atype, aobj = arrive(par, st)                                   # Sec. II-B, III-B
    if ai.size:
        log.events(ARRIVE, t, ai, atype, aobj, st)
        d = atype > 0
        if np.count_nonzero(d):
            deliver(par, st, world, t, world.trial[ai[d]], aobj[d].astype(np.int64))   # Sec. III-A
    if u.supply is not None:
        appear(par, st, world, t, u.supply)                             # supply=rate (docs/model.md)
    nest(par, st, world)                                                # docs/model.md sec. 6
    if u.change is not None:
        change(par, st, world, t, u.change)                             # schedules (docs/model.md sec. 7)


# ---------------------------------------------------------------------------------------------
# Change (beyond the paper: docs/model.md sec. 7)


class Change(NamedTuple):
    """What the schedules change at the end of one step (``trial.changes``), flat rows ascending."""

    fail: np.ndarray             # rows that leave the swarm (swarm.schedule)
    join: np.ndarray             # rows that join it, never active before
    p1_rows: np.ndarray          # rows whose P1 the leave schedule sets
    p1: np.ndarray               # their new P1


def change(par: Params, st: Swarm, world: World, t: int, ch: Change) -> None:
    """docs/model.md sec. 7, at the end of step ``t``: robots fail where they are (the object one
    carries goes back to the supply: under respawn it reappears at once at a random free place,
    not counted as delivered; under supply=rate its slot is free again), robots join resting in
    the nest with the state they started with, and the leave schedule sets P1."""
    f = ch.fail
    if f.size:
        world.log.events(FAIL, t, f, st.carrying[f], np.where(st.carrying[f] > 0, st.carried[f], -1), st)
        lost = f[st.carrying[f] > 0]
        objs = st.carried[lost].astype(np.int64)
        st.phase[f] = INACTIVE
        st.carrying[f], st.carried[f], st.assigned[f], st.ignore[f], st.timer[f] = 0, -1, 0, -1, 0
        st.clear_until[f] = np.inf          # never queried again (``sense``)
        np.subtract.at(world.present, world.trial[f], 1)
        if lost.size and par.respawn:
            _put(par, st, world, t, world.trial[lost], objs)
    j = ch.join
    if j.size:
        st.phase[j] = RESTING
        np.add.at(world.present, world.trial[j], 1)
        world.log.events(JOIN, t, j, np.zeros(j.size, np.int8), -1, st)
    if ch.p1_rows.size:
        st.p1[ch.p1_rows] = ch.p1
