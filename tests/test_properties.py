"""Properties of the simulation over generated valid configs (issue 6), with hypothesis.

* Invariants after every step (``trial.run``'s observer): robots in the arena, resting robots in
  the nest, P1 and P_obj-k within their bounds, a constant number of objects per type, no object
  carried and on the floor at once, nor carried by two robots.
* Replay: the stored ``events`` table, replayed with the scalar rule (``rules.vdr_sequence``),
  gives exactly the stored P1 and P_obj-k (Algorithms 1 and 2), and the final values in ``robots``.
* Determinism: a trial's records do not depend on its batch (alone, first, last) or draw block.
* 90-degree rotation: see ``test_rotating_the_inputs_rotates_trajectories``.
* Swapping the two object types: see ``test_swapping_the_types_swaps_per_type_results``.

Generated configs are small (at most 8 robots, 12 objects, 20 s) and examples few, so the file
runs in seconds; ``deadline=None`` because run time depends on the machine's load.
"""
from __future__ import annotations

import copy
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from forage import records, rules, runs, store, trial
from forage.arena import Arena
from forage.config import ConfigError, config_hash, from_dict, to_dict
from forage.model import Model
from forage.state import RESTING, RETURNING
from conftest import assert_same_record

SMALL = ("+experiment=set2", "timing.duration=20", "timing.search_time=5", "swarm.robots=5", "swarm.objects=[4,4]")
EPS = 1e-12


@pytest.fixture(scope="module")
def base(compose) -> dict:
    return to_dict(compose(*SMALL))


def _probability_rule(draw, lo: float = 0.0, hi: float = 0.2, dmax: float = 0.02):
    """p_min <= p_initial <= p_max in [lo, hi] and delta in [0, dmax] (Algorithm 1's parameters)."""
    lo_, p0, hi_ = sorted(draw(st.floats(lo, hi)) for _ in range(3))
    return {"p_min": lo_, "p_initial": p0, "p_max": hi_, "delta": draw(st.floats(0.0, dmax))}


@st.composite
def configs(draw, base: dict):
    """A valid small config (dict): any algorithm, arena, counts, bounds, durations."""
    d = copy.deepcopy(base)
    d["seed"] = draw(st.integers(0, 2**32))
    modified = draw(st.booleans())
    d["algorithm"]["name"] = "modified" if modified else "original"
    d["algorithm"]["leave"] = _probability_rule(draw)
    if modified:
        # p_min > 0: the type assignment divides by P_obj-1 + P_obj-2.
        rule = [_probability_rule(draw, lo=0.001, hi=0.3, dmax=0.05) for _ in range(2)]
        per_type = draw(st.booleans())
        pk = {k: ([rule[0][k], rule[1][k]] if per_type else rule[0][k]) for k in rule[0]}
        d["algorithm"]["pickup"] = dict(pk, update=draw(st.sampled_from(["attempt", "trip"])))
    else:
        d["algorithm"]["pickup"] = None
    if draw(st.booleans()):
        d["arena"] = {"shape": "square", "side": draw(st.sampled_from([1.2, 1.6, 2.0, 3.0])), "radius": None}
    else:
        d["arena"] = {"shape": "circle", "side": None, "radius": draw(st.sampled_from([0.7, 1.0, 1.7]))}
    d["arena"]["nest_radius"] = draw(st.sampled_from([0.1, 0.2, 0.3]))
    d["swarm"]["robots"] = draw(st.integers(1, 8))
    d["swarm"]["objects"] = [draw(st.integers(0, 6)), draw(st.integers(0, 6))]
    assume(sum(d["swarm"]["objects"]) > 0)
    d["swarm"]["capability"] = sorted(draw(st.floats(0.0, 1.0)) for _ in range(2))
    steps = draw(st.integers(20, 200))
    d["timing"] = {"dt": 0.1, "duration": steps / 10, "search_time": draw(st.integers(1, steps)) / 10}
    d["record"] = {"every": draw(st.integers(1, 20)) / 10}
    try:
        return from_dict(d)
    except ConfigError:
        assume(False)


