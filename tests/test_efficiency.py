"""pipelines.efficiency: robot-seconds searching and returning, deliveries, efficiency, per run and read-out."""
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from forage import runs, store, trial
from forage.model import Model
from pipelines.analyses import efficiency
from pipelines.base.load import MissingData



def _events(rows):
    """A hand-made events frame: (run_id, robot, step, kind, object_type) in order; seq numbered per run."""
    df = pd.DataFrame(rows, columns=["run_id", "robot", "step", "kind", "object_type"])
    df["seq"] = df.groupby("run_id").cumcount()
    df["p1"] = 0.04   # a column the function must ignore
    return df


# Run a: 100 steps of 0.1 s; run b: 50 steps of 0.5 s; run c: no event at all.
LOG = _events([
    ("a", 0, 10, "leave", 1), ("a", 0, 15, "pickup_failure", 1), ("a", 0, 20, "pickup_success", 1),
    ("a", 1, 5, "leave", 2),
    ("a", 0, 30, "arrive", 1),                                  # r0 trip 1: search 10, return 10, delivers
    ("a", 1, 40, "pickup_success", 2), ("a", 0, 50, "leave", 1),
    ("a", 1, 60, "arrive", 2),                                  # r1 trip 1: search 35, return 20, delivers
    ("a", 0, 70, "timeout", 1), ("a", 0, 70, "arrive", 0),      # r0 trip 2: search 20, return 0 (same step)
    ("a", 1, 80, "leave", 1), ("a", 0, 90, "leave", 2),
    ("a", 1, 95, "pickup_success", 1),                          # r1 trip 2 open returning: 15 + 5 at T = 100
    ("b", 3, 4, "leave", 0), ("b", 3, 9, "pickup_failure", 0),  # r0 trip 3 open searching: 10 at T = 100
    ("b", 3, 24, "timeout", 0), ("b", 3, 30, "arrive", 0),      # b r3: search 20, return 6, nothing delivered
])
N_STEPS = pd.Series({"a": 100, "b": 50, "c": 10})
DT = pd.Series({"a": 0.1, "b": 0.5, "c": 0.1})


def test_a_hand_made_log_at_the_full_duration():
    got = efficiency.from_events(LOG, N_STEPS, DT).set_index("run_id")
    assert list(got.reset_index().columns) == efficiency.COLUMNS and list(got.index) == ["a", "b", "c"]
    assert got["t"].tolist() == pytest.approx([10.0, 25.0, 1.0])
    assert got["delivered"].tolist() == [2, 0, 0]
    assert got["robot_seconds_searching"].tolist() == pytest.approx([(10 + 20 + 10 + 35 + 15) * 0.1, 20 * 0.5, 0])
    assert got["robot_seconds_returning"].tolist() == pytest.approx([(10 + 0 + 20 + 5) * 0.1, 6 * 0.5, 0])
    # Exactly their sum, by definition.
    assert (got["robot_seconds_out"] == got["robot_seconds_searching"] + got["robot_seconds_returning"]).all()
    assert got.loc["a", "efficiency"] == pytest.approx(2 / 12.5) and got.loc["b", "efficiency"] == 0.0
    assert np.isnan(got.loc["c", "efficiency"])   # no robot ever left
    assert got["net_energy"].tolist() == pytest.approx([100 * 2 - 12.5, -13.0, 0.0])
    assert (got["energy_per_item"] == efficiency.ENERGY_PER_ITEM).all()
    e10 = efficiency.from_events(LOG, N_STEPS, DT, energy_per_item=10.0).set_index("run_id")
    assert e10.loc["a", "net_energy"] == pytest.approx(10 * 2 - 12.5) and (e10["energy_per_item"] == 10.0).all()


