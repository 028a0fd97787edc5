"""Replaying the stored event log with the rules reproduces the stored P1 and P_obj values.

Only the store is read: the parameters come from the ``config`` JSON of the ``runs`` table, the
outcomes from the ``events`` table, and the reference is the run's own rule (``algorithm.leave.rule``,
``algorithm.pickup.rule``) applied one outcome at a time (``rules.replay``).
Outcomes (paper Sec. IV, Algorithms 1-2; docs/model.md):

* P1: failure at ``timeout``, success at the ``arrive`` that delivers an object (object_type > 0).
* P_obj-k, ``algorithm.pickup.update=attempt``: success/failure at ``pickup_success`` /
  ``pickup_failure`` of type k.
* P_obj-k, ``trip``: failure at ``timeout`` for the trip's assigned type (the object_type of the
  robot's preceding ``leave``), success at the delivering ``arrive`` of the delivered type.

Every event carries the values after its own update, and ``robots`` holds the final values.
"""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from forage import rules, store

EXPERIMENTS = ["set1", "set2", "set2-trip", "narrow", "narrow-trip", "set1-constant", "set1-fixed", "set2-constant",
               "set2-uniform", "set1-rate", "set2-rate"]
MODES = {"set1": None, "set2": "attempt", "set2-trip": "trip", "narrow": "attempt", "narrow-trip": "trip",
         "set1-constant": None, "set1-fixed": None, "set2-constant": "attempt", "set2-uniform": "trip",
         "set1-rate": None, "set2-rate": "trip"}
CODE = {"leave": "L", "pickup_failure": "F", "pickup_success": "S", "timeout": "T", "arrive": "A"}
# A robot's life: trips "leave, failed attempts, then a success or a timeout, then arrive"; the
# trial may end during the last trip.
TRIPS = re.compile(r"(LF*[ST]A)*(LF*[ST]?)?")


class _Tables:
    def __init__(self, shared):
        self.shared = shared

    def __getitem__(self, exp):
        """(runs, events, robots) of one experiment, events in seq order."""
        self.shared.require(exp)
        root, f = self.shared.root, [("experiment", "==", exp)]
        runs = store.read(root, "runs", filters=f)
        events = store.read(root, "events", filters=f).sort_values(["run_id", "seq"], ignore_index=True)
        robots = store.read(root, "robots", filters=f).sort_values(["run_id", "robot"], ignore_index=True)
        return runs, events, robots


@pytest.fixture(scope="module")
def tables(shared_store):
    return _Tables(shared_store)


def _after_each(n: int, at: np.ndarray, ok: list, rule: dict) -> np.ndarray:
    """Value after each of n events, given outcomes ``ok`` at event indices ``at`` (increasing)."""
    values = [rule["p_initial"]] + rules.replay(ok, rule["p_initial"], rule["p_min"], rule["p_max"], rule["delta"],
                                                rule.get("rule", "vdr"))
    count = np.zeros(n, int)
    np.add.at(count, at, 1)
    return np.asarray(values)[np.cumsum(count)]


def _pickup_rule(cfg: dict, k: int) -> dict:
    pk = cfg["algorithm"]["pickup"]
    pick = lambda v: v[k - 1] if isinstance(v, list) else v
    return {name: pick(pk[name]) for name in ("p_initial", "p_min", "p_max", "delta", "rule")}


def replay(ev, cfg: dict, mode: str | None):
    """Replayed (p1, pobj1, pobj2) after each event of one robot (pobj None for the original).

    Args:
        ev: the robot's events in seq order; cfg: the run's stored config; mode: 'attempt',
            'trip' or None (original algorithm).
    """
    kind, otype = ev["kind"].to_numpy(), ev["object_type"].to_numpy()
    n = len(kind)
    idx = np.arange(n)
    deliver = (kind == "arrive") & (otype > 0)
    timeout = kind == "timeout"
    p1_at = idx[timeout | deliver]
    p1 = _after_each(n, p1_at, list(deliver[p1_at]), cfg["algorithm"]["leave"])
    if mode is None:
        return p1, None, None
    last_leave = np.maximum.accumulate(np.where(kind == "leave", idx, 0))
    trip_type = otype[last_leave]
    pobj = []
    for k in (1, 2):
        if mode == "attempt":
            succ = (kind == "pickup_success") & (otype == k)
            fail = (kind == "pickup_failure") & (otype == k)
        else:
            succ = deliver & (otype == k)
            fail = timeout & (trip_type == k)
        at = idx[succ | fail]
        pobj.append(_after_each(n, at, list(succ[at]), _pickup_rule(cfg, k)))
    return p1, pobj[0], pobj[1]


