"""A straightforward per-robot Python implementation of forage's model, for the benchmark.

Not used by the package. One trial at a time, robots as Python lists, one loop over the robots
per phase: the way the model reads in docs/model.md (leave, sense, pick up, move, time out,
arrive), then the nest's energy (docs/model.md sec. 6). Objects sit in a dict of grid cells so
that sensing them is not quadratic; robots are checked all against all. The trial draws the same
random numbers as ``forage.trial`` (same streams, same order: five uniforms per robot per step,
respawn pools of ``POOL`` candidates, under ``algorithm=threshold`` the thresholds from the fifth
stream), and the trigonometric functions are numpy's on the step's arrays, so its records equal
``forage.trial.run``'s exactly (tests/test_batch.py checks this); only the speed differs.
The response thresholds (``step``, ``sigmoid``, learning) are written out here on scalars, not
taken from ``forage.policies``: only the shipped policies have a reference.

The rate supply (docs/model.md sec. 1) and the schedules (sec. 7) are written out too: the rate of
each step read from ``supply.schedule`` (Poisson counts from the fourth stream, drawn for the run
at the start), robots that fail (chosen with ``rng.choice`` from the sixth stream among the active
ones, ascending) and join (the lowest never-active ones) at the end of a step, and P1 set by
``algorithm.leave.schedule``.
"""
from __future__ import annotations

import math

import numpy as np

from forage.arena import Arena
from forage.config import change_step
from forage.model import Model
from forage.state import INACTIVE, RESTING, RETURNING, SEARCHING
from forage.trial import (ARRIVE, FAIL, JOIN, LEAVE, PICKED, PICKUP_FAILURE, PICKUP_SUCCESS, PLACED, POOL,
                          TIMEOUT, TrialRecord)


def _vdr(p, ns, nf, success, p_min, p_max, delta):
    """Algorithm 1 on scalars: returns (p, n_succ, n_fail)."""
    if success:
        ns, nf = ns + 1, 0
        return min(p_max, p + ns * delta), ns, nf
    nf, ns = nf + 1, 0
    return max(p_min, p - nf * delta), ns, nf


def _constant(p, ns, nf, success, p_min, p_max, delta):
    """The constant-delta baseline on scalars (docs/model.md sec. 3.4)."""
    if success:
        return min(p_max, p + delta), ns + 1, 0
    return max(p_min, p - delta), 0, nf + 1


def _fixed(p, ns, nf, success, p_min, p_max, delta):
    """No learning (docs/model.md sec. 3.4)."""
    return (p, ns + 1, 0) if success else (p, 0, nf + 1)


RULES = {"vdr": _vdr, "constant": _constant, "fixed": _fixed}


def _response_probability(s, theta, n):
    """s^n / (s^n + theta^n) on scalars, as 1 / (1 + (theta / s)^n): 0 without stimulus, 1 for
    a zero threshold under stimulus (docs/model.md sec. 6)."""
    if not s > 0:
        return 0.0
    if not theta > 0:
        return 1.0
    try:
        return 1.0 / (1.0 + (theta / s) ** n)
    except OverflowError:          # (theta / s)^n beyond the largest float: 1 / (1 + inf)
        return 0.0


def _leaves(response, s, theta, n, u):
    """A resting robot's leave decision under algorithm=threshold, stimulus ``s``."""
    if response == "step":
        return s > theta           # Krieger & Billeter 2000: at the threshold it stays
    return u < _response_probability(s, theta, n)    # Theraulaz et al. 1998


def _unit(x, y):
    n = math.sqrt(x * x + y * y)
    n = n if n > 0 else 1.0
    return x / n, y / n


