"""Response thresholds and the nest's energy (docs/model.md sec. 6): scenes and replays.

- Scenes: robots with hand-set thresholds in a nest whose energy falls by a known amount per
  step leave exactly at the first step whose deficit exceeds their threshold (below and at it,
  they stay).
- The nest's energy, robots out and objects on the floor are recomputed from the event and
  object logs and the configured costs by a plain loop, for every algorithm.
- Every leave decision (and every decision not to leave) of the step and sigmoid responses is
  replayed against the energy at the start of its step, the robot's threshold and the run's own
  leave uniforms; learnt thresholds are replayed from the robots' phases.
"""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from forage import policies, trial
from forage.config import ConfigError, config_hash, from_dict, model_dict
from forage.model import Model
from forage.state import RESTING
from test_efficiency import nest_from_events   # the obvious nest energy: a plain loop over the event log

KINDS = {name: i for i, name in enumerate(trial.EVENT_KINDS)}
SHORT = ("timing.duration=30", "timing.search_time=10")
EVERY_STEP = ("record.every=0.1",)


def run(compose, *overrides, seeds=range(4)):
    model = Model.from_config(compose(*overrides))
    return model, trial.run(model, list(seeds))


# ---------------------------------------------------------------------------------------------
# Scenes


def test_a_robot_leaves_at_the_first_step_its_deficit_exceeds_its_threshold(compose, monkeypatch):
    """Four robots resting in a nest whose energy falls by exactly 0.25 a step (dt = 0.125 s,
    0.5 energy per robot-second in and out of the nest: the costs do not change as robots
    leave), so the deficit at the start of step t is 0.25 (t - 1). A robot with threshold theta
    stays while the deficit is below it and at it, and leaves at the first step above it.
    Catches: >= for >, the energy after the step instead of before it, a lost cost term."""
    thetas = np.array([0.75, 1.0, 1.25, 3.0])
    init = trial.init

    def placed(models, streams, arenas):
        st, objs = init(models, streams, arenas)
        st.threshold[:] = np.tile(thetas, st.n_trials)
        return st, objs

    monkeypatch.setattr(trial, "init", placed)
    _, recs = run(compose, "+experiment=set1", "algorithm=threshold", "swarm.robots=4", "timing.dt=0.125",
                  "timing.duration=5", "timing.search_time=2.5", "record.every=0.125", "nest.cost_resting=0.5",
                  "nest.cost_out=0.5", "nest.energy_initial=10", seeds=range(3))
    for rec in recs:
        ev = rec.events
        first = {int(r): int(ev["step"][(ev["kind"] == KINDS["leave"]) & (ev["robot"] == r)].min()) for r in range(4)}
        deficit = 10 - rec.nest["energy"]              # at the end of step k: the start of step k + 1
        for r, theta in enumerate(thetas):
            t = first[r]
            assert deficit[t - 1] > theta                                   # above: leaves
            assert deficit[t - 2] == theta or deficit[t - 2] < theta        # at or below: stayed
        assert [first[r] for r in range(4)] == [5, 6, 7, 14]
        # The threshold travels with the events (no learning: the drawn value).
        np.testing.assert_array_equal(ev["threshold"], thetas[ev["robot"]])


def test_no_stimulus_no_response(compose):
    """With a nest that never loses energy (no costs) the deficit stays 0: under the step and
    the sigmoid response no robot ever leaves, whatever its threshold (0 included)."""
    for response in ("step", "sigmoid"):
        _, recs = run(compose, "+experiment=set1", "algorithm=threshold", f"algorithm.threshold.response={response}",
                      "algorithm.threshold.range=[0,1]", "nest.cost_resting=0", "nest.cost_out=0", *SHORT)
        for rec in recs:
            assert not (rec.events["kind"] == KINDS["leave"]).any()
            np.testing.assert_array_equal(rec.nest["energy"], 10.0)


def test_response_probability_edges():
    p = policies.response_probability
    assert p(0.0, 1.0, 2) == 0 and p(0.0, 0.0, 2) == 0           # no stimulus
    assert p(1.0, 0.0, 2) == 1                                    # zero threshold under stimulus
    assert p(2.0, 2.0, 5) == 0.5                                  # at the threshold: one half
    np.testing.assert_allclose(p(np.array([1.0, 3.0]), 2.0, 2), [1 / 5, 9 / 13])
    assert p(1e-300, 1.0, 50) == 0 and p(1.0, 1e-300, 50) == 1    # no overflow, no 0/0


# ---------------------------------------------------------------------------------------------
# The nest's energy, recomputed from the logs