def _check_invariants(model: Model):
    """An observer asserting the invariants of forage.state after every step."""
    cfg = model.cfg
    arena = Arena.from_config(cfg.arena)
    lv = cfg.algorithm.leave
    counts = np.array(model.n_objects)

    def observer(step, swarm, objects):
        B, N = swarm.phase.shape
        assert (arena.wall_gap(swarm.pos) >= cfg.robot.radius - EPS).all(), f"robot outside the arena at step {step}"
        resting = swarm.phase == RESTING
        r = np.hypot(swarm.pos[..., 0], swarm.pos[..., 1])
        assert (r[resting] < arena.nest_radius).all(), f"resting robot outside the nest at step {step}"
        assert ((swarm.p1 >= lv.p_min) & (swarm.p1 <= lv.p_max)).all(), f"P1 out of bounds at step {step}"
        if model.modified:
            lo, hi = np.array(model.pobj_min), np.array(model.pobj_max)
            assert ((swarm.pobj >= lo) & (swarm.pobj <= hi)).all(), f"P_obj out of bounds at step {step}"
        else:
            assert np.isnan(swarm.pobj).all()
        carrying = swarm.carrying > 0
        assert (swarm.phase[carrying] == RETURNING).all()
        assert ((swarm.carried >= 0) == carrying).all()
        for b in range(B):
            held = swarm.carried[b][carrying[b]]
            assert len(set(held.tolist())) == len(held), f"an object carried by two robots at step {step}"
            assert not objects.on_floor[b, held].any(), f"an object carried and on the floor at step {step}"
            assert (objects.kind[held] == swarm.carrying[b][carrying[b]]).all()
            per_type = np.bincount(objects.kind[objects.on_floor[b]], minlength=3)[1:] + \
                np.bincount(objects.kind[held], minlength=3)[1:]
            assert (per_type == counts).all(), f"objects per type {per_type} != {counts} at step {step}"

    return observer


