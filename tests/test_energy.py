"""One energy accounting (forage.measures.Costs, energy, active_robot_seconds; docs/analysis.md,
"One energy accounting"): the nest's energy computed from the event log and the group's schedule
equals the nest the simulator charged, step for step, in a run whose group and supply change."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from forage import measures, trial
from forage.config import model_dict
from forage.model import Model
from pipelines.analyses import efficiency

SCHEDULED = ("+experiment=set1", "supply=rate", "supply.schedule=[[0,0.2],[30,0.01]]", "swarm.robots=30",
             "swarm.schedule=[[0,20],[20.05,8],[40,14]]", "timing.duration=60", "record.every=0.5")


def _run(compose, costs: measures.Costs, *extra):
    cfg = compose(*SCHEDULED, *costs.nest_overrides(), *extra)
    model = Model.from_config(cfg)
    rec = trial.run(model, [3])[0]
    kinds = np.asarray(trial.EVENT_KINDS + trial.CHANGE_KINDS)
    ev = pd.DataFrame(rec.events).assign(run_id="r", kind=lambda d: kinds[d["kind"]])
    ev["seq"] = np.arange(len(ev))
    nest = pd.DataFrame(rec.nest).assign(t=lambda d: d["step"] * cfg.timing.dt)
    return cfg, ev, nest, rec


@pytest.mark.parametrize("name", sorted(measures.ACCOUNTINGS))
@pytest.mark.parametrize("extra", [(), ("algorithm=threshold",)])
def test_the_energy_from_the_event_log_is_the_nest_the_simulator_charged(compose, name, extra):
    costs = measures.ACCOUNTINGS[name]
    cfg, ev, nest, rec = _run(compose, costs, *extra)
    assert (ev["kind"] == "fail").any() and (ev["kind"] == "join").any()
    dt = cfg.timing.dt
    reads = measures.from_events(ev, pd.Series([rec.n_steps], index=["r"]), pd.Series([dt], index=["r"]),
                                 until=list(nest["t"]))
    got = efficiency.with_energy(reads, costs, configs=pd.Series({"r": model_dict(cfg)}))
    # The nest charges a robot from the step it leaves in, the event log from the step after, and
    # the nest charges a robot's failing step, the event log cuts its trip there: each robot out at
    # a sample, and each that failed out before it, is one step of (c_o - c_r) dearer in the nest
    # (forage.measures, docstring).
    trips = ev[ev["kind"].isin(list(measures.STAGE))]
    fails = ev[ev["kind"] == "fail"]
    out_at_fail = [int((trips["robot"] == r).loc[trips.index < i].sum() % 3 != 0) for i, r in fails["robot"].items()]
    failed_out = np.array([sum(o for o, s in zip(out_at_fail, fails["step"]) if s <= k) for k in nest["step"]])
    want = nest["energy"].to_numpy() - cfg.nest.energy_initial
    bound = (costs.cost_out - costs.cost_resting) * dt * (nest["robots_out"].to_numpy() + failed_out)
    np.testing.assert_allclose(got["energy"].to_numpy() - want, bound, atol=1e-9)
    # the changes at the ends of steps 201 (ceil(200.5)) and 400
    assert got["active_robot_seconds"].iat[-1] == pytest.approx(dt * (20 * 201 + 8 * 199 + 14 * 200))


def test_active_robot_seconds_follow_the_change_steps():
    c = {"timing": {"dt": 0.1, "duration": 100.0}, "swarm": {"robots": 10, "schedule": [[0, 10], [50, 5], [75.05, 8]]}}
    # changes at the end of steps 500 and 751 (ceil(750.5)); read-outs rounded to steps, capped at 1000
    got = measures.active_robot_seconds(c, [0, 10, 50, 60, 76, 100, 200])
    want = [0, 100, 500, 550, 500 + 25.1 * 5 + 0.9 * 8, 500 + 125.5 + 24.9 * 8, 500 + 125.5 + 24.9 * 8]
    np.testing.assert_allclose(got, want)
    plain = {"timing": {"dt": 0.1, "duration": 100.0}, "swarm": {"robots": 10, "schedule": None}}
    np.testing.assert_allclose(measures.active_robot_seconds(plain, [0, 10, 100, 150]), [0, 100, 1000, 1000])


def test_no_resting_cost_keeps_the_net_energys_ranking():
    # E(T) - E0 at c_r = 0 is c_o times the net energy at E = e / c_o
    costs = measures.ACCOUNTINGS["no_resting_cost"]
    delivered, out = np.array([3, 10, 0]), np.array([250.0, 1500.0, 0.0])
    net = measures.ENERGY_PER_ITEM * delivered - out
    np.testing.assert_allclose(measures.energy(delivered, out, 9999.0, costs), costs.cost_out * net)
    assert costs.energy_per_item / costs.cost_out == measures.ENERGY_PER_ITEM


def test_a_threshold_swarm_without_resting_cost_never_leaves(compose):
    # With c_r = 0 the nest's deficit grows only when robots go out: a threshold swarm has no stimulus.
    cfg = compose("+experiment=set1", "algorithm=threshold", "timing.duration=60",
                  *measures.ACCOUNTINGS["no_resting_cost"].nest_overrides())
    rec = trial.run(Model.from_config(cfg), [0])[0]
    assert len(rec.events["step"]) == 0