def _mode(cfg: dict):
    return cfg["algorithm"]["pickup"]["update"] if cfg["algorithm"]["name"] == "modified" else None


def _check_run(run, events, robots, mode):
    """Assert the replay of one run; returns the number of events checked."""
    cfg = json.loads(run["config"])
    ev_run = events[events.run_id == run["run_id"]]
    rb = robots[robots.run_id == run["run_id"]].set_index("robot")
    assert len(rb) == cfg["swarm"]["robots"]
    for r in rb.index:
        ev = ev_run[ev_run.robot == r]
        p1, pobj1, pobj2 = replay(ev, cfg, mode)
        np.testing.assert_array_equal(ev["p1"].to_numpy(), p1, err_msg=f"P1 of robot {r}")
        final = {"p1": p1}
        assert rb.loc[r, "p1_initial"] == cfg["algorithm"]["leave"]["p_initial"]
        if mode is not None:
            np.testing.assert_array_equal(ev["pobj1"].to_numpy(), pobj1, err_msg=f"P_obj-1 of robot {r}")
            np.testing.assert_array_equal(ev["pobj2"].to_numpy(), pobj2, err_msg=f"P_obj-2 of robot {r}")
            final.update(pobj1=pobj1, pobj2=pobj2)
            assert rb.loc[r, "pobj1_initial"] == _pickup_rule(cfg, 1)["p_initial"]
            assert rb.loc[r, "pobj2_initial"] == _pickup_rule(cfg, 2)["p_initial"]
        for col, values in final.items():
            expect = values[-1] if len(values) else rb.loc[r, f"{col}_initial"]
            assert rb.loc[r, f"{col}_final"] == expect, f"{col}_final of robot {r}"
    return len(ev_run)


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_replay_reproduces_stored_values(tables, exp):
    runs, events, robots = tables[exp]
    assert len(runs) >= 2
    checked = 0
    for _, run in runs.iterrows():
        cfg = json.loads(run["config"])
        mode = _mode(cfg)
        assert mode == MODES[exp]
        checked += _check_run(run, events, robots, mode)
    assert checked == len(events) > 0


def test_original_algorithm_has_no_pobj(tables):
    _, events, robots = tables["set1"]
    assert events[["pobj1", "pobj2"]].isna().all().all()
    assert robots[["pobj1_initial", "pobj1_final", "pobj2_initial", "pobj2_final"]].isna().all().all()


@pytest.mark.parametrize("exp", ["set1", "set2", "set2-trip"])
def test_replay_covers_the_rules(tables, exp):
    # The data exercise what the replay checks: both trip outcomes, and in the modified runs
    # many distinct P_obj values of both types.
    runs, events, _ = tables[exp]
    assert (events.kind == "timeout").any() and ((events.kind == "arrive") & (events.object_type > 0)).any()
    assert events.p1.nunique() > 5
    if MODES[exp] is not None:
        assert events.pobj1.nunique() > 5 and events.pobj2.nunique() > 5


@pytest.mark.parametrize("exp", ["narrow", "narrow-trip"])
def test_replay_covers_the_bounds(tables, exp):
    # With narrow bounds the clamping happens: P1 and P_obj-k sit at both of their bounds.
    runs, events, _ = tables[exp]
    cfg = json.loads(runs["config"].iloc[0])
    lv = cfg["algorithm"]["leave"]
    assert (events.p1 == lv["p_min"]).any() and (events.p1 == lv["p_max"]).any()
    for k in (1, 2):
        rule = _pickup_rule(cfg, k)
        col = events[f"pobj{k}"]
        assert (col == rule["p_min"]).any() and (col == rule["p_max"]).any()


@pytest.mark.parametrize("exp, values", [("set1-fixed", "p1"), ("set2-uniform", "pobj")])
def test_fixed_rule_keeps_the_initial_value(tables, exp, values):
    runs, events, robots = tables[exp]
    cfg = json.loads(runs["config"].iloc[0])
    cols = ["p1"] if values == "p1" else ["pobj1", "pobj2"]
    start = cfg["algorithm"]["leave"]["p_initial"] if values == "p1" else cfg["algorithm"]["pickup"]["p_initial"]
    assert ((events.kind == "timeout") | (events.kind == "arrive")).any()
    for c in cols:
        assert (events[c] == start).all() and (robots[f"{c}_final"] == start).all()