def recompute_nest(model: Model, rec):
    """(energy, robots out, objects on the floor) at the end of every step 0..T from the event and
    object logs: the energy by the plain loop of tests/test_efficiency.py (``nest_from_events``),
    a robot leaving at step a and arriving at step b out at the end of steps a..b-1, the floor
    from the placements and pick-ups."""
    T = model.n_steps
    ev = pd.DataFrame(rec.events).assign(kind=lambda d: np.asarray(trial.EVENT_KINDS)[d["kind"]])
    energy = [e for _, e in nest_from_events(ev, model.n_robots, T, model.cfg.timing.dt, model.cfg.nest, 1)]
    change, floor_change = np.zeros(T + 1, int), np.zeros(T + 1, int)
    np.add.at(change, ev["step"][ev["kind"] == "leave"], 1)
    np.add.at(change, ev["step"][ev["kind"] == "arrive"], -1)
    ob = rec.objects
    np.add.at(floor_change, ob["step"], np.where(ob["kind"] == trial.PLACED, 1, -1))
    return np.array(energy), np.cumsum(change), np.cumsum(floor_change)


@pytest.mark.parametrize("overrides", [
    ("+experiment=set1",), ("+experiment=set2",), ("+experiment=set1", "supply=rate", "supply.rate=0.2", "supply.initial=3"),
    ("+experiment=set1", "algorithm=threshold"), ("+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true"),
    ("+experiment=set1", "algorithm=threshold", "algorithm.threshold.response=sigmoid", "nest.energy_per_item=2.5",
     "nest.cost_out=0.05"),
], ids=["set1", "set2", "rate", "step", "learn", "sigmoid"])
def test_the_nest_table_equals_the_energy_recomputed_from_the_logs(compose, overrides):
    model, recs = run(compose, *overrides, *SHORT, "record.every=0.5")
    every = model.record_every
    for rec in recs:
        energy, out, floor = recompute_nest(model, rec)
        steps = rec.nest["step"]
        np.testing.assert_array_equal(steps, np.arange(0, model.n_steps + 1, every))
        np.testing.assert_allclose(rec.nest["energy"], energy[steps], rtol=0, atol=1e-9)  # summed in another order
        np.testing.assert_array_equal(rec.nest["robots_out"], out[steps])
        np.testing.assert_array_equal(rec.nest["on_floor"], floor[steps])
        # The robots out agree with the recorded phases.
        phase = rec.trajectories["phase"].reshape(len(steps), -1)
        np.testing.assert_array_equal(rec.nest["robots_out"], (phase != RESTING).sum(axis=1))
        assert energy[-1] == pytest.approx(model.cfg.nest.energy_initial + model.cfg.nest.energy_per_item * sum(rec.delivered)
                                           - model.cfg.timing.dt * (model.cfg.nest.cost_resting * (model.n_robots * model.n_steps - out[1:].sum())
                                                                    + model.cfg.nest.cost_out * out[1:].sum()))


# ---------------------------------------------------------------------------------------------
# Every decision replayed


def leave_uniforms(model: Model, seeds):
    """(T, B, N) the leave uniform of every step, robot and trial, from the run's own stream."""
    streams = trial._Streams(seeds, model.n_robots, model.n_steps)
    u = streams.block_draws(model.n_steps)[:, trial.U_LEAVE]
    return u.reshape(model.n_steps, len(seeds), model.n_robots)


def replay_decisions(model: Model, recs, seeds, decide):
    """For every step t and trial: the robots resting at its start that ``decide`` sends out,
    against the leave events of step t. Needs a sample at every step (record.every = dt)."""
    N, T = model.n_robots, model.n_steps
    u = leave_uniforms(model, seeds)
    e0 = model.cfg.nest.energy_initial
    checked = left = 0
    for b, rec in enumerate(recs):
        tr = rec.trajectories
        phase = tr["phase"].reshape(T + 1, N)
        theta = tr["threshold"].reshape(T + 1, N)
        energy = rec.nest["energy"]
        ev = rec.events
        leaves = ev["kind"] == KINDS["leave"]
        for t in range(1, T + 1):
            resting = phase[t - 1] == RESTING
            s = max(0.0, e0 - energy[t - 1])
            want = np.flatnonzero(resting & decide(s, theta[t - 1], u[t - 1, b]))
            got = np.sort(ev["robot"][leaves & (ev["step"] == t)])
            np.testing.assert_array_equal(got, want, err_msg=f"seed {seeds[b]} step {t}")
            # The event carries the threshold the decision used.
            np.testing.assert_array_equal(ev["threshold"][leaves & (ev["step"] == t)], theta[t - 1][got])
            checked += int(resting.sum())
            left += got.size
    return checked, left


@pytest.mark.parametrize("learn", [False, True], ids=["fixed", "learning"])
def test_every_leave_of_the_step_response_is_replayed_against_the_energy_at_its_step(compose, learn):
    seeds = list(range(3))
    model, recs = run(compose, "+experiment=set1", "algorithm=threshold", f"algorithm.threshold.learn={learn}",
                      "timing.duration=60", "timing.search_time=10", *EVERY_STEP, seeds=seeds)
    checked, left = replay_decisions(model, recs, seeds, lambda s, theta, u: s > theta)
    assert left > 10 and checked > 10 * left   # both outcomes occurred, many times