def test_read_outs_cut_the_trips_open_at_t():
    got = efficiency.from_events(LOG, N_STEPS, DT, until=[3.5, 5.0, 1000.0])
    assert got["run_id"].tolist() == ["a"] * 3 + ["b"] * 3 + ["c"] * 3
    assert got["t"].tolist() == pytest.approx([3.5, 5.0, 10.0, 3.5, 5.0, 25.0, 1.0, 1.0, 1.0])
    a35, a50 = got.iloc[0], got.iloc[1]
    # T = 35: r0's first trip is over; r1 is in the middle of its search (5 -> 40).
    assert a35.delivered == 1
    assert a35.robot_seconds_searching == pytest.approx((10 + 30) * 0.1)
    assert a35.robot_seconds_returning == pytest.approx(10 * 0.1)
    # T = 50: r1 is in the middle of its return (40 -> 60); r0 left at step 50 itself: 0 so far.
    assert a50.delivered == 1
    assert a50.robot_seconds_searching == pytest.approx((10 + 35 + 0) * 0.1)
    assert a50.robot_seconds_returning == pytest.approx((10 + 10) * 0.1)
    # b at T = 7 and 10: its one robot searching since step 4.
    assert got.iloc[3].robot_seconds_searching == pytest.approx(3 * 0.5)
    assert got.iloc[4].robot_seconds_searching == pytest.approx(6 * 0.5)
    assert (got.iloc[3:5]["robot_seconds_returning"] == 0).all()
    # A read-out past the end is the end.
    full = efficiency.from_events(LOG, N_STEPS, DT)
    pd.testing.assert_frame_equal(got.iloc[[2, 5, 8]].reset_index(drop=True), full)
    zero = efficiency.from_events(LOG, N_STEPS, DT, until=[0.0])
    assert (zero[["delivered", "robot_seconds_out"]] == 0).all().all()


@pytest.mark.parametrize("rows, kind, seq", [
    ([(10, "leave"), (20, "leave")], "leave", 1),
    ([(10, "arrive")], "arrive", 0),                                         # a robot starts in the nest
    ([(10, "pickup_success")], "pickup_success", 0),
    ([(10, "leave"), (15, "pickup_failure"), (30, "arrive")], "arrive", 2),   # a failure does not end the search
    ([(10, "leave"), (20, "pickup_success"), (25, "timeout")], "timeout", 2),
    ([(10, "leave"), (20, "timeout"), (30, "arrive"), (40, "arrive")], "arrive", 3),
])
def test_a_broken_trip_order_is_named(rows, kind, seq):
    ev = _events([("x", 7, step, k, 0) for step, k in rows]
                 + [("a", 0, 1, "leave", 0)])   # another run, in order
    with pytest.raises(ValueError, match=rf"run x robot 7: {kind} at seq {seq} breaks the alternation"):
        efficiency.from_events(ev, pd.Series({"a": 100, "x": 100}), pd.Series({"a": 0.1, "x": 0.1}))


def test_bad_inputs_are_refused():
    ev = _events([("a", 0, 10, "leave", 0), ("a", 0, 5, "timeout", 0)])
    with pytest.raises(ValueError, match="run a robot 0: timeout at seq 1 at step 5 comes before"):
        efficiency.from_events(ev, pd.Series({"a": 100}), pd.Series({"a": 0.1}))
    with pytest.raises(ValueError, match="not in n_steps"):
        efficiency.from_events(LOG, N_STEPS.drop("b"), DT)
    with pytest.raises(ValueError, match="until"):
        efficiency.from_events(LOG, N_STEPS, DT, until=[-1.0])


# ---------------------------------------------------------------------------------------------
# A small real store: Set I and Set II (two object types), one run at another dt.


@pytest.fixture(scope="module")
def small_store(tmp_path_factory, compose):
    root = tmp_path_factory.mktemp("efficiency") / "store"
    cfgs = []
    for name, overrides, seeds in (("set1", ("+experiment=set1",), (0, 1)),
                                   ("set2", ("+experiment=set2",), (0, 1, 2)),
                                   ("set2", ("+experiment=set2", "timing.dt=0.2"), (3,))):
        for s in seeds:
            cfg = compose(*overrides, "timing.duration=60", f"seed={s}", f"store.root={root}")
            cfg.experiment = name
            cfgs.append(cfg)
    assert all(o.status == "done" for o in runs.execute(cfgs))
    return root


