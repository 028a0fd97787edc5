"""Environments that change during a run (docs/model.md sec. 7): ``supply.schedule``,
``swarm.schedule`` and ``algorithm.leave.schedule``.

Guard rails first: the run ids of configs that use no schedule (the paper's respawn, the rate
supply, thresholds, the fixed rule) are pinned to the values main computed before the schedules
existed, so an unset schedule provably leaves every run id alone (bench/golden.py checks the
records, ``rate`` and ``rate_set2`` among them).
"""
from __future__ import annotations

import json
import re
import shlex

import numpy as np
import pytest
from scipy import stats

from forage import runs, store, trial
from forage.config import ConfigError, config_hash, model_dict
from forage.model import Model
from forage.state import INACTIVE, RESTING
from conftest import compose_config, observe, run_forage

# Computed with the code before the schedules (commit d251247): an unset schedule is left out of
# model_dict, so these must not move.
RUN_IDS_BEFORE_SCHEDULES = {
    ("+experiment=set1",): "75c8c4e8a263",
    ("+experiment=set2",): "67efa3e38918",
    ("+experiment=set1", "supply=rate", "supply.rate=0.1"): "3dc045e24404",
    ("+experiment=set1", "supply=rate", "supply.rate=0.25", "supply.initial=0", "timing.duration=1800"): "448b5b55a93c",
    ("+experiment=set2", "supply=rate", "supply.rate=[0.05,0.3]", "supply.initial=[0,2]"): "407864ce0fc3",
    ("+experiment=set1", "algorithm=threshold"): "a7f38c739f2f",
    ("+experiment=set1", "algorithm.leave.rule=fixed"): "90ee2bca8f22",
    ("+experiment=set1", "swarm.robots=40", "timing.duration=1800"): "5808c334ba80",
}


@pytest.mark.parametrize("overrides", list(RUN_IDS_BEFORE_SCHEDULES), ids=" ".join)
def test_run_ids_without_schedules_are_those_before_schedules(overrides):
    assert config_hash(compose_config(*overrides)) == RUN_IDS_BEFORE_SCHEDULES[overrides]


# -- scenes: robots that fail and join (docs/model.md sec. 7) --------------------------------------

# 20 robots, 14 of them fail at 20 s (busy: P1 high, capable robots), 6 never-active ones join at 40 s.
GROUP = ("+experiment=set1", "swarm.robots=26", "swarm.schedule=[[0,20],[20,6],[40,12]]", "swarm.capability=[0.8,1.0]",
         "algorithm.leave.p_initial=0.08", "timing.duration=60", "timing.search_time=10")
FAIL_STEP, JOIN_STEP = 200, 400


@pytest.fixture(scope="module", params=["respawn", "rate"])
def scene(request):
    extra = () if request.param == "respawn" else ("supply=rate", "supply.rate=0.5", "supply.initial=10")
    model = Model.from_config(compose_config(*GROUP, *extra))
    return request.param, model, observe(model, range(6))


def _events(rec, kind):
    return np.flatnonzero(rec.events["kind"] == kind)


def test_the_group_changes_at_the_scheduled_steps(scene):
    _, model, ro = scene
    for b, rec in enumerate(ro.records):
        ev = rec.events
        assert set(ev["step"][_events(rec, trial.FAIL)]) == {FAIL_STEP} and len(_events(rec, trial.FAIL)) == 14
        joined = ev["robot"][_events(rec, trial.JOIN)]
        assert set(ev["step"][_events(rec, trial.JOIN)]) == {JOIN_STEP}
        assert sorted(joined) == list(range(20, 26))          # the never-active robots, lowest first
        active = (ro.phase[:, b] != INACTIVE).sum(axis=1)     # after steps 1..T
        assert (active[:FAIL_STEP - 1] == 20).all() and (active[FAIL_STEP - 1:JOIN_STEP - 1] == 6).all()
        assert (active[JOIN_STEP - 1:] == 12).all()
        out = (ro.phase[:, b] > RESTING).sum(axis=1)
        np.testing.assert_array_equal(rec.nest["robots_out"][1:], out[model.record_every - 1::model.record_every])
        np.testing.assert_array_equal(rec.trajectories["phase"].reshape(-1, 26)[1:],
                                      ro.phase[model.record_every - 1::model.record_every, b])