def test_every_decision_of_the_sigmoid_response_is_replayed_with_its_uniform(compose):
    seeds = list(range(3))
    n = 3.0
    model, recs = run(compose, "+experiment=set1", "algorithm=threshold", "algorithm.threshold.response=sigmoid",
                      f"algorithm.threshold.steepness={n}", *SHORT, *EVERY_STEP, seeds=seeds)

    def sigmoid(s, theta, u):
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.where(theta > 0, s ** n / (s ** n + theta ** n), 1.0) if s > 0 else np.zeros_like(theta)
        return u < p

    checked, left = replay_decisions(model, recs, seeds, sigmoid)
    assert left > 10 and checked > 10 * left


def test_learnt_thresholds_follow_time_out_and_time_resting(compose):
    """Theraulaz et al.: theta falls by xi per second out, rises by phi per second resting,
    within the bounds; replayed by a plain loop from the recorded phases."""
    xi, phi, lo, hi = 1.0, 0.1, 0.5, 3.0
    model, recs = run(compose, "+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true",
                      f"algorithm.threshold.xi={xi}", f"algorithm.threshold.phi={phi}", "algorithm.threshold.range=[0.5,2.5]",
                      f"algorithm.threshold.bounds=[{lo},{hi}]", "nest.cost_resting=0.05", *SHORT, *EVERY_STEP)
    dt, N, T = model.cfg.timing.dt, model.n_robots, model.n_steps
    hit_bounds = set()
    for rec in recs:
        phase = rec.trajectories["phase"].reshape(T + 1, N)
        theta = rec.trajectories["threshold"].reshape(T + 1, N)
        np.testing.assert_array_equal(theta[0], rec.robots["threshold"])
        np.testing.assert_array_equal(theta[-1], rec.robots["threshold_final"])
        for i in range(N):
            th = theta[0, i]
            for t in range(1, T + 1):
                th = min(hi, max(lo, th + (-xi if phase[t, i] != RESTING else phi) * dt))
                hit_bounds |= {b for b, v in (("lo", lo), ("hi", hi)) if th == v}
                assert theta[t, i] == pytest.approx(th, abs=1e-9)
            # policies.replay_thresholds: the simulator's values, bit for bit.
            assert policies.replay_thresholds(theta[0, i], phase[1:, i] != RESTING, dt, xi, phi, lo, hi) == theta[1:, i].tolist()
    assert hit_bounds == {"lo", "hi"}


def test_thresholds_are_drawn_from_their_own_stream(compose):
    """The thresholds come from the fifth child of the trial's SeedSequence, uniform in the range;
    the capabilities (first child) are those of the same seed under the original algorithm."""
    model, recs = run(compose, "+experiment=set1", "algorithm=threshold", "algorithm.threshold.range=[0.5,2]", *SHORT)
    _, plain = run(compose, "+experiment=set1", *SHORT)
    for seed, (rec, ref) in enumerate(zip(recs, plain)):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed).spawn(5)[4]))
        np.testing.assert_array_equal(rec.robots["threshold"], rng.uniform(0.5, 2.0, size=model.n_robots))
        np.testing.assert_array_equal(rec.robots["capability_1"], ref.robots["capability_1"])
        assert np.isnan(rec.robots["p1_initial"]).all() and np.isnan(rec.trajectories["p1"]).all()


def test_a_trial_is_the_same_alone_or_in_a_mixed_batch(compose):
    """Thresholds and the nest per trial: a threshold trial's records do not depend on its batch."""
    a = Model.from_config(compose("+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true", *SHORT))
    b = Model.from_config(compose("+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true",
                                  "nest.cost_out=0.1", "algorithm.threshold.range=[1,2]", *SHORT))
    mixed = trial.run([a, b, a], [5, 6, 7])
    for model, seed, rec in zip([a, b, a], [5, 6, 7], mixed):
        alone = trial.run(model, [seed])[0]
        for table in ("robots", "events", "trajectories", "nest"):
            for col, v in getattr(alone, table).items():
                np.testing.assert_array_equal(getattr(rec, table)[col], v, err_msg=f"{table}.{col}")


# ---------------------------------------------------------------------------------------------
# Configuration


def test_existing_configs_keep_their_run_ids(compose):
    """The nest at its defaults and an unset algorithm.threshold stay out of the run id."""
    cfg = compose("+experiment=set1")
    assert config_hash(cfg) == config_hash(compose("+experiment=set1", "nest.cost_out=0.02"))
    assert config_hash(cfg) != config_hash(compose("+experiment=set1", "nest.cost_out=0.03"))
    d = model_dict(cfg)
    assert "nest" not in d and "threshold" not in d["algorithm"]
    d = model_dict(compose("+experiment=set1", "algorithm=threshold"))
    assert d["algorithm"]["threshold"]["response"] == "step" and "nest" not in d