def _loop(events: pd.DataFrame, n_steps: int, dt: float, t: float) -> dict:
    """The obvious version: walk each robot's events in seq order, a clock running per stage, cut at T."""
    T = min(round(t / dt), n_steps)
    searching = returning = delivered = 0
    for _, ev in events.sort_values("seq").groupby("robot"):
        stage, since = "nest", None
        for step, kind, otype in zip(ev["step"], ev["kind"], ev["object_type"]):
            if step > T:
                break
            if kind == "leave":
                assert stage == "nest"
                stage, since = "searching", step
            elif kind in ("pickup_success", "timeout"):
                assert stage == "searching"
                searching += step - since
                stage, since = "returning", step
            elif kind == "arrive":
                assert stage == "returning"
                returning += step - since
                delivered += otype > 0
                stage = "nest"
        if stage == "searching":
            searching += T - since
        elif stage == "returning":
            returning += T - since
    return {"t": T * dt, "delivered": delivered, "robot_seconds_searching": searching * dt,
            "robot_seconds_returning": returning * dt, "robot_seconds_out": (searching + returning) * dt}


UNTIL = [0.0, 7.35, 20.0, 33.3, 59.9, 60.0, 1000.0]


@pytest.mark.parametrize("experiment", ["set1", "set2"])
def test_the_store_agrees_with_the_obvious_loop(small_store, experiment):
    got = efficiency.read(small_store, experiment, until=UNTIL)
    table = store.read(small_store, "runs", filters=[("experiment", "==", experiment)]).set_index("run_id")
    ev = store.read(small_store, "events", filters=[("experiment", "==", experiment)])
    assert len(got) == len(table) * len(UNTIL) and got["seed"].is_monotonic_increasing
    assert list(got.columns) == efficiency.COLUMNS + efficiency.RUN_COLUMNS
    for r in got.itertuples():
        run = table.loc[r.run_id]
        want = _loop(ev[ev["run_id"] == r.run_id], int(run["n_steps"]), float(run["dt"]), r.t)
        for k, v in want.items():
            assert getattr(r, k) == pytest.approx(v, abs=1e-9), (r.run_id, r.t, k)
        assert (r.experiment, r.seed, r.n_robots, r.config) == (experiment, run["seed"], run["n_robots"], run["config"])
    at_end = got.groupby("run_id").last()
    # Deliveries counted from the events are those the simulator counted.
    assert (at_end["delivered"] == (table["delivered_1"] + table["delivered_2"]).reindex(at_end.index)).all()
    assert (at_end["delivered"] > 0).all() and (at_end["robot_seconds_returning"] > 0).all()
    assert (at_end["t"] == (table["n_steps"] * table["dt"]).reindex(at_end.index)).all()


def test_reading_in_chunks_or_a_selection_changes_nothing(small_store):
    whole = efficiency.read(small_store, "set2", until=[10.0, 60.0])
    assert set(whole["t"]) == {10.0, 60.0} and whole["run_id"].nunique() == 4
    pd.testing.assert_frame_equal(efficiency.read(small_store, "set2", until=[10.0, 60.0], chunk=1), whole)
    pick = sorted(whole["run_id"].unique())[:2]
    some = efficiency.read(small_store, "set2", run_ids=pick, until=[10.0, 60.0])
    pd.testing.assert_frame_equal(some, whole[whole["run_id"].isin(pick)].reset_index(drop=True))
    assert efficiency.read(small_store, "set2", run_ids=[]).empty


def test_missing_runs_say_how_to_make_them(small_store, tmp_path):
    with pytest.raises(MissingData, match=r"no runs of experiment 'set9'.*python -m forage \+experiment=set9"):
        efficiency.read(small_store, "set9")
    with pytest.raises(MissingData, match="no run nope of experiment 'set1'"):
        efficiency.read(small_store, "set1", run_ids=["nope"])
    with pytest.raises(MissingData, match="experiments present: none"):
        efficiency.read(tmp_path / "nothing", "set1")
    # A run whose events file is gone is incomplete: the strict read refuses it.
    broken = tmp_path / "broken"
    shutil.copytree(small_store, broken)
    next((broken / "events" / "experiment=set1").glob("*.parquet")).unlink()
    with pytest.raises(MissingData, match="experiment 'set1'"):
        efficiency.read(broken, "set1")