class _Floor:
    """Objects on the floor of one trial, hashed by grid cell."""

    def __init__(self, cell: float):
        self.cell = cell
        self.cells: dict = {}
        self.where: dict = {}

    def _key(self, x, y):
        return int(x // self.cell), int(y // self.cell)

    def add(self, j, x, y):
        k = self._key(x, y)
        self.cells.setdefault(k, []).append(j)
        self.where[j] = k

    def remove(self, j):
        self.cells[self.where.pop(j)].remove(j)

    def near(self, x, y):
        cx, cy = self._key(x, y)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                yield from self.cells.get((cx + dx, cy + dy), ())


def run_trial(model: Model, seed: int) -> TrialRecord:
    """One trial of ``model`` with ``seed``; the same record as ``forage.trial.run(model, [seed])``."""
    cfg = model.cfg
    rb, sw, lv = cfg.robot, cfg.swarm, cfg.algorithm.leave
    arena = Arena.from_config(cfg.arena)
    init_ss, step_ss, respawn_ss, supply_ss, policy_ss, change_ss = np.random.SeedSequence(int(seed)).spawn(6)
    g_init = np.random.Generator(np.random.PCG64(init_ss))
    g_step = np.random.Generator(np.random.PCG64(step_ss))
    g_respawn = np.random.Generator(np.random.PCG64(respawn_ss))
    g_change = np.random.Generator(np.random.PCG64(change_ss))
    N = model.n_robots
    dt = cfg.timing.dt
    rate_supply = cfg.supply.name == "rate"
    # supply=rate: swarm.objects + N slots per type, supply.initial of them on the floor at the start.
    slots = [n + N for n in model.n_objects] if rate_supply else list(model.n_objects)
    kind = [1] * slots[0] + [2] * slots[1]
    M = len(kind)
    if rate_supply:
        sched = cfg.supply.schedule if cfg.supply.schedule is not None else [[0.0, cfg.supply.rate]]
        per_type = lambda r: list(r) if isinstance(r, (list, tuple)) else [r, r]
        lam = []
        for step in range(1, model.n_steps + 1):    # the entry made at the end of step k holds from k + 1
            r = [per_type(v) for t, v in sched if change_step(t, dt) <= step - 1][-1]
            lam.append([float(r[0]) * dt, float(r[1]) * dt])
        appearances = np.random.Generator(np.random.PCG64(supply_ss)).poisson(np.array(lam), size=(model.n_steps, 2)).tolist()
        first = [list(range(model.supply_initial[0])), list(range(slots[0], slots[0] + model.supply_initial[1]))]
        initial = first[0] + first[1]
    else:
        initial = list(range(M))
    # swarm.schedule: robots n0.. of the pool wait, inactive; changes at the end of their steps.
    group = {change_step(t, dt): n for t, n in (cfg.swarm.schedule or [])[1:]}
    n_start = cfg.swarm.schedule[0][1] if cfg.swarm.schedule is not None else N
    p1_at = {change_step(t, dt): p for t, p in (lv.schedule or [])[1:]}
    joined, failed = [math.nan] * N, [math.nan] * N
    modified, per_attempt = model.modified, model.pickup_per_attempt
    pmin_o, pmax_o, delta_o = model.pobj_min, model.pobj_max, model.pobj_delta
    # Only the shipped rules: a user's rule has no reference here.
    leave_rule, pickup_rule = RULES[model.leave_rule], RULES[model.pickup_rule or "vdr"]
    ne = cfg.nest
    dt_resting, dt_out = cfg.timing.dt * ne.cost_resting, cfg.timing.dt * ne.cost_out
    threshold = model.threshold
    if threshold:
        th = cfg.algorithm.threshold
        if th.response not in ("step", "sigmoid"):
            raise ValueError(f"no reference for the leave policy {th.response!r}")
        th_lo, th_hi = th.bounds if th.bounds is not None else th.range
        th_dt = cfg.timing.dt

    # Sec. III-B: robots resting in the nest, capabilities per type, objects on the floor.
    cap = g_init.uniform(sw.capability[0], sw.capability[1], size=(N, 2)).tolist()
    start = arena.sample_nest(g_init, N, rb.radius)
    x, y = start[:, 0].tolist(), start[:, 1].tolist()
    a = g_init.random(N) * 2 * np.pi
    hx, hy = np.cos(a).tolist(), np.sin(a).tolist()
    place_cell = 2 * sw.object_radius + rb.clearance
    margin = sw.object_radius + rb.clearance
    r_object = rb.radius + sw.object_radius + rb.clearance
    floor = _Floor(max(place_cell, r_object))
    ox, oy = [0.0] * M, [0.0] * M
    on_floor = [False] * M

    def free_spot(rng, pool):
        """The next candidate (drawing pools as needed) that overlaps no floor object."""
        while True:
            if not pool:
                pool.extend(arena.sample_floor(rng, POOL, margin).tolist())
            px, py = pool.pop(0)
            if all((px - ox[k]) ** 2 + (py - oy[k]) ** 2 >= place_cell * place_cell
                   for k in floor.near(px, py)):
                return px, py

    pool: list = []
    for j in initial:
        ox[j], oy[j] = free_spot(g_init, pool)
        on_floor[j] = True
        floor.add(j, ox[j], oy[j])

    phase, timer = [RESTING if i < n_start else INACTIVE for i in range(N)], [0] * N
    assigned, carrying, carried, ignore = [0] * N, [0] * N, [-1] * N, [-1] * N
    p_start = lv.schedule[0][1] if lv.schedule is not None else lv.p_initial
    p1, ns1, nf1 = [math.nan if threshold else float(p_start)] * N, [0] * N, [0] * N
    # algorithm=threshold (docs/model.md sec. 6): no P1; each robot draws its threshold.
    theta = (np.random.Generator(np.random.PCG64(policy_ss)).uniform(*th.range, size=N).tolist()
             if threshold else [])
    theta0 = theta[:]
    pobj = [list(model.pobj_initial) if modified else [math.nan, math.nan] for _ in range(N)]
    nso, nfo = [[0, 0] for _ in range(N)], [[0, 0] for _ in range(N)]
    trips, successes, failures = [0] * N, [0] * N, [0] * N
    delivered = [0, 0]
    spent = 0.0                    # energy the robots have used (docs/model.md sec. 6)

    def energy():
        return ne.energy_initial + ne.energy_per_item * (delivered[0] + delivered[1]) - spent

    extra = ("threshold",) if threshold else ()
    events = {k: [] for k in ("robot", "step", "kind", "object_type", "object", "p1", "pobj1", "pobj2", "x", "y") + extra}
    objects = {k: [] for k in ("object", "object_type", "step", "x", "y", "kind")}
    changing = cfg.swarm.schedule is not None
    traj = {k: [] for k in ("step", "x", "y", "phase", "carrying", "p1", "pobj1", "pobj2") + extra + ("robot",)}
    nest = {k: [] for k in ("step", "energy", "robots_out", "on_floor")}

    def event(i, step, k, otype, obj):
        row = (i, step, k, otype, obj, p1[i], pobj[i][0], pobj[i][1], x[i], y[i]) + ((theta[i],) if threshold else ())
        for col, v in zip(events, row):
            events[col].append(v)

    def object_event(j, step, k):
        for col, v in zip(objects, (j, kind[j], step, ox[j], oy[j], k)):
            objects[col].append(v)

    def record(step):
        for i in range(N):
            row = ((step, x[i], y[i], phase[i], carrying[i], p1[i], pobj[i][0], pobj[i][1])
                   + ((theta[i],) if threshold else ()) + (i,))
            for col, v in zip(traj, row):
                traj[col].append(v)
        out = sum(p > RESTING for p in phase)
        for col, v in zip(nest, (step, energy(), out, sum(on_floor))):
            nest[col].append(v)

    def update_pobj(i, k, success):
        t = k - 1
        pobj[i][t], nso[i][t], nfo[i][t] = pickup_rule(pobj[i][t], nso[i][t], nfo[i][t], success,
                                               pmin_o[t], pmax_o[t], delta_o[t])

    for j in initial:
        object_event(j, 0, PLACED)
    record(0)

    L = rb.speed * cfg.timing.dt
    r_robot2 = (2 * rb.radius + rb.clearance) ** 2
    r_object2 = r_object * r_object
    r_nest = arena.nest_radius + rb.radius + rb.clearance
    wall_margin = rb.radius + rb.clearance
    lim = arena.half - rb.radius
    square = arena.shape == "square"
    for step in range(1, model.n_steps + 1):
        u = g_step.random((5, N))
        ang = (2 * u[2] - 1) * rb.heading_noise
        nc, nsn = np.cos(ang).tolist(), np.sin(ang).tolist()
        b = 2 * np.pi * u[3]
        bc, bs = np.cos(b).tolist(), np.sin(b).tolist()
        u_leave, u_type, u_pick = u[0].tolist(), u[1].tolist(), u[4].tolist()

        # Leave the nest with probability P1 (Sec. II, IV); modified: draw the type (Sec. IV-B).
        # algorithm=threshold: leave in response to the nest's deficit at the start of the step.
        s = max(0.0, ne.energy_initial - energy())
        for i in range(N):
            if phase[i] != RESTING:
                continue
            if (_leaves(th.response, s, theta[i], th.steepness, u_leave[i]) if threshold
                    else u_leave[i] < p1[i]):
                phase[i], timer[i], trips[i] = SEARCHING, model.search_steps, trips[i] + 1
                if modified and model.assign == "uniform":
                    assigned[i] = 1 if u_type[i] < 0.5 else 2
                elif modified:
                    assigned[i] = 1 if u_type[i] < pobj[i][0] / (pobj[i][0] + pobj[i][1]) else 2
                event(i, step, LEAVE, assigned[i], -1)

        # Sense: the nearest active robot and the nearest floor objects within reach.
        searching = [p == SEARCHING for p in phase]
        returning = [p == RETURNING for p in phase]
        other, any_obj, hit_obj = [-1] * N, [-1] * N, [-1] * N
        for i in range(N):
            if phase[i] > RESTING:
                best = (r_robot2, -1)
                for j in range(N):
                    if j != i and phase[j] > RESTING:
                        d2 = (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2
                        if d2 < best[0] or (d2 == best[0] and best[1] >= 0 and j < best[1]):
                            best = (d2, j)
                other[i] = best[1]
            best_any = best_hit = None
            still = False
            for j in floor.near(x[i], y[i]):
                dx, dy = x[i] - ox[j], y[i] - oy[j]
                d2 = dx * dx + dy * dy
                if d2 >= r_object2:
                    continue
                if best_any is None or (d2, j) < best_any:
                    best_any = (d2, j)
                if j == ignore[i]:
                    still = True
                elif best_hit is None or (d2, j) < best_hit:
                    best_hit = (d2, j)
            any_obj[i] = -1 if best_any is None else best_any[1]
            hit_obj[i] = -1 if best_hit is None else best_hit[1]
            if not still:
                ignore[i] = -1

        # Pick up (Sec. II-A-3): only the assigned type (modified); the lower index wins a claim.
        picked, bump = [False] * N, [False] * N
        claimed = set()
        for i in range(N):
            j = hit_obj[i]
            if not searching[i] or j < 0:
                continue
            k = kind[j]
            if modified and k != assigned[i]:
                bump[i] = True             # an object of the other type is an obstacle
                continue
            if u_pick[i] < cap[i][k - 1]:
                if j in claimed:
                    continue               # lost the claim: no effect, no event
                claimed.add(j)
                picked[i] = True
                on_floor[j] = False
                floor.remove(j)
                object_event(j, step, PICKED)
                phase[i], carrying[i], carried[i] = RETURNING, k, j
                if per_attempt:
                    update_pobj(i, k, True)
                event(i, step, PICKUP_SUCCESS, k, j)
            else:
                bump[i] = True
                ignore[i] = j
                if per_attempt:
                    update_pobj(i, k, False)
                event(i, step, PICKUP_FAILURE, k, j)

        # Move (Sec. II-A searching, Sec. II-B returning); every robot reacts to the positions
        # at the start of the step.
        x0, y0 = x[:], y[:]
        for i in range(N):
            if phase[i] <= RESTING and not picked[i]:     # in the nest, or not part of the swarm
                continue
            px, py = x0[i], y0[i]
            rx, ry = _unit(px, py)
            if searching[i] and not picked[i]:
                o = other[i]
                h_obj = bump[i]
                h_rob = not h_obj and o >= 0
                h_nest = (not h_obj and not h_rob and px * px + py * py < r_nest * r_nest
                          and hx[i] * rx + hy[i] * ry < 0)
                if square:
                    # Each wall on its own: in a corner both may be within reach and ahead.
                    sx, sy = float(np.sign(px)), float(np.sign(py))
                    wx = sx if arena.half - abs(px) < wall_margin and hx[i] * sx > 0 else 0.0
                    wy = sy if arena.half - abs(py) < wall_margin and hy[i] * sy > 0 else 0.0
                    h_wall = wx != 0 or wy != 0
                else:
                    r = float(np.hypot(px, py))
                    wx, wy = (px / r, py / r) if r > 0 else (1.0, 0.0)
                    h_wall = arena.half - r < wall_margin and hx[i] * wx + hy[i] * wy > 0
                if h_obj or h_rob or h_nest or h_wall:
                    if h_wall:
                        ax, ay = -wx, -wy
                    elif h_obj:
                        ax, ay = _unit(px - ox[hit_obj[i]], py - oy[hit_obj[i]])
                    elif h_rob:
                        ax, ay = _unit(px - x0[o], py - y0[o])
                    else:
                        ax, ay = rx, ry
                    vx, vy = bc[i], bs[i]
                    if vx * ax + vy * ay < 0:
                        vx, vy = -vx, -vy
                    hx[i], hy[i] = vx, vy
                else:
                    hx[i], hy[i] = hx[i] * nc[i] - hy[i] * nsn[i], hx[i] * nsn[i] + hy[i] * nc[i]
            elif returning[i] and other[i] >= 0:
                hx[i], hy[i] = _unit(px - x0[other[i]], py - y0[other[i]])
            elif returning[i] and any_obj[i] >= 0:
                ax, ay = _unit(px - ox[any_obj[i]], py - oy[any_obj[i]])
                tx, ty = -ay, ax
                if tx * -rx + ty * -ry < 0:
                    tx, ty = -tx, -ty
                hx[i], hy[i] = tx, ty
            else:
                hx[i], hy[i] = -rx, -ry
            nx, ny = px + L * hx[i], py + L * hy[i]
            if square:
                nx, ny = min(max(nx, -lim), lim), min(max(ny, -lim), lim)
            else:
                r = float(np.hypot(nx, ny))
                if r > lim:
                    s = lim / (r if r > 0 else 1.0)
                    nx, ny = nx * s, ny * s
            x[i], y[i] = nx, ny

        # The search timer runs out: failure, return home (Sec. II, Algorithm 1).
        for i in range(N):
            if phase[i] == SEARCHING:
                timer[i] -= 1
                if timer[i] <= 0:
                    phase[i], ignore[i], failures[i] = RETURNING, -1, failures[i] + 1
                    if not threshold:
                        p1[i], ns1[i], nf1[i] = leave_rule(p1[i], ns1[i], nf1[i], False, lv.p_min, lv.p_max, lv.delta)
                    if modified and not per_attempt:
                        update_pobj(i, assigned[i], False)
                    event(i, step, TIMEOUT, assigned[i], -1)

        # Entering the nest ends the trip; a carried object is delivered (Sec. II-B, III-A).
        respawn = []
        for i in range(N):
            if phase[i] == RETURNING and x[i] * x[i] + y[i] * y[i] < arena.nest_radius ** 2:
                k, j = carrying[i], carried[i]
                phase[i] = RESTING
                if k > 0:
                    successes[i] += 1
                    if not threshold:
                        p1[i], ns1[i], nf1[i] = leave_rule(p1[i], ns1[i], nf1[i], True, lv.p_min, lv.p_max, lv.delta)
                    if modified and not per_attempt:
                        update_pobj(i, k, True)
                    respawn.append(j)
                carrying[i], carried[i], assigned[i] = 0, -1, 0
                event(i, step, ARRIVE, k if k > 0 else 0, j if k > 0 else -1)
        def put(j):
            ox[j], oy[j] = free_spot(g_respawn, [])
            on_floor[j] = True
            floor.add(j, ox[j], oy[j])
            object_event(j, step, PLACED)

        for j in respawn:
            delivered[kind[j] - 1] += 1
            if not rate_supply:
                put(j)
        if rate_supply:
            # New objects while fewer than swarm.objects of the type lie on the floor, in the lowest
            # slots neither on the floor nor carried, type 1 before type 2.
            for t in range(2):
                of_type = [j for j in range(M) if kind[j] == t + 1]
                room = model.n_objects[t] - sum(on_floor[j] for j in of_type)
                held = {carried[i] for i in range(N) if carrying[i] > 0}
                free = [j for j in of_type if not on_floor[j] and j not in held]
                for j in free[:max(0, min(appearances[step - 1][t], room))]:
                    put(j)

        # The nest's energy (docs/model.md sec. 6): the robots in and out at the end of the step;
        # then, learning, each threshold falls while out and rises while resting.
        out = sum(p > RESTING for p in phase)
        present = sum(p != INACTIVE for p in phase)
        spent += dt_resting * (present - out) + dt_out * out
        if threshold and th.learn:
            for i in range(N):
                if phase[i] == INACTIVE:
                    continue
                change = -th.xi if phase[i] != RESTING else th.phi
                theta[i] = min(max(theta[i] + change * th_dt, th_lo), th_hi)

        # The schedules (docs/model.md sec. 7), at the end of the step: robots fail where they are
        # (a carried object back to the supply), robots join, P1 is set.
        if step in group:
            active = [i for i in range(N) if phase[i] != INACTIVE]
            n = group[step]
            if n < len(active):
                for i in sorted(g_change.choice(np.array(active), len(active) - n, replace=False).tolist()):
                    event(i, step, FAIL, carrying[i], carried[i] if carrying[i] > 0 else -1)
                    if carrying[i] > 0 and not rate_supply:
                        put(carried[i])
                    phase[i], carrying[i], carried[i], assigned[i], ignore[i], timer[i] = INACTIVE, 0, -1, 0, -1, 0
                    failed[i] = step * dt
            elif n > len(active):
                fresh = [i for i in range(N) if phase[i] == INACTIVE and math.isnan(failed[i])]
                for i in fresh[:n - len(active)]:
                    phase[i] = RESTING
                    joined[i] = step * dt
                    event(i, step, JOIN, 0, -1)
        if step in p1_at:
            p1 = [p1_at[step]] * N

        if step % model.record_every == 0:
            record(step)

    robots = {
        "robot": np.arange(N), "capability_1": np.array([c[0] for c in cap]), "capability_2": np.array([c[1] for c in cap]),
        "p1_initial": np.full(N, math.nan if threshold else float(p_start)), "p1_final": np.array(p1),
        "pobj1_initial": np.full(N, model.pobj_initial[0] if modified else np.nan), "pobj1_final": np.array([p[0] for p in pobj]),
        "pobj2_initial": np.full(N, model.pobj_initial[1] if modified else np.nan), "pobj2_final": np.array([p[1] for p in pobj]),
        "trips": np.array(trips), "successes": np.array(successes), "failures": np.array(failures),
    }
    if threshold:
        robots["threshold"], robots["threshold_final"] = np.array(theta0), np.array(theta)
    if changing:    # the robots ever active, with their join and failure times
        ever = [i for i in range(N) if i < n_start or not math.isnan(joined[i])]
        robots = {k: np.asarray(v)[ever] for k, v in robots.items()}
        robots["joined_s"], robots["failed_s"] = np.array(joined)[ever], np.array(failed)[ever]
    as_arrays = lambda d: {k: np.array(v) for k, v in d.items()}
    return TrialRecord(seed=int(seed), robots=robots, events=as_arrays(events), trajectories=as_arrays(traj),
                       objects=as_arrays(objects), n_steps=model.n_steps, delivered=tuple(delivered),
                       nest=as_arrays(nest))


def run(model: Model, seeds) -> list[TrialRecord]:
    """``run_trial`` for each seed, one after the other."""
    return [run_trial(model, s) for s in seeds]