def test_a_failed_robot_has_no_event_after_its_failure_and_stays_where_it_failed(scene):
    _, _, ro = scene
    for b, rec in enumerate(ro.records):
        ev = rec.events
        for i in _events(rec, trial.FAIL):
            r = ev["robot"][i]
            assert not ((ev["robot"] == r) & (np.arange(len(ev["robot"])) > i)).any(), f"robot {r} acts after failing"
            after = ro.pos[FAIL_STEP - 1:, b, r]
            assert (after == after[0]).all() and (ro.phase[FAIL_STEP - 1:, b, r] == INACTIVE).all()
            assert (ro.carrying[FAIL_STEP - 1:, b, r] == 0).all()


def test_robots_fail_while_resting_and_while_out(scene):
    """Both happen; a robot is resting at its failure iff its last event before it is an arrival
    (or it has none), and a resting robot fails in the nest (where it stays)."""
    _, _, ro = scene
    before = {"resting": 0, "out": 0}
    for b, rec in enumerate(ro.records):
        ev = rec.events
        for i in _events(rec, trial.FAIL):
            r = ev["robot"][i]
            earlier = np.flatnonzero((ev["robot"] == r) & (np.arange(len(ev["robot"])) < i))
            resting = earlier.size == 0 or ev["kind"][earlier[-1]] == trial.ARRIVE
            before["resting" if resting else "out"] += 1
            if resting:
                assert np.hypot(*ro.pos[FAIL_STEP - 1, b, r]) < ro.model.cfg.arena.nest_radius
            assert (ev["object_type"][i] > 0) <= (not resting)
    assert before["resting"] > 0 and before["out"] > 0, before


def test_the_object_of_a_robot_that_fails_while_carrying_goes_back_to_the_supply(scene):
    supply, model, ro = scene
    M = ro.kind.size
    lost = 0
    for b, rec in enumerate(ro.records):
        ev, ob = rec.events, rec.objects
        for i in _events(rec, trial.FAIL):
            if ev["object_type"][i] == 0:
                assert ev["object"][i] == -1
                continue
            lost += 1
            j = ev["object"][i]
            assert ro.kind[j] == ev["object_type"][i]
            placed = (ob["object"] == j) & (ob["step"] == FAIL_STEP) & (ob["kind"] == trial.PLACED)
            if supply == "respawn":      # reappears at once at a random free place
                assert placed.sum() == 1 and ro.on_floor[FAIL_STEP - 1, b, j]
            else:                        # leaves the arena; its slot is free for a new object
                assert not placed.any() and not ro.on_floor[FAIL_STEP - 1, b, j]
        # Not a delivery: the count is the arrivals with an object.
        arrive = ev["kind"] == trial.ARRIVE
        assert sum(rec.delivered) == np.count_nonzero(arrive & (ev["object_type"] > 0))
        if supply == "respawn":          # the paper's constant count of objects per type holds
            held = np.zeros((ro.steps.size, M), bool)
            for t in range(ro.steps.size):
                c = ro.carried[t, b][ro.carrying[t, b] > 0]
                held[t, c] = True
            for k in (1, 2):
                of_k = ro.kind == k
                assert ((ro.on_floor[:, b] | held)[:, of_k].sum(axis=1) == model.n_objects[k - 1]).all()
    assert lost > 0, "no robot failed while carrying: the scene tests nothing"