def test_constant_rule_steps_by_delta(tables):
    """Every P1 update of the constant rule moves P1 by exactly delta, or onto a bound."""
    runs, events, _ = tables["set2-constant"]
    lv = json.loads(runs["config"].iloc[0])["algorithm"]["leave"]
    exact = onto_bound = 0
    outcome = (events.kind == "timeout") | ((events.kind == "arrive") & (events.object_type > 0))
    for _, ev in events[outcome].groupby(["run_id", "robot"]):
        p = np.concatenate([[lv["p_initial"]], ev.p1.to_numpy()])
        d = np.abs(np.diff(p))
        step = np.isclose(d, lv["delta"], rtol=0, atol=1e-12)
        bound = np.isin(p[1:], [lv["p_min"], lv["p_max"]])
        assert (step | bound).all()
        exact += int(step.sum())
        onto_bound += int((bound & ~step).sum())
    assert exact > 20 and onto_bound > 0


def test_uniform_assignment_ignores_pobj(tables):
    """``algorithm.assign=uniform``: the type assigned on leaving is a fair coin."""
    _, events, _ = tables["set2-uniform"]
    types = events.object_type[events.kind == "leave"]
    n, k1 = len(types), int((types == 1).sum())
    assert n > 200 and abs(k1 / n - 0.5) < 4 * (0.25 / n) ** 0.5


def test_replay_with_the_wrong_rule_fails(tables):
    """The replay is sensitive to the rule: replaying the constant-delta runs with the VDR fails."""
    runs, events, robots = tables["set2-constant"]
    run = runs.iloc[0]
    cfg = json.loads(run["config"])
    cfg["algorithm"]["leave"]["rule"] = "vdr"
    with pytest.raises(AssertionError):
        _check_run(run.copy().set_axis(run.index).where(run.index != "config", json.dumps(cfg)), events, robots, "attempt")


def test_replay_tells_the_update_modes_apart(tables):
    # Replaying with the other mode's rule fails: the check is sensitive to when P_obj changes.
    for exp, wrong in (("set2", "trip"), ("set2-trip", "attempt"), ("narrow", "trip"), ("narrow-trip", "attempt")):
        runs, events, robots = tables[exp]
        run = runs.iloc[0]
        with pytest.raises(AssertionError):
            _check_run(run, events, robots, wrong)


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_event_log_is_ordered_and_well_formed(tables, exp):
    runs, events, _ = tables[exp]
    assert set(events.kind) <= set(CODE)
    for _, run in runs.iterrows():
        ev = events[events.run_id == run["run_id"]]
        np.testing.assert_array_equal(ev.seq.to_numpy(), np.arange(len(ev)))
        assert (np.diff(ev.step.to_numpy()) >= 0).all()
        np.testing.assert_allclose(ev.t.to_numpy(), ev.step.to_numpy() * run["dt"])
        assert (ev.seed == run["seed"]).all()
        for r, mine in ev.groupby("robot"):
            life = "".join(CODE[k] for k in mine.kind)
            assert TRIPS.fullmatch(life), f"robot {r}: impossible event order {life}"
            otype = mine.object_type.to_numpy()
            kinds = mine.kind.to_numpy()
            # An arrive delivers the object of the trip's pickup_success, or nothing after a timeout.
            arrive = np.nonzero(kinds == "arrive")[0]
            before = kinds[arrive - 1]
            np.testing.assert_array_equal(otype[arrive], np.where(before == "pickup_success", otype[arrive - 1], 0))
            if MODES[exp] is not None:
                # The timeout of a trip names the type assigned at its leave.
                leave_type = otype[np.maximum.accumulate(np.where(kinds == "leave", np.arange(len(kinds)), 0))]
                timeout = kinds == "timeout"
                np.testing.assert_array_equal(otype[timeout], leave_type[timeout])
                assert set(otype[kinds == "leave"]) <= {1, 2}


# -- scheduled runs (docs/model.md sec. 7) ----------------------------------------------------------
# A store of its own: the shared one (tests/conftest.py) holds no schedules.