def test_a_runs_table_that_disagrees_with_the_events_is_an_error(small_store, monkeypatch):
    read = store.read

    def off_by_one(root, table, **kw):
        df = read(root, table, **kw)
        if table == "runs":
            df["delivered_1"] += 1
        return df

    monkeypatch.setattr(store, "read", off_by_one)
    with pytest.raises(ValueError, match="delivered_1 \\+ delivered_2"):
        efficiency.read(small_store, "set1")
    assert len(efficiency.read(small_store, "set1", until=[30.0])) == 2   # only the full duration is checked


# ---------------------------------------------------------------------------------------------
# The nest's risk of running dry


def _nest(rows):
    """A hand-made nest table: (run_id, t, energy)."""
    return pd.DataFrame(rows, columns=["run_id", "t", "energy"]).assign(robots_out=0)   # a column to ignore


def test_dry_risk_of_a_hand_made_nest_table():
    nest = _nest([("b", 0, 5.0), ("b", 10, -1.0), ("b", 20, 2.0), ("b", 30, 0.0), ("b", 40, 0.5),
                  ("a", 20, 1.0), ("a", 0, 10.0), ("a", 10, 4.0),            # out of order: sorted by t
                  ("c", 0, 0.0), ("c", 10, 1.0)])                              # dry at the start
    got = efficiency.dry_risk(nest, [25.0, 40.0, 5.0, 1000.0])
    assert list(got.columns) == efficiency.DRY_COLUMNS
    assert got["run_id"].tolist() == ["b"] * 4 + ["a"] * 4 + ["c"] * 4         # first appearance, then read-outs
    b = got[got["run_id"] == "b"].set_index("until")
    # Window (0, 25]: samples 10 and 20, one dry; (0, 40]: 10, 20, 30, 40, two dry (E = 0 counts).
    assert b["dry_fraction"].tolist()[:2] == [0.5, 0.5] and b.loc[1000.0, "dry_fraction"] == 0.5
    assert b.loc[25.0, "first_dry_s"] == 10.0 and b.loc[25.0, "nest_energy"] == 2.0 and b.loc[40.0, "nest_energy"] == 0.5
    assert np.isnan(b.loc[5.0, "dry_fraction"]) and np.isnan(b.loc[5.0, "nest_energy"])   # no sample after t = 0
    assert (got["sample_s"] == 10.0).all()
    a = got[got["run_id"] == "a"].set_index("until")
    assert (a["dry_fraction"].dropna() == 0).all() and a["first_dry_s"].isna().all() and a.loc[1000.0, "nest_energy"] == 1.0
    c = got[got["run_id"] == "c"].set_index("until")
    assert (c["first_dry_s"] == 0.0).all() and c.loc[40.0, "dry_fraction"] == 0.0    # dry at t = 0, not after
    assert efficiency.dry_risk(nest.iloc[:0], [10.0]).empty


@pytest.mark.parametrize("rows, match", [
    ([("a", 0, 1.0), ("a", 10, np.nan)], "non-finite"),
    ([("a", 10, 1.0), ("a", 20, 1.0)], "start at 0"),
    ([("a", 0, 1.0), ("a", 10, 1.0), ("a", 10, 0.0)], "increase strictly"),
])
def test_a_bad_nest_table_is_refused(rows, match):
    with pytest.raises(ValueError, match=match):
        efficiency.dry_risk(_nest(rows), [10.0])
    with pytest.raises(ValueError, match="until"):
        efficiency.dry_risk(_nest([("a", 0, 1.0)]), [np.inf])


def nest_from_events(events: pd.DataFrame, n_robots: int, n_steps: int, dt: float, nest, every: int) -> list:
    """The obvious version of the nest's energy: a plain loop over the steps, robots out from the
    leave and arrive events (a robot leaving at step a and arriving at b is out at the end of
    steps a..b-1), deliveries from the arrive events carrying an object, the configured costs.
    Returns (t, E) at steps 0, every, 2 every, ..."""
    change = np.zeros(n_steps + 2, np.int64)
    items = np.zeros(n_steps + 2, np.int64)
    for step, kind, otype in zip(events["step"], events["kind"], events["object_type"]):
        if kind == "leave":
            change[step] += 1
        elif kind == "arrive":
            change[step] -= 1
            items[step] += otype > 0
    energy, out, samples = nest.energy_initial, 0, [(0.0, nest.energy_initial)]
    for s in range(1, n_steps + 1):
        out += change[s]
        energy += nest.energy_per_item * items[s] - dt * (nest.cost_resting * (n_robots - out) + nest.cost_out * out)
        if s % every == 0:
            samples.append((s * dt, energy))
    return samples


