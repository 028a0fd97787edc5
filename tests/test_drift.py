"""The drift overlay (pipelines/drift.py): the analytic VDR drift, its bounded simulation, the
per-robot estimates from events, and the pipeline on a real store."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from forage import rules
from forage import runs as forage_runs
from pipelines.base.load import Experiment, load
from pipelines.studies import drift
from pipelines.stats import rule_replay

RULE = {"p_initial": 0.04, "p_min": 0.002, "p_max": 0.08, "delta": 0.0015}


def test_stationary_drift_of_the_vdr_is_the_analytic_formula():
    d = 0.001
    got = drift.stationary_drift([0.5, 0.75, 0.25, 0.0, 1.0], {"p_initial": 0.04, "delta": d})
    np.testing.assert_allclose(got[:3], [0.0, d * (3 - 1 / 3), -d * (3 - 1 / 3)], rtol=1e-12, atol=1e-18)
    assert np.isnan(got[3]) and np.isnan(got[4])   # no stationary run length (the formula: -inf, +inf)
    q = np.concatenate([np.linspace(0.01, 0.99, 99), [1 / 60, 59 / 60, 0.999]])
    np.testing.assert_allclose(drift.stationary_drift(q, RULE), RULE["delta"] * (q / (1 - q) - (1 - q) / q),
                               rtol=1e-12, atol=1e-18)


def test_stationary_drift_of_the_other_rules():
    q = np.linspace(0.05, 0.95, 19)
    np.testing.assert_allclose(drift.stationary_drift(q, RULE, "constant"), RULE["delta"] * (2 * q - 1),
                               rtol=1e-12, atol=1e-18)
    assert (drift.stationary_drift(q, RULE, rules.fixed) == 0).all()


def test_bounded_paths_are_the_scalar_rule():
    rng = np.random.default_rng(4)
    outcomes = rng.random((3, 5, 40)) < np.array([0.1, 0.4, 0.5, 0.8, 0.95])[None, :, None]
    trips = np.array([40, 12, 0, 33, 40])
    got = rule_replay.replay_final(outcomes, trips, *RULE.values())
    for r in range(3):
        for i in range(5):
            seq = rules.replay(list(outcomes[r, i, :trips[i]]), *RULE.values())
            assert got[r, i] == (seq[-1] if seq else RULE["p_initial"])
    assert np.isclose(got, RULE["p_max"]).any() and np.isclose(got, RULE["p_min"]).any(), "bounds never bind"


def test_bounded_drift_tends_to_the_formula_without_bounds():
    wide = {"p_initial": 0.0, "p_min": -1e9, "p_max": 1e9, "delta": 0.001}
    q = np.array([0.3, 0.5, 0.7])
    got = drift.bounded_drift(q, np.full(3, 3000), wide, np.random.default_rng(0), replicates=200)
    np.testing.assert_allclose(got, drift.stationary_drift(q, wide), atol=2e-5)
    np.testing.assert_allclose(drift.bounded_drift(q, np.full(3, 3000), wide, np.random.default_rng(0), replicates=200,
                                                   rule="constant"), 0.001 * (2 * q - 1), atol=2e-5)
    # With the paper's bounds and a few dozen trips the drift is much smaller than the formula.
    short = drift.bounded_drift(np.array([0.9]), np.array([30]), RULE, np.random.default_rng(0))
    assert short[0] < 0.5 * drift.stationary_drift([0.9], RULE)[0]


def _experiment(events: pd.DataFrame, p1_final: list[float]) -> Experiment:
    n = len(p1_final)
    robots = pd.DataFrame({"run_id": "r", "seed": 0, "robot": range(n), "capability_1": 0.5, "capability_2": 0.5,
                           "p1_initial": 0.04, "p1_final": p1_final, "successes": 0, "failures": 0})
    for k, col in (("arrive", "successes"), ("timeout", "failures")):
        e = events[(events["kind"] == k) & ((events["object_type"] > 0) | (k == "timeout"))]
        robots[col] = robots["robot"].map(e.groupby("robot").size()).fillna(0).astype(int)
    config = {"algorithm": {"name": "original", "leave": RULE, "pickup": None}, "swarm": {"robots": n}}
    empty = pd.DataFrame()
    return Experiment("hand", config, pd.DataFrame({"run_id": ["r"], "seed": [0]}), robots, events, empty, empty)


def test_per_robot_counts_deliveries_and_timeouts_from_events():
    rows = [  # robot 0: 3 deliveries, 1 timeout; robot 1: arrive without object (after a timeout) twice
        (0, "arrive", 1), (0, "arrive", 2), (0, "timeout", 1), (0, "arrive", 0), (0, "arrive", 1),
        (1, "timeout", 2), (1, "arrive", 0), (1, "timeout", 1), (1, "arrive", 0), (1, "leave", 1),
    ]
    ev = pd.DataFrame(rows, columns=["robot", "kind", "object_type"]).assign(run_id="r")
    df = drift.per_robot(_experiment(ev, [0.046, 0.002, 0.04]))
    r = df.set_index("robot")
    assert (r.loc[0, "deliveries"], r.loc[0, "timeouts"], r.loc[0, "q"]) == (3, 1, 0.75)
    assert (r.loc[1, "deliveries"], r.loc[1, "timeouts"], r.loc[1, "q"]) == (0, 2, 0.0)
    assert r.loc[0, "observed"] == pytest.approx((0.046 - 0.04) / 4)
    assert r.loc[1, "at_bound"] and not r.loc[0, "at_bound"]
    assert r.loc[2, "trips"] == 0 and np.isnan(r.loc[2, "q"]) and np.isnan(r.loc[2, "observed"])


@pytest.fixture(scope="module")
def store_root(compose, tmp_path_factory):
    root = tmp_path_factory.mktemp("drift-store")
    cfgs = [compose("+experiment=set2", "timing.duration=120", "timing.search_time=10", f"seed={s}", f"store.root={root}")
            for s in range(3)]
    assert all(o.status == "done" for o in forage_runs.execute(cfgs))
    return root


def test_pipeline_on_a_real_store(store_root, tmp_path):
    df, summary = drift.summarise(load(store_root, "set2"), np.random.default_rng(0), min_trips=3)
    assert summary["events_agree_with_robot_table"]
    assert summary["robots_used"] + summary["robots_few_trips"] == summary["n_robots"] == 45
    assert summary["robots_used"] >= 10, "too few robots to compare anything"
    used = df[df["trips"] >= 3]
    assert np.isfinite(used["predicted_bounded"]).all()
    assert summary["analytic"]["n"] == int(np.isfinite(used["predicted"]).sum())
    assert drift.main(["--store", str(store_root), "--experiment", "set2", "--out", str(tmp_path), "--min-trips", "3"]) == 0
    data = json.loads((tmp_path / "drift_set2.json").read_text())
    assert data["robots_used"] == summary["robots_used"]
    assert {"pearson_r", "spearman_rho", "slope"} <= set(data["bounded"])
    assert (tmp_path / "drift_set2.png").stat().st_size > 10_000