def test_a_robot_that_joins_rests_then_leaves_with_the_initial_p1(scene):
    _, model, ro = scene
    p0 = model.cfg.algorithm.leave.p_initial
    left = 0
    for b, rec in enumerate(ro.records):
        ev = rec.events
        for r in range(20, 26):
            mine = np.flatnonzero(ev["robot"] == r)
            assert ev["kind"][mine[0]] == trial.JOIN and ev["step"][mine[0]] == JOIN_STEP   # nothing before it
            assert (ro.phase[:JOIN_STEP - 1, b, r] == INACTIVE).all() and ro.phase[JOIN_STEP - 1, b, r] == RESTING
            assert np.hypot(*ro.pos[JOIN_STEP - 1, b, r]) < model.cfg.arena.nest_radius
            if mine.size > 1:
                assert ev["kind"][mine[1]] == trial.LEAVE and ev["p1"][mine[1]] == p0
                left += 1
        rb = rec.robots
        assert list(rb["robot"]) == list(range(26))    # every robot of the pool takes part here
        np.testing.assert_array_equal(rb["joined_s"], [np.nan] * 20 + [40.0] * 6)
        failed = ev["robot"][_events(rec, trial.FAIL)]
        np.testing.assert_array_equal(np.flatnonzero(~np.isnan(rb["failed_s"])), np.sort(failed))
        assert (rb["failed_s"][failed] == 20.0).all()
    assert left > 0


def test_a_robot_never_active_is_left_out_of_the_robots_table():
    model = Model.from_config(compose_config("+experiment=set1", "swarm.robots=30", "swarm.schedule=[[0,10],[5,20],[10,4]]",
                                             "timing.duration=20", "timing.search_time=5"))
    rec = trial.run(model, [0])[0]
    assert list(rec.robots["robot"]) == list(range(20))
    tr = rec.trajectories
    never = tr["robot"] >= 20
    assert (tr["phase"][never] == INACTIVE).all() and (tr["phase"][~never] != INACTIVE).any()
    assert not np.isin(rec.events["robot"], np.arange(20, 30)).any()


def test_the_failing_robots_come_from_a_stream_of_their_own():
    """Two group schedules that fail different robots leave the other streams alone: the robots'
    capabilities, start and the objects' first layout are the same, and so is everything before
    the first change."""
    a, b = (Model.from_config(compose_config("+experiment=set1", "swarm.robots=15", f"swarm.schedule=[[0,15],[{t},5]]",
                                             "timing.duration=30")) for t in (10, 20))
    ra, rb = trial.run(a, [4])[0], trial.run(b, [4])[0]
    for col in ("capability_1", "capability_2"):
        np.testing.assert_array_equal(ra.robots[col], rb.robots[col])
    early = lambda r: r.events["step"] < 100
    for col in ("robot", "step", "kind", "x", "y"):
        np.testing.assert_array_equal(ra.events[col][early(ra)], rb.events[col][early(rb)])
    unscheduled = trial.run(Model.from_config(compose_config("+experiment=set1", "timing.duration=30")), [4])[0]
    np.testing.assert_array_equal(unscheduled.events["x"][early(unscheduled)], ra.events["x"][early(ra)])


# -- the supply schedule, from the objects table ----------------------------------------------------

UNCAPPED = ("+experiment=set1", "supply=rate", "supply.initial=0", "swarm.objects=[100,100]")


def _placed_steps(rec, k=None):
    ob = rec.objects
    sel = (ob["kind"] == trial.PLACED) & (ob["step"] > 0)
    if k is not None:
        sel &= ob["object_type"] == k
    return ob["step"][sel]


def test_the_rate_changes_at_the_scheduled_step_not_before_or_after():
    """Rate 0, then 3 per second per type from 10 s to 11 s, then 0: appearances exactly in steps
    101..110 (the steps that start at or after 10 s and before 11 s), and in the first and last of
    them in some trial (missing a given step in all 20 trials has probability e^-12)."""
    model = Model.from_config(compose_config(*UNCAPPED, "supply.schedule=[[0,0.0],[10,3.0],[11,0.0]]", "timing.duration=20"))
    steps = np.concatenate([_placed_steps(r) for r in trial.run(model, range(20))])
    assert steps.min() == 101 and steps.max() == 110, (steps.min(), steps.max())


def _gof(counts, lam):
    """p-value of a chi-square fit of counts to Poisson(lam), bins 0..q-1 and q+ (expected >= 5 each)."""
    q = int(max(1, stats.poisson.ppf(0.8, lam)))
    observed = np.array([(counts == i).sum() for i in range(q)] + [(counts >= q).sum()])
    pmf = stats.poisson.pmf(np.arange(q), lam)
    return stats.chisquare(observed, counts.size * np.append(pmf, 1 - pmf.sum())).pvalue