SCHEDULED = {
    "set1-group": ("+experiment=set1", "swarm.robots=25", "swarm.schedule=[[0,15],[60,5],[120,15]]",
                   "algorithm.leave.p_initial=0.06"),
    "set2-group-trip": ("+experiment=set2", "supply=rate", "supply.schedule=[[0,0.3],[100,0.02],[200,[0.1,0.4]]]",
                        "algorithm.pickup.update=trip", "swarm.robots=20", "swarm.schedule=[[0,12],[90,20],[180,6]]"),
    "set2-fixed-schedule": ("+experiment=set2", "algorithm.leave.rule=fixed",
                            "algorithm.leave.schedule=[[0,0.01],[100,0.06],[200,0.0]]"),
}
# A robot's life under a group schedule: it may join first (J), and it may fail (X) at any point of a trip.
LIFE = re.compile(r"J?(LF*[ST]A)*(LF*[ST]?)?X?")


@pytest.fixture(scope="module")
def scheduled(tmp_path_factory):
    from forage import runs
    from conftest import compose_config
    root = tmp_path_factory.mktemp("scheduled")
    cfgs = []
    for name, overrides in SCHEDULED.items():
        for s in (0, 1):
            cfg = compose_config(*overrides, f"seed={s}", f"store.root={root}")
            cfg.experiment = name
            cfgs.append(cfg)
    assert all(o.status == "done" for o in runs.execute(cfgs))
    return _Tables(type("Shared", (), {"root": root, "require": lambda self, *names: None})())


@pytest.mark.parametrize("exp", ["set1-group", "set2-group-trip"])
def test_replay_reproduces_stored_values_under_a_group_schedule(scheduled, exp):
    """Robots that fail stop learning, robots that join start from the initial values: the replay
    of each robot's own events gives its stored values; never-active robots have no row."""
    runs, events, robots = scheduled[exp]
    checked = 0
    for _, run in runs.iterrows():
        cfg = json.loads(run["config"])
        ev_run = events[events.run_id == run["run_id"]]
        rb = robots[robots.run_id == run["run_id"]].set_index("robot")
        assert set(rb.index) == set(ev_run.robot) | set(range(cfg["swarm"]["schedule"][0][1]))
        for r in rb.index:
            ev = ev_run[ev_run.robot == r]
            life = "".join({"join": "J", "fail": "X", **CODE}[k] for k in ev.kind)
            assert LIFE.fullmatch(life), f"robot {r}: impossible event order {life}"
            p1, pobj1, pobj2 = replay(ev, cfg, _mode(cfg))
            np.testing.assert_array_equal(ev["p1"].to_numpy(), p1, err_msg=f"P1 of robot {r}")
            assert rb.loc[r, "p1_final"] == (p1[-1] if len(p1) else cfg["algorithm"]["leave"]["p_initial"])
            if pobj1 is not None:
                np.testing.assert_array_equal(ev["pobj1"].to_numpy(), pobj1)
                np.testing.assert_array_equal(ev["pobj2"].to_numpy(), pobj2)
            joined = ev.kind.eq("join").any()
            assert np.isnan(rb.loc[r, "joined_s"]) != joined
            assert np.isnan(rb.loc[r, "failed_s"]) != ev.kind.eq("fail").any()
            checked += len(ev)
    assert checked > 0 and events.kind.eq("fail").any() and events.kind.eq("join").any()


def test_a_scheduled_fixed_p1_replays_as_the_schedule(scheduled):
    """Under ``algorithm.leave.schedule`` every event carries the P1 of the schedule's entry in force
    at its step (made at the end of step ceil(t / dt): events of that step still see the old one)."""
    runs, events, robots = scheduled["set2-fixed-schedule"]
    for _, run in runs.iterrows():
        cfg = json.loads(run["config"])
        sched = cfg["algorithm"]["leave"]["schedule"]
        ev = events[events.run_id == run["run_id"]]
        k = np.array([round(t / run["dt"]) for t, _ in sched])
        entry = np.searchsorted(k, ev.step.to_numpy(), side="left") - 1
        entry[ev.step.to_numpy() == 0] = 0
        np.testing.assert_array_equal(ev.p1.to_numpy(), np.array([p for _, p in sched])[np.maximum(entry, 0)])
        assert (robots[robots.run_id == run["run_id"]].p1_initial == sched[0][1]).all()
        assert not (ev.kind.eq("leave") & (ev.step > 2000)).any()     # P1 = 0 from 200 s on