@pytest.mark.parametrize("overrides,key,rule", [
    (("algorithm=threshold", "algorithm.threshold.range=[2,1]"), "algorithm.threshold.range", "low must be <= high"),
    (("algorithm=threshold", "algorithm.threshold.range=[-1,1]"), "algorithm.threshold.range[0]", "must be >= 0"),
    (("algorithm=threshold", "algorithm.threshold.steepness=0"), "algorithm.threshold.steepness", "must be > 0"),
    (("algorithm=threshold", "algorithm.threshold.xi=-1"), "algorithm.threshold.xi", "must be >= 0"),
    (("algorithm=threshold", "algorithm.threshold.bounds=[1,2]"), "algorithm.threshold.bounds", "must contain"),
    (("algorithm=threshold", "algorithm.threshold.response=nope"), "algorithm.threshold.response", "leave policy"),
    (("algorithm=threshold", "algorithm.threshold.response=json:dumps"), "algorithm.threshold.response", "4 arguments"),
    (("nest.cost_out=-1",), "nest.cost_out", "must be >= 0"),
])
def test_bad_threshold_and_nest_values_are_named(compose, overrides, key, rule):
    with pytest.raises(ConfigError) as err:
        compose("+experiment=set1", *overrides)
    assert err.value.key == key and rule in err.value.rule, str(err.value)


def test_thresholds_on_another_algorithm_are_named():
    d = model_dict(from_dict({"algorithm": {"name": "original"}}))
    d["algorithm"]["threshold"] = {"learn": True}
    with pytest.raises(ConfigError) as err:
        from_dict(d)
    assert err.value.key == "algorithm.threshold" and "apply only to algorithm=threshold" in err.value.rule


# ---------------------------------------------------------------------------------------------
# From the command line to the store


def test_the_threshold_sweep_writes_the_nest_table(forage_cli, tmp_path, quiet):
    """The issue's command, reduced (3 seeds, 30 s): the runs, their thresholds and the nest
    table are in the store, and the stored energy is the one recomputed from the stored events;
    a run of the modified algorithm in the same store reads its threshold columns as null; Set II's
    environment runs with thresholds once its pick-up probabilities are dropped."""
    from forage import store

    root = tmp_path / "store"
    res = forage_cli("+experiment=set1", "algorithm=threshold", "-m", "seed=range(3)", *SHORT, f"store.root={root}",
                     cwd=tmp_path)
    quiet(res, tmp_path)
    forage_cli("+experiment=set2", *SHORT, f"store.root={root}", cwd=tmp_path)
    bad = forage_cli("+experiment=set2", "algorithm=threshold", *SHORT, f"store.root={root}", cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "algorithm.pickup=null" in bad.stderr
    forage_cli("+experiment=set2", "algorithm=threshold", "algorithm.pickup=null", "timing.duration=30",
               "timing.search_time=10", f"store.root={root}", cwd=tmp_path)
    runs = store.read(root, "runs").set_index("run_id")
    nest = store.read(root, "nest")
    assert sorted(runs.algorithm) == ["modified", "threshold", "threshold", "threshold", "threshold"]
    assert set(nest.run_id) == set(runs.index)
    assert list(nest.columns[:8]) == ["run_id", "seed", "step", "t", "energy", "robots_out", "on_floor", "experiment"]
    robots = store.read(root, "robots")
    events = store.read(root, "events")
    for rid, run in runs.iterrows():
        rb, ev = robots[robots.run_id == rid], events[events.run_id == rid].sort_values("seq")
        ne = nest[nest.run_id == rid].sort_values("step")
        if run.algorithm == "modified":
            assert rb.threshold.isna().all() and ev.threshold.isna().all()
            continue
        assert rb.threshold.between(0, 4).all() and rb.p1_initial.isna().all()
        np.testing.assert_array_equal(rb.threshold, rb.threshold_final)          # no learning
        np.testing.assert_array_equal(ev.threshold.to_numpy(), rb.set_index("robot").threshold[ev.robot].to_numpy())
        # The energy from the stored events by a plain loop (docs/model.md sec. 6.1).
        cfg = from_dict(json.loads(run.config))
        dt = cfg.timing.dt
        assert cfg.swarm.robots == 15
        want = nest_from_events(ev, cfg.swarm.robots, int(run.n_steps), dt, cfg.nest, round(cfg.record.every / dt))
        np.testing.assert_allclose(ne.energy.to_numpy(), [e for _, e in want], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ne.t.to_numpy(), ne.step.to_numpy() * dt)