def _dry_loop(samples, until):
    """The dry share and first time dry by a loop over the (t, E) samples."""
    window = [(t, e) for t, e in samples if 0 < t <= until + 1e-9]
    first = next((t for t, e in samples if t <= until + 1e-9 and e <= 0), math.nan)
    return sum(e <= 0 for _, e in window) / len(window), first


@pytest.mark.parametrize("overrides", [("algorithm=threshold",), ("algorithm=threshold", "algorithm.threshold.response=sigmoid",
                                                                  "algorithm.threshold.learn=true"), ()])
def test_the_dry_risk_agrees_with_the_event_log_and_the_configured_costs(compose, overrides):
    # 40 robots in Set I for 120 s: the nest runs dry within the run at the model's default costs.
    cfg = compose("+experiment=set1", *overrides, "swarm.robots=40", "timing.duration=120", "record.every=2.0")
    model = Model.from_config(cfg)
    dt, every = cfg.timing.dt, model.record_every
    ever = []
    for rec in trial.run(model, [0, 1]):
        ev = pd.DataFrame(rec.events).assign(kind=lambda d: np.asarray(trial.EVENT_KINDS)[d["kind"]])
        nest = pd.DataFrame(rec.nest).assign(run_id="r", t=lambda d: d["step"] * dt)
        want = nest_from_events(ev, 40, rec.n_steps, dt, cfg.nest, every)
        np.testing.assert_allclose(nest["energy"], [e for _, e in want], rtol=0, atol=1e-9)
        got = efficiency.dry_risk(nest, [30.0, 61.0, 120.0])
        for r in got.itertuples():
            frac, first = _dry_loop(want, r.until)
            assert r.dry_fraction == pytest.approx(frac) and r.sample_s == pytest.approx(every * dt)
            assert (math.isnan(first) and math.isnan(r.first_dry_s)) or r.first_dry_s == pytest.approx(first)
        ever.append(got["first_dry_s"].notna().any())
    assert any(ever)      # the case the test is for: the nest runs dry


def test_read_dry_is_dry_risk_of_the_stores_nest_table(small_store, tmp_path):
    ids = store.read(small_store, "runs", filters=[("experiment", "==", "set2")])["run_id"].tolist()
    nest = store.read(small_store, "nest", filters=[("experiment", "==", "set2")])
    got = efficiency.read_dry(small_store, "set2", ids, [30.0, 60.0], chunk=1)
    want = efficiency.dry_risk(nest[nest["run_id"].isin(ids)], [30.0, 60.0])
    pd.testing.assert_frame_equal(got.sort_values(["run_id", "until"]).reset_index(drop=True),
                                  want.sort_values(["run_id", "until"]).reset_index(drop=True))
    assert set(got["run_id"]) == set(ids) and got["nest_energy"].notna().all()
    # A run whose nest file is gone: the strict read refuses it.
    broken = tmp_path / "broken"
    shutil.copytree(small_store, broken)
    for f in (broken / "nest" / "experiment=set2").glob("*.parquet"):
        f.unlink()
    with pytest.raises(MissingData, match="nest"):
        efficiency.read_dry(broken, "set2", ids, [60.0])


# ---------------------------------------------------------------------------------------------
# Robots that fail and join (swarm.schedule, docs/model.md sec. 7), and windows.

FAILS = _events([
    ("f", 0, 10, "leave", 0), ("f", 0, 20, "fail", 0),                        # fails searching: 10 out
    ("f", 1, 5, "leave", 0), ("f", 1, 8, "pickup_success", 1), ("f", 1, 12, "fail", 1),   # returning: 3 + 4
    ("f", 2, 3, "leave", 0), ("f", 2, 6, "timeout", 0), ("f", 2, 9, "arrive", 0), ("f", 2, 30, "fail", 0),  # resting
    ("f", 3, 40, "join", 0), ("f", 3, 50, "leave", 0), ("f", 3, 60, "pickup_success", 2), ("f", 3, 70, "arrive", 2),
])


