"""The trial loop (paper Sec. II-IV): object bookkeeping, pick-up rules, type assignment, determinism.

Invariants are checked on the state after every step of seeded runs (conftest.ROLLOUTS, via
``trial.run``'s observer); statistical checks use fixed seeds, so they are deterministic.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy import stats

from forage import trial
from forage.model import Model
from forage.state import RESTING, SEARCHING
from conftest import SHORT, assert_same_record

NAMES = ["set1", "set2", "set2-trip", "set2-circle", "crowded", "set2-rate"]
RESPAWN = [n for n in NAMES if n != "set2-rate"]   # supply=respawn: the object count is constant
KINDS = {name: i for i, name in enumerate(trial.EVENT_KINDS)}


@pytest.mark.parametrize("name", RESPAWN)
def test_objects_per_type_are_conserved_at_every_step(rollout, name):
    ro = rollout(name)
    for k in (1, 2):
        floor = (ro.on_floor & (ro.kind == k)).sum(axis=2)        # (T, B)
        carried = (ro.carrying == k).sum(axis=2)                   # (T, B)
        np.testing.assert_array_equal(floor + carried, ro.model.n_objects[k - 1])
        assert carried.any(), f"no object of type {k} was ever carried: the check is vacuous"


@pytest.mark.parametrize("name", NAMES)
def test_each_carried_object_has_exactly_one_carrier(rollout, name):
    ro = rollout(name)
    has = ro.carried >= 0
    np.testing.assert_array_equal(has, ro.carrying > 0)
    T, B, N = ro.carried.shape
    t, b, n = np.nonzero(has)
    j = ro.carried[t, b, n]
    np.testing.assert_array_equal(ro.kind[j], ro.carrying[t, b, n])  # carrying names the object's type
    assert not ro.on_floor[t, b, j].any(), "a carried object is still on the floor"
    # No object carried by two robots at once: (step, trial, object) triples are unique.
    key = (t * B + b) * len(ro.kind) + j
    assert len(np.unique(key)) == len(key)


@pytest.mark.parametrize("name", NAMES)
def test_no_object_is_picked_up_by_two_robots_in_one_step(rollout, name):
    ro = rollout(name)
    prev = np.concatenate([np.full_like(ro.carried[:1], -1), ro.carried[:-1]])
    new = (ro.carried >= 0) & (ro.carried != prev)
    t, b, n = np.nonzero(new)
    key = (t * ro.carried.shape[1] + b) * len(ro.kind) + ro.carried[t, b, n]
    assert len(np.unique(key)) == len(key)
    # The object log agrees: one 'picked' row per pickup_success event.
    for rec in ro.records:
        picked = rec.objects["kind"] == trial.PICKED
        succ = rec.events["kind"] == KINDS["pickup_success"]
        assert picked.sum() == succ.sum() == len(np.unique(rec.objects["step"][picked] * 10**6 + rec.objects["object"][picked]))
        np.testing.assert_array_equal(np.sort(rec.objects["object"][picked]), np.sort(rec.events["object"][succ]))


def test_two_robots_grabbing_one_object_in_one_step(compose, monkeypatch):
    # A hand-made start: two robots touching the same object, both leaving at step 1 (P1 = 1)
    # and both certain to succeed (capability 1). Exactly one may get it: the lower index.
    cfg = compose("+experiment=set1", *SHORT, "swarm.robots=2", "swarm.objects=[1,1]", "swarm.capability=[1.0,1.0]",
                  "algorithm.leave.p_initial=1.0", "algorithm.leave.p_max=1.0")
    model = Model.from_config(cfg)
    real_init = trial.init

    def init(model, streams, arena):
        swarm, objs = real_init(model, streams, arena)
        objs.pos[:, 0] = (1.0, 0.0)
        objs.pos[:, 1] = (-1.0, -1.0)
        swarm.pos[:, 0] = (1.0, 0.03)
        swarm.pos[:, 1] = (1.0, -0.03)
        return swarm, objs

    monkeypatch.setattr(trial, "init", init)
    seen = []
    rec, = trial.run(model, [0], observer=lambda step, s, o: seen.append((step, s.carried.copy(), o.on_floor.copy())))
    step, carried, on_floor = seen[0]
    np.testing.assert_array_equal(carried[0], [0, -1])
    assert not on_floor[0, 0] and on_floor[0, 1]
    ev = rec.events
    first = ev["step"] == 1
    kinds = ev["kind"][first].tolist()
    assert kinds.count(KINDS["pickup_success"]) == 1 and kinds.count(KINDS["pickup_failure"]) == 0
    assert ev["robot"][first & (ev["kind"] == KINDS["pickup_success"])].tolist() == [0]


@pytest.mark.parametrize("name", ["set2", "set2-trip", "set2-circle", "crowded", "set2-rate"])
def test_modified_robots_carry_only_their_assigned_type(rollout, name):
    ro = rollout(name)
    carrying = ro.carrying > 0
    assert carrying.any()
    np.testing.assert_array_equal(ro.carrying[carrying], ro.assigned[carrying])
    # Searching and returning robots always have a type; resting ones none.
    np.testing.assert_array_equal(ro.assigned[ro.phase == RESTING], 0)
    assert (ro.assigned[ro.phase == SEARCHING] > 0).all()
    # In the event log: every pick-up attempt is on an object of the trip's assigned type.
    for rec in ro.records:
        ev = rec.events
        for r in np.unique(ev["robot"]):
            mine = ev["robot"] == r
            kind, otype = ev["kind"][mine], ev["object_type"][mine]
            trip_type = otype[np.maximum.accumulate(np.where(kind == KINDS["leave"], np.arange(len(kind)), 0))]
            attempt = (kind == KINDS["pickup_success"]) | (kind == KINDS["pickup_failure"])
            np.testing.assert_array_equal(otype[attempt], trip_type[attempt])


def test_original_robots_pick_up_any_type(rollout):
    ro = rollout("set1")
    np.testing.assert_array_equal(ro.assigned, 0)
    for rec in ro.records:
        ev = rec.events
        np.testing.assert_array_equal(ev["object_type"][ev["kind"] == KINDS["leave"]], 0)
    # Both types are picked up, and some robot picks up both types in one run.
    succ = [rec.events["kind"] == KINDS["pickup_success"] for rec in ro.records]
    types = np.concatenate([rec.events["object_type"][s] for rec, s in zip(ro.records, succ)])
    assert set(types.tolist()) == {1, 2}
    both = [len(set(rec.events["object_type"][s & (rec.events["robot"] == r)].tolist())) == 2
            for rec, s in zip(ro.records, succ) for r in range(ro.model.n_robots)]
    assert any(both)


# ---------------------------------------------------------------------------------------------
# Type assignment on leaving (Sec. IV-B): type 1 with probability P_obj-1 / (P_obj-1 + P_obj-2).


def test_assignment_frequency_fixed_probabilities(compose):
    # P_obj frozen at (0.03, 0.09) (delta 0): every leave assigns type 1 with probability 1/4.
    # Short searches and a high P1 give many leaves.
    cfg = compose("+experiment=set2", "algorithm.pickup.p_initial=[0.03,0.09]", "algorithm.pickup.delta=0",
                  "algorithm.leave.p_initial=0.5", "algorithm.leave.p_max=1.0", "algorithm.leave.delta=0",
                  "timing.duration=60", "timing.search_time=1")
    recs = trial.run(Model.from_config(cfg), [0, 1, 2, 3])
    ev = {k: np.concatenate([r.events[k] for r in recs]) for k in ("kind", "object_type", "pobj1", "pobj2")}
    leave = ev["kind"] == KINDS["leave"]
    np.testing.assert_array_equal(ev["pobj1"][leave], 0.03)
    np.testing.assert_array_equal(ev["pobj2"][leave], 0.09)
    types = ev["object_type"][leave]
    assert set(types.tolist()) <= {1, 2}
    n, k1 = len(types), int((types == 1).sum())
    assert n >= 1000, f"only {n} leaves: too few for the test to have power"
    res = stats.binomtest(k1, n, 0.25)
    assert res.pvalue > 1e-3, f"type 1 assigned {k1}/{n} = {k1 / n:.3f}, expected 0.25 (p = {res.pvalue:.2g})"


def test_assignment_frequency_per_robot(compose, monkeypatch):
    # A direct test of the assignment step: each robot gets its own frozen (P_obj-1, P_obj-2)
    # (delta 0), spanning P(type 1) from 0.05 to 0.95; each robot's count of type-1 leaves must be
    # binomial with its own probability.
    cfg = compose("+experiment=set2", "algorithm.pickup.delta=0", "algorithm.leave.p_initial=0.5",
                  "algorithm.leave.p_max=1.0", "algorithm.leave.delta=0", "timing.duration=60", "timing.search_time=1")
    model = Model.from_config(cfg)
    share = np.linspace(0.05, 0.95, model.n_robots)
    pobj = np.stack([0.1 * share, 0.1 * (1 - share)], axis=-1)   # (N, 2), sums to 0.1
    real_init = trial.init

    def init(model, streams, arena):
        swarm, objs = real_init(model, streams, arena)
        swarm.pobj[:] = np.tile(pobj, (swarm.n_trials, 1))   # rows b*N + n
        return swarm, objs

    monkeypatch.setattr(trial, "init", init)
    recs = trial.run(model, [0, 1])
    n = np.zeros(model.n_robots, int)
    k1 = np.zeros(model.n_robots, int)
    for rec in recs:
        ev = rec.events
        leave = ev["kind"] == KINDS["leave"]
        np.testing.assert_array_equal(ev["pobj1"][leave], pobj[ev["robot"][leave], 0])
        n += np.bincount(ev["robot"][leave], minlength=model.n_robots)
        k1 += np.bincount(ev["robot"][leave & (ev["object_type"] == 1)], minlength=model.n_robots)
    assert n.min() >= 40

    def chi2_pvalue(p):
        chi = ((k1 - n * p) ** 2 / (n * p * (1 - p))).sum()
        return stats.chi2.sf(chi, df=len(n))

    assert chi2_pvalue(share) > 1e-3, f"type-1 shares {np.round(k1 / n, 2)} vs expected {np.round(share, 2)}"
    # Power: the data reject the same rule with the types swapped, and a fair coin.
    assert chi2_pvalue(1 - share) < 1e-12
    assert chi2_pvalue(np.full_like(share, 0.5)) < 1e-12


@pytest.mark.parametrize("name", ["set2", "set2-trip"])
def test_assignment_frequency_follows_learned_probabilities(rollout, name):
    # In the paper's runs P_obj moves: the count of type-1 assignments is Poisson-binomial with the
    # probabilities computed from the P_obj values carried by the robot's preceding event.
    ro = rollout(name)
    p_all, x_all = [], []
    p0 = ro.model.pobj_initial
    for rec in ro.records:
        ev = rec.events
        for r in np.unique(ev["robot"]):
            idx = np.nonzero(ev["robot"] == r)[0]
            prev1 = np.concatenate([[p0[0]], ev["pobj1"][idx][:-1]])
            prev2 = np.concatenate([[p0[1]], ev["pobj2"][idx][:-1]])
            leave = ev["kind"][idx] == KINDS["leave"]
            p_all.append(prev1[leave] / (prev1[leave] + prev2[leave]))
            x_all.append(ev["object_type"][idx][leave] == 1)
    p, x = np.concatenate(p_all), np.concatenate(x_all)
    assert len(p) > 200 and p.std() > 0.03, "too few leaves, or P_obj never moved"
    z = (x.sum() - p.sum()) / np.sqrt((p * (1 - p)).sum())
    assert abs(z) < 4, f"{x.sum()} type-1 assignments, expected {p.sum():.1f} (z = {z:.2f})"


# ---------------------------------------------------------------------------------------------
# The robot table against the event log, and capabilities.


@pytest.mark.parametrize("name", NAMES)
def test_robot_counts_match_events(rollout, name):
    ro = rollout(name)
    N = ro.model.n_robots
    for rec in ro.records:
        ev = rec.events
        count = lambda mask: np.bincount(ev["robot"][mask], minlength=N)
        deliver = (ev["kind"] == KINDS["arrive"]) & (ev["object_type"] > 0)
        np.testing.assert_array_equal(rec.robots["trips"], count(ev["kind"] == KINDS["leave"]))
        np.testing.assert_array_equal(rec.robots["failures"], count(ev["kind"] == KINDS["timeout"]))
        np.testing.assert_array_equal(rec.robots["successes"], count(deliver))
        assert rec.delivered == tuple(int((deliver & (ev["object_type"] == k)).sum()) for k in (1, 2))
        assert rec.n_steps == ro.model.n_steps


@pytest.mark.parametrize("name", ["set1", "crowded"])
def test_capabilities_are_drawn_in_the_configured_range(rollout, name):
    ro = rollout(name)
    lo, hi = ro.model.cfg.swarm.capability
    caps = np.stack([np.stack([r.robots["capability_1"], r.robots["capability_2"]]) for r in ro.records])
    assert ((caps >= lo) & (caps <= hi)).all()
    assert len(np.unique(caps)) == caps.size  # drawn per robot and per type, not shared


# ---------------------------------------------------------------------------------------------
# Determinism: a trial's records depend on its seed only.


@pytest.fixture(scope="module")
def short_model(compose):
    return Model.from_config(compose("+experiment=set2", *SHORT))


def test_same_seed_same_records(short_model):
    for a, b in zip(trial.run(short_model, [4, 9]), trial.run(short_model, [4, 9])):
        assert_same_record(a, b)


def test_records_do_not_depend_on_the_batch_or_block(short_model):
    alone, = trial.run(short_model, [9])
    in_batch = trial.run(short_model, [3, 9, 4])[1]
    small_blocks, = trial.run(short_model, [9], block=7)
    assert_same_record(alone, in_batch)
    assert_same_record(alone, small_blocks)


def test_a_record_comparison_fails_on_the_nest_alone(short_model):
    """The comparison covers the nest table: records equal but for one nest energy (one ulp
    off), or for a nest table dropped, are told apart."""
    rec, = trial.run(short_model, [9])
    assert_same_record(rec, copy.deepcopy(rec))
    other = copy.deepcopy(rec)
    other.nest["energy"][len(other.nest["energy"]) // 2] = np.nextafter(other.nest["energy"][len(other.nest["energy"]) // 2], np.inf)
    with pytest.raises(AssertionError, match="nest.energy differs"):
        assert_same_record(rec, other)
    dropped = copy.deepcopy(rec)
    dropped.nest = None
    with pytest.raises(AssertionError, match="nest missing"):
        assert_same_record(rec, dropped)


def test_different_seeds_differ(short_model):
    a, b = trial.run(short_model, [0, 1])
    assert not np.array_equal(a.robots["capability_1"], b.robots["capability_1"])
    assert not np.array_equal(a.trajectories["x"], b.trajectories["x"])