def test_scheduled_appearances_fit_poisson_in_every_phase():
    """Windows of 5 s: within each phase of the schedule, each type's appearances per window fit
    Poisson(rate x 5 s); the test has power (a phase's counts reject the neighbouring rate)."""
    sched = [[0, 0.2], [30, [0.05, 0.5]], [60, 0.1]]
    model = Model.from_config(compose_config(*UNCAPPED, f"supply.schedule={json.dumps(sched).replace(' ', '')}",
                                             "timing.duration=90"))
    recs = trial.run(model, range(20))
    per, n_win = 50, 18
    rates = {1: [0.2] * 6 + [0.05] * 6 + [0.1] * 6, 2: [0.2] * 6 + [0.5] * 6 + [0.1] * 6}
    for k in (1, 2):
        counts = np.stack([np.bincount((_placed_steps(r, k) - 1) // per, minlength=n_win) for r in recs])   # (20, 18)
        for phase in range(3):
            c = counts[:, 6 * phase:6 * (phase + 1)].ravel()
            lam = rates[k][6 * phase] * 5.0
            assert _gof(c, lam) > 1e-3, (k, phase, c.mean(), lam)
    c = np.stack([np.bincount((_placed_steps(r, 2) - 1) // per, minlength=n_win) for r in recs])[:, 6:12].ravel()
    assert _gof(c, 0.2 * 5.0) < 1e-3


# -- a trial alone equals the same trial in a mixed batch -------------------------------------------

def test_scheduled_trials_are_the_same_alone_and_in_a_mixed_batch():
    a = Model.from_config(compose_config("+experiment=set2", "supply=rate", "swarm.robots=20", "timing.duration=40",
                                         "supply.schedule=[[0,0.3],[15,[0.0,1.0]]]", "swarm.schedule=[[0,12],[10,4],[25,12]]"))
    b = Model.from_config(compose_config("+experiment=set2", "supply=rate", "swarm.robots=20", "timing.duration=40",
                                         "supply.rate=[0.1,0.2]", "swarm.schedule=[[0,20],[30,2]]"))
    assert a.shape_key() == b.shape_key()          # the schedules' entries do not split a batch
    mixed = trial.run([b, a, b, a], [1, 2, 3, 4])
    for m, s, rec in zip([b, a, b, a], [1, 2, 3, 4], mixed):
        alone = trial.run(m, [s])[0]
        for table in ("robots", "events", "trajectories", "objects", "nest"):
            x, y = getattr(alone, table), getattr(rec, table)
            assert list(x) == list(y)
            for col in x:
                assert np.array_equal(x[col], y[col], equal_nan=np.asarray(x[col]).dtype.kind == "f"), (s, table, col)
    kinds = set(np.concatenate([r.events["kind"] for r in mixed]).tolist())
    assert {trial.FAIL, trial.JOIN} <= kinds


def test_whether_the_group_changes_is_part_of_the_shape_key():
    plain = Model.from_config(compose_config("+experiment=set1", "swarm.robots=20"))
    changing = Model.from_config(compose_config("+experiment=set1", "swarm.robots=20", "swarm.schedule=[[0,20]]"))
    assert plain.shape_key() != changing.shape_key()
    fixed = Model.from_config(compose_config("+experiment=set1", "algorithm.leave.rule=fixed"))
    scheduled = Model.from_config(compose_config("+experiment=set1", "algorithm.leave.rule=fixed",
                                                 "algorithm.leave.schedule=[[0,0.01],[60,0.05]]"))
    assert fixed.shape_key() == scheduled.shape_key()


# -- the P1 schedule ------------------------------------------------------------------------------

def test_a_fixed_p1_follows_its_schedule():
    model = Model.from_config(compose_config("+experiment=set1", "algorithm.leave.rule=fixed",
                                             "algorithm.leave.schedule=[[0,0.0],[60,0.08],[120,0.0]]"))
    for rec in trial.run(model, [0, 1]):
        ev = rec.events
        leave = ev["kind"] == trial.LEAVE
        # P1 = 0 outside [60 s, 120 s): nobody leaves then; every event carries the P1 of its step.
        assert leave.any() and (ev["step"][leave] > 600).all() and (ev["step"][leave] <= 1200).all()
        expect = np.where((ev["step"] > 600) & (ev["step"] <= 1200), 0.08, 0.0)
        # An event at the end of step 1200 (arrive, timeout) happens before the change.
        expect[(ev["step"] == 1200)] = 0.08
        np.testing.assert_array_equal(ev["p1"], expect)
        assert (rec.robots["p1_initial"] == 0.0).all() and (rec.robots["p1_final"] == 0.0).all()


# -- validation: one line naming the key, the value and the rule ------------------------------------

BAD = [
    (("supply=rate", "supply.schedule=[[5,0.1]]"), "supply.schedule[0][0]", "first entry must be at t = 0"),
    (("supply=rate", "supply.schedule=[[0,0.1],[50,0.2],[40,0.1]]"), "supply.schedule[2][0]", "times must increase"),
    (("supply=rate", "supply.schedule=[[0,0.1],[180,0.2]]"), "supply.schedule[1][0]", "< timing.duration"),
    (("supply=rate", "supply.schedule=[[0,0.1],[20,-0.2]]"), "supply.schedule[1][1]", ">= 0"),
    (("supply=rate", "supply.schedule=[[0,0.1],[20,[0.1,-1]]]"), "supply.schedule[1][1][1]", ">= 0"),
    (("supply=rate", "supply.schedule=[[0,0.1],[20.01,0.2],[20.02,0.3]]"), "supply.schedule[2][0]", "control step"),
    (("supply=rate", "supply.schedule=[[0,0.1,3]]"), "supply.schedule[0]", "entry [t, value]"),
    (("supply=rate", "supply.schedule=[]"), "supply.schedule", "non-empty list"),
    (("supply.schedule=[[0,0.1]]",), "supply.schedule", "only to supply=rate"),
    (("supply=rate", "supply.rate=0.2", "supply.schedule=[[0,0.1]]"), "supply.schedule", "not both"),
    (("swarm.schedule=[[0,16]]",), "swarm.schedule[0][1]", "<= swarm.robots (15)"),
    (("swarm.schedule=[[0,10],[20,-1]]",), "swarm.schedule[1][1]", "non-negative integer"),
    (("swarm.schedule=[[0,10],[20,5],[40,12]]",), "swarm.schedule[2]", "never active"),
    (("swarm.schedule=[[1,10]]",), "swarm.schedule[0][0]", "first entry must be at t = 0"),
    (("swarm.schedule=[[0,10],[200,5]]",), "swarm.schedule[1][0]", "< timing.duration"),
    (("algorithm.leave.schedule=[[0,0.01]]",), "algorithm.leave.schedule", "rule=fixed"),
    (("algorithm.leave.rule=fixed", "algorithm.leave.schedule=[[0,0.01],[30,1.5]]"), "algorithm.leave.schedule[1][1]",
     "probability"),
    (("algorithm=threshold", "algorithm.leave.rule=fixed", "algorithm.leave.schedule=[[0,0.01]]"), "algorithm.leave.schedule",
     "no P1"),
]


@pytest.mark.parametrize("overrides, key, rule", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_schedules_name_key_value_and_rule(overrides, key, rule):
    with pytest.raises(ConfigError) as e:
        compose_config("+experiment=set1", *overrides)
    assert e.value.key == key and rule in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_bad_schedule_on_the_command_line_writes_nothing(tmp_path):
    root = tmp_path / "store"
    res = run_forage("+experiment=set1", "swarm.schedule=[[0,10],[20,5],[40,12]]", "-m", "seed=range(2)",
                     f"store.root={root}", cwd=tmp_path, check=False)
    assert res.returncode != 0 and "swarm.schedule[2]" in res.stderr and "never active" in res.stderr, res.stderr[-2000:]
    assert not root.exists() or not any(root.rglob("*.parquet"))


def test_schedules_unset_are_left_out_of_the_stored_config_and_set_ones_kept():
    d = model_dict(compose_config("+experiment=set1", "supply=rate", "supply.rate=0.1"))
    assert "schedule" not in d["supply"] and "schedule" not in d["swarm"] and "schedule" not in d["algorithm"]["leave"]
    d = model_dict(compose_config("+experiment=set1", "supply=rate", "supply.schedule=[[0,1],[60,[0,2]]]",
                                  "swarm.schedule=[[0,15],[30,3]]"))
    assert d["supply"]["schedule"] == [[0.0, 1.0], [60.0, [0.0, 2.0]]] and d["supply"]["rate"] is None
    assert d["swarm"]["schedule"] == [[0.0, 15], [30.0, 3]]
    # Integers are the run of the same floats.
    assert config_hash(compose_config("+experiment=set1", "swarm.schedule=[[0,15],[30,3]]")) == \
        config_hash(compose_config("+experiment=set1", "swarm.schedule=[[0.0,15],[30.0,3]]"))


# -- the command line (issue 27, point 8) -----------------------------------------------------------

CLI = {
    "set1": "+experiment=set1",
    "set2": "+experiment=set2",
    "threshold": "+experiment=set1 algorithm=threshold",
    "set2-threshold": "+experiment=set2 algorithm=threshold algorithm.pickup=null",
}


@pytest.mark.parametrize("name", CLI)
def test_schedules_run_from_the_command_line(tmp_path, name):
    """The issue's command, shortened (60 s, changes at 20, 30, 40 s), for every algorithm."""
    root = tmp_path / "store"
    cmd = (f"{CLI[name]} supply=rate supply.initial=0 'supply.schedule=[[0,0.25],[20,0.01],[40,0.25]]' "
           f"'swarm.schedule=[[0,15],[30,40]]' swarm.robots=40 timing.duration=60 -m 'seed=range(2)' store.root={root}")
    run_forage(*shlex.split(cmd), cwd=tmp_path)     # as a shell splits it
    stored = store.read(root, "runs", strict=True)
    assert len(stored) == 2
    for c in stored["config"]:
        cfg = json.loads(c)
        assert cfg["supply"]["schedule"] == [[0.0, 0.25], [20.0, 0.01], [40.0, 0.25]] and cfg["supply"]["rate"] is None
        assert cfg["swarm"]["schedule"] == [[0.0, 15], [30.0, 40]]
    robots = store.read(root, "robots", strict=True)
    assert len(robots) == 80 and (robots["joined_s"] == 30.0).sum() == 50 and robots["failed_s"].isna().all()
    events = store.read(root, "events", strict=True)
    assert (events["kind"] == "join").sum() == 50
    tr = store.read(root, "trajectories", strict=True)
    inactive = tr["phase"] == "inactive"
    # 25 robots of each run wait until 30 s: inactive in the samples at t < 30 s, none after.
    assert inactive.sum() == 2 * 25 * 30 and not inactive[tr["t"] >= 30.0 - 1e-9].any()


# -- docs/queries.md: deliveries per minute under a schedule ----------------------------------------

def test_the_recipe_gives_deliveries_per_window_with_the_changes(tmp_path, repo):
    root = tmp_path / "store"
    cfgs = [compose_config("+experiment=set1", "supply=rate", "supply.initial=0", "supply.schedule=[[0,0.25],[40,0.01],[80,0.25]]",
                           "swarm.schedule=[[0,15],[60,40]]", "swarm.robots=40", "timing.duration=120", f"seed={s}",
                           f"store.root={root}") for s in (0, 1)]
    assert all(o.status == "done" for o in runs.execute(cfgs))
    text = (repo / "docs" / "queries.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", text.split("## Deliveries per minute", 1)[1], re.S)
    ns: dict = {}
    exec(compile(block.replace('"outputs/store"', repr(str(root))), "docs/queries.md", "exec"), ns)
    d = ns["deliveries"]
    assert ns["changes"] == [40.0, 60.0, 80.0]
    assert list(d.index) == [0.0, 40.0, 60.0, 80.0] and d["change"].tolist() == [False, True, True, True]
    # The windows add up to the runs' deliveries.
    total = store.read(root, "runs")[["delivered_1", "delivered_2"]].sum(axis=1).mean()
    widths = np.diff(list(d.index) + [120.0])
    assert (d["per_minute"] * widths / 60.0).sum() == pytest.approx(total)