def test_a_failure_cuts_the_trip_open_at_it():
    got = efficiency.from_events(FAILS, pd.Series({"f": 100}), pd.Series({"f": 1.0})).iloc[0]
    assert got["robot_seconds_searching"] == 10 + 3 + 3 + 10 and got["robot_seconds_returning"] == 4 + 3 + 10
    assert got["delivered"] == 1
    early = efficiency.from_events(FAILS, pd.Series({"f": 100}), pd.Series({"f": 1.0}), until=[11.0]).iloc[0]
    assert early["robot_seconds_searching"] == 1 + 3 + 3 and early["robot_seconds_returning"] == 3 + 3
    # A robot with an event after its failure breaks the order.
    with pytest.raises(ValueError, match="robot 0"):
        efficiency.from_events(_events([("f", 0, 10, "leave", 0), ("f", 0, 20, "fail", 0), ("f", 0, 30, "arrive", 0)]),
                               pd.Series({"f": 100}), pd.Series({"f": 1.0}))


def test_robot_seconds_out_are_the_active_robots_out_in_a_scheduled_run(compose):
    """Against the nest table sampled every step: the robot-seconds out up to T are the robots
    out at the end of steps 0..T-1 times dt (a robot leaving at step a and arriving, or failing, at
    b is out at the end of steps a..b-1; a failed robot is out no longer, a joined one rests)."""
    cfg = compose("+experiment=set1", "swarm.robots=30", "swarm.schedule=[[0,20],[20,4],[40,14]]",
                  "algorithm.leave.p_initial=0.08", "timing.duration=60", "record.every=0.1")
    model = Model.from_config(cfg)
    for rec in trial.run(model, [0, 1]):
        ev = pd.DataFrame(rec.events).assign(run_id="r", seq=lambda d: np.arange(len(d)),
                                             kind=lambda d: np.asarray(trial.EVENT_KINDS + trial.CHANGE_KINDS)[d["kind"]])
        assert (ev["kind"] == "fail").any() and (ev["kind"] == "join").any()
        got = efficiency.from_events(ev, pd.Series({"r": rec.n_steps}), pd.Series({"r": 0.1}), until=[10.0, 25.0, 60.0])
        out = np.cumsum(rec.nest["robots_out"])          # sample s: the end of step s
        for row in got.itertuples():
            assert row.robot_seconds_out == pytest.approx(out[round(row.t / 0.1) - 1] * 0.1, abs=1e-9)


def test_windows_are_the_differences_of_the_read_outs():
    e = efficiency.edges(10.0, every=4.0)
    assert e == [0.0, 4.0, 8.0, 10.0]
    got = efficiency.windows(efficiency.from_events(LOG, N_STEPS, DT, until=e))
    assert list(got.columns) == efficiency.WINDOW_COLUMNS
    a = got[got.run_id == "a"]
    assert a[["start", "end"]].values.tolist() == [[0.0, 4.0], [4.0, 8.0], [8.0, 10.0]]
    # Windows up to the last edge (10 s) add up to the read-out there (run c ends at 1 s: one window).
    full = efficiency.from_events(LOG, N_STEPS, DT, until=[10.0]).set_index("run_id")
    assert got[got.run_id == "c"][["start", "end"]].values.tolist() == [[0.0, 1.0]]
    for run, w in got.groupby("run_id"):
        assert w["delivered"].sum() == full.loc[run, "delivered"]
        assert w["robot_seconds_out"].sum() == pytest.approx(full.loc[run, "robot_seconds_out"])
    # Run a's first delivery arrives at step 30 (3 s), its second at step 60 (6 s).
    assert a["delivered"].tolist() == [1, 1, 0]
    assert got[got.run_id == "c"]["efficiency"].isna().all()
    cfg = {"supply": {"schedule": [[0.0, 0.2], [600.0, 0.01]]}, "swarm": {"schedule": [[0.0, 15], [900.0, 40]]},
           "algorithm": {"leave": {}}}
    assert efficiency.edges(1800.0, config=cfg) == [0.0, 600.0, 900.0, 1800.0]
    assert efficiency.edges(1800.0, every=600.0, config=cfg) == [0.0, 600.0, 900.0, 1200.0, 1800.0]
    with pytest.raises(ValueError, match="every"):
        efficiency.edges(10.0)