def _replay(events, robots, model: Model) -> None:
    """Replay each robot's outcomes with the scalar rule; compare with the stored values exactly."""
    lv = model.cfg.algorithm.leave
    for n in robots.robot:
        ev = events[events.robot == n].sort_values("seq")
        # Algorithm 1: a delivery is a success, a search time-out a failure.
        p1_ev = ev[(ev.kind == "timeout") | ((ev.kind == "arrive") & (ev.object_type > 0))]
        got = rules.vdr_sequence((p1_ev.kind == "arrive").tolist(), lv.p_initial, lv.p_min, lv.p_max, lv.delta)
        assert got == p1_ev.p1.tolist()
        final = robots[robots.robot == n].iloc[0]
        assert (got[-1] if got else lv.p_initial) == final.p1_final
        if not model.modified:
            continue
        for k in (1, 2):
            if model.pickup_per_attempt:  # Algorithm 2 at each pick-up attempt of type k
                sel = ev.kind.isin(["pickup_success", "pickup_failure"]) & (ev.object_type == k)
                ok = ev[sel].kind == "pickup_success"
            else:  # once per trip: delivery of type k, or time-out while assigned type k
                sel = ((ev.kind == "arrive") | (ev.kind == "timeout")) & (ev.object_type == k)
                ok = ev[sel].kind == "arrive"
            got = rules.vdr_sequence(ok.tolist(), model.pobj_initial[k - 1], model.pobj_min[k - 1],
                                     model.pobj_max[k - 1], model.pobj_delta[k - 1])
            assert got == ev[sel][f"pobj{k}"].tolist()
            assert (got[-1] if got else model.pobj_initial[k - 1]) == final[f"pobj{k}_final"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_invariants_and_replay_over_generated_configs(base, data):
    cfg = data.draw(configs(base))
    model = Model.from_config(cfg)
    seeds = [cfg.seed, cfg.seed + 1]
    recs = trial.run(model, seeds, observer=_check_invariants(model))
    with tempfile.TemporaryDirectory() as root:
        for rec in recs:
            c = copy.deepcopy(cfg)
            c.seed, c.store.root = rec.seed, root
            rid = config_hash(c)
            store.write_run(root, c.experiment, rid, records.tables(c, model, rec, rid, 0.0, _PROV), dict(_PROV, config_hash=rid))
            flt = [("run_id", "==", rid)]
            _replay(store.read(root, "events", filters=flt), store.read(root, "robots", filters=flt), model)


_PROV = {"forage_version": "test", "git_revision": "unknown", "git_dirty": False, "versions": {}, "command": "test"}


# ---------------------------------------------------------------------------------------------
# Determinism


@pytest.mark.parametrize("extra", [(), ("algorithm.pickup.update=trip",), ("+experiment=set1",)])
def test_a_trial_does_not_depend_on_its_batch(compose, extra):
    over = [o for o in SMALL if not (o.startswith("+experiment") and any(e.startswith("+experiment") for e in extra))]
    model = Model.from_config(compose(*over, *extra))
    alone = trial.run(model, [7])[0]
    first = trial.run(model, [7, 3, 11])[0]
    last = trial.run(model, [3, 11, 7], block=1)[2]
    again = trial.run(model, [7], block=1000)[0]
    for other in (first, last, again):
        assert_same_record(alone, other)


# ---------------------------------------------------------------------------------------------
# Rotation by 90 degrees.
#
# The RNG use does not make a rotated arena give a rotated run by itself: the arenas (square and
# disc centred on the origin) are unchanged by the rotation, so the same seed gives the same
# run. What can be checked is equivariance: if every random input is rotated, the run is. trial.py
# draws three kinds of positional randomness in a fixed frame: object positions (uniform in the
# bounding square, rejected off the floor), robot starts and headings (angles), and bounce
# headings as absolute angles 2*pi*u. The test rotates the first two exactly, (x, y) -> (-y, x),
# by wrapping the object candidate pools and init, and the third by a quarter turn of the
# bounce draw, u -> u + 1/4 (mod 1), which is exact up to rounding in cos/sin. So events must be
# identical and positions rotated up to accumulated rounding (1e-9 m here).


def _rot(p):
    out = np.empty_like(p)
    out[..., 0], out[..., 1] = -p[..., 1], p[..., 0]
    return out


def _rotated_run(monkeypatch, model, seeds):
    real_next, real_init, real_draws = trial._FloorPools.next, trial.init, trial._Streams.block_draws

    def next_(self):
        return _rot(real_next(self))

    def init(model_, streams, arena):
        swarm, objs = real_init(model_, streams, arena)
        swarm.pos, swarm.heading = _rot(swarm.pos), _rot(swarm.heading)
        return swarm, objs

    def block_draws(self, k):
        u = real_draws(self, k).copy()
        u[:, trial.U_BOUNCE] = (u[:, trial.U_BOUNCE] + 0.25) % 1.0
        return u

    with monkeypatch.context() as m:
        m.setattr(trial._FloorPools, "next", next_)
        m.setattr(trial, "init", init)
        m.setattr(trial._Streams, "block_draws", block_draws)
        return trial.run(model, seeds)


@pytest.mark.parametrize("extra", [(), ("arena=circle",)])
def test_rotating_the_inputs_rotates_trajectories(compose, monkeypatch, extra):
    model = Model.from_config(compose(*SMALL, "timing.duration=60", "swarm.robots=8", "swarm.objects=[12,12]",
                                      "swarm.capability=[0.5,1.0]", *extra))
    seeds = [0, 1]
    plain, turned = trial.run(model, seeds), _rotated_run(monkeypatch, model, seeds)
    n_events = 0
    for a, b in zip(plain, turned):
        assert a.delivered == b.delivered
        for k in a.events:
            if k not in ("x", "y"):
                np.testing.assert_array_equal(a.events[k], b.events[k], err_msg=f"events.{k}")
        n_events += len(a.events["kind"])
        for part in ("events", "trajectories", "objects"):
            xy = np.stack([getattr(a, part)["x"], getattr(a, part)["y"]], axis=-1)
            xy_turned = np.stack([getattr(b, part)["x"], getattr(b, part)["y"]], axis=-1)
            np.testing.assert_allclose(xy_turned, _rot(xy), atol=1e-9, rtol=0, err_msg=part)
    kinds = np.concatenate([r.events["kind"] for r in plain])
    # The runs exercise the geometry: pick-ups, time-outs, arrivals and bounces all happen.
    assert set(np.unique(kinds)) >= {trial.LEAVE, trial.PICKUP_SUCCESS, trial.TIMEOUT, trial.ARRIVE}
    assert n_events > 50


# ---------------------------------------------------------------------------------------------
# Swapping the two object types.
#
# Not exact with the same seeds, for three reasons in how trial.py draws: objects are placed in
# index order with types [1]*n1 + [2]*n2, so swapping the counts changes which positions get which
# type; capability columns are drawn as (type 1, type 2); and a robot is assigned type 1 when
# u < P_obj-1 / (P_obj-1 + P_obj-2), so swapped probabilities assign type 2 on a different set of
# draws. The swap is therefore checked statistically on per-type counts (deliveries, successful
# and failed pick-ups) over 24 seeds per arm: the swapped config's type-2 counts match the
# original's type-1 counts and vice versa (|z| < 4), the types differ clearly within each config
# (|z| > 4), and a half swap (counts only, not the P_obj parameters) is detected (|z| > 4).

SWAP_COMMON = ("+experiment=set2", "swarm.robots=10", "timing.duration=100", "timing.search_time=10")
TYPES_A = ("swarm.objects=[4,16]", "algorithm.pickup.p_initial=[0.02,0.12]", "algorithm.pickup.delta=[0.001,0.004]")
TYPES_B = ("swarm.objects=[16,4]", "algorithm.pickup.p_initial=[0.12,0.02]", "algorithm.pickup.delta=[0.004,0.001]")
HALF_SWAP = ("swarm.objects=[16,4]", "algorithm.pickup.p_initial=[0.02,0.12]", "algorithm.pickup.delta=[0.001,0.004]")


def _per_type(model, seeds) -> dict:
    """Per-trial counts per type: {name: (S, 2)}."""
    recs = trial.run(model, list(seeds))
    count = lambda r, kind, k: np.sum((r.events["kind"] == kind) & (r.events["object_type"] == k))
    return {
        "delivered": np.array([r.delivered for r in recs], float),
        "picked": np.array([[count(r, trial.PICKUP_SUCCESS, k) for k in (1, 2)] for r in recs], float),
        "failed": np.array([[count(r, trial.PICKUP_FAILURE, k) for k in (1, 2)] for r in recs], float),
    }


def _z(a, b):
    """Welch z statistic of two samples' means."""
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return (a.mean() - b.mean()) / max(se, 1e-12)


def test_swapping_the_types_swaps_per_type_results(compose):
    model = lambda types: Model.from_config(compose(*SWAP_COMMON, *types))
    ra, rb = _per_type(model(TYPES_A), range(24)), _per_type(model(TYPES_B), range(1000, 1024))
    half = _per_type(model(HALF_SWAP), range(2000, 2024))
    for key in ra:
        assert abs(_z(ra[key][:, 0], rb[key][:, 1])) < 4, key
        assert abs(_z(ra[key][:, 1], rb[key][:, 0])) < 4, key
        assert abs(_z(ra[key][:, 0], ra[key][:, 1])) > 4, key
        assert abs(_z(rb[key][:, 0], rb[key][:, 1])) > 4, key
    assert max(abs(_z(ra[k][:, 1], half[k][:, 0])) for k in ra) > 4
