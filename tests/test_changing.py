"""The changing environments study (pipelines.changing), reduced: two short scheduled environments (the
supply switching at 40 s and 80 s; the group shrinking at 60 s), every allocation on a tmp store with the
generalist settings stood in for; the cumulative energy, the regret and a recovery time recomputed from
the event log by an independent loop, step by step; the outputs, the report section, bad input."""
import json
import math
import types

import numpy as np
import pandas as pd
import pytest

from forage import runs, store
from forage.config import from_dict
from forage.measures import ACCOUNTINGS
from pipelines.base.compose import compose
from pipelines.base.load import MissingData
from pipelines.report import page
from pipelines.studies.adaptation import design as adesign
from pipelines.studies.changing import cli, design, metrics

DURATION = 120.0
SCHEDULES = {
    "switch_3_40": design.Schedule("switch_3_40", "switch", 3, ((0.0, 0.25), (40.0, 0.01), (80.0, 0.25)), None, DURATION),
    "shrink_4_2": design.Schedule("shrink_4_2", "group", 4, ((0.0, 0.05),), ((0.0, 4), (60.0, 2)), DURATION)}
ORACLE_CELLS = [(3, 0.25), (3, 0.01), (4, 0.05), (2, 0.05)]
SEEDS, SELECTION = 3, 1
SETTINGS = {("vdr", a): ["algorithm.leave.p_min=0.0005", "algorithm.leave.delta=0.001"] for a in ACCOUNTINGS}
for _family, _response in (("threshold_step", "step"), ("threshold_sigmoid", "sigmoid")):
    SETTINGS[(_family, "resting_cost")] = ["algorithm=threshold", f"algorithm.threshold.response={_response}",
                                           "algorithm.threshold.learn=false", *ACCOUNTINGS["resting_cost"].nest_overrides()]


def _fake(calls: list):
    def note(name):
        return lambda *a, **k: calls.append(name) or {}
    return types.SimpleNamespace(settings=lambda out: SETTINGS, tune=note("tune"), run=note("run"), analyse=note("analyse"))


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("changing")
    root, out = tmp / "store", tmp / "out"
    # The adaptation study's held-out grid at the phases' cells (its own design's configs, 100 s runs).
    base = compose(adesign.EXPERIMENT)
    grid = [adesign._config(base, str(root), n, 0.1, ("rate", r), "fixed", p1, adesign.SELECTION_SEED, 20.0)
            for n, r in ORACLE_CELLS for p1 in adesign.P1_GRID]
    assert all(o.status == "done" for o in runs.execute([from_dict(d) for d in grid], n_jobs=1))
    calls = []
    mp = pytest.MonkeyPatch()
    mp.setattr(cli, "generalist_module", lambda: _fake(calls))
    counts = cli.run(str(root), str(out), seeds=SEEDS, selection_seeds=SELECTION, n_jobs=1, schedules_=SCHEDULES)
    written = cli.analyse(str(root), str(out), seeds=SEEDS, selection_seeds=SELECTION, schedules_=SCHEDULES)
    mp.undo()
    return root, out, counts, written, calls


def _loop(events: pd.DataFrame, config: dict, costs, edges) -> list[float]:
    """E(t) - E0 of the nest at each edge, walking the run step by step: in step k a robot is out if it
    left before k and has not arrived (nor failed) before k; the robots active in step k are those of the
    start, plus those that joined before k, minus those that failed before k; deliveries are arrivals
    carrying an object."""
    dt = config["timing"]["dt"]
    sched = config["swarm"].get("schedule")
    active = sched[0][1] if sched else config["swarm"]["robots"]
    by_step = {}
    for e in events.sort_values(["step", "robot", "seq"]).itertuples():
        by_step.setdefault(int(e.step), []).append(e)
    out, delivered, out_steps, active_steps, values = set(), 0, 0, 0, []
    stops = sorted(int(round(t / dt)) for t in edges)
    for k in range(0, stops[-1] + 1):
        if k > 0:
            out_steps += len(out)
            active_steps += active
        for e in by_step.get(k, []):        # events of step k: felt from step k + 1
            if e.kind == "leave":
                out.add(e.robot)
            elif e.kind == "arrive":
                out.discard(e.robot)
                delivered += int(e.object_type > 0)
            elif e.kind == "fail":
                out.discard(e.robot)
                active -= 1
            elif e.kind == "join":
                active += 1
        if k in stops:
            o, a = out_steps * dt, active_steps * dt
            values.append(costs.energy_per_item * delivered - costs.cost_out * o - costs.cost_resting * (a - o))
    return values


def test_the_run_makes_every_stage_and_skips_complete_runs(reduced):
    root, out, counts, written, calls = reduced
    assert calls[:2] == ["tune", "run"] and "analyse" in calls
    n_grid = len(SCHEDULES) * len(adesign.P1_GRID) * SELECTION
    assert counts.get("done", 0) + counts.get("skipped", 0) >= n_grid and not counts.get("failed")
    r = store.read(root, "runs", filters=[("experiment", "==", "changing")], columns=["run_id", "seed", "config"])
    assert r["seed"].max() == adesign.SELECTION_SEED and set(r["seed"]) == set(range(SEEDS)) | {adesign.SELECTION_SEED}
    assert all(json.loads(c)["timing"]["duration"] == DURATION for c in r["config"])
    for name in ("windows", "schedules", "recovery", "oracle", "rate", "regret", "section"):
        assert written[name].is_file(), name


def test_energy_regret_and_recovery_recomputed_from_the_event_log(reduced):
    root, out = reduced[:2]
    w = pd.read_parquet(out / "changing" / "windows.parquet")
    s = pd.read_parquet(out / "changing" / "schedules.parquet")
    rec = pd.read_parquet(out / "changing" / "recovery.parquet")
    runs_ = store.read(root, "runs", filters=[("experiment", "==", "changing")], columns=["run_id", "config"])
    configs = dict(zip(runs_["run_id"], (json.loads(c) for c in runs_["config"])))
    ev = store.read(root, "events", filters=[("experiment", "==", "changing")])
    name, acc = "switch_3_40", "resting_cost"
    costs = ACCOUNTINGS[acc]
    sw = w[(w["schedule"] == name) & (w["accounting"] == acc) & (w["role"] == "scored")]
    edges = [0.0] + sorted(sw["end"].unique())
    assert edges == [0.0, 40.0, 60.0, 80.0, 120.0]      # every 60 s and the changes
    curves = {}
    for alloc in ("oracle", "vdr", "threshold_step_generalist"):
        a = sw[sw["allocation"] == alloc]
        assert a["seed"].nunique() == SEEDS
        per_run = []
        for rid, g in a.groupby("run_id"):
            want = _loop(ev[ev["run_id"] == rid], configs[rid], costs, edges)
            got = np.cumsum(g.sort_values("start")["energy"].to_numpy())
            assert np.allclose(got, want[1:], atol=1e-9), (alloc, rid)
            per_run.append(want)
        curves[alloc] = np.mean(per_run, axis=0)
        row = s[(s["schedule"] == name) & (s["allocation"] == alloc) & (s["accounting"] == acc)].iloc[0]
        assert math.isclose(row["energy"], curves[alloc][-1], abs_tol=1e-9)
        assert math.isclose(row["regret"], curves["oracle"][-1] - curves[alloc][-1], abs_tol=1e-9)
    # The recovery after the first change (40 s) of the VDR, by hand: the oracle's phase rates, the
    # tolerance, then the first edge whose sliding window's rate is within it.
    o, a = curves["oracle"], curves["vdr"]
    phases = [(0.0, 40.0), (40.0, 80.0), (80.0, 120.0)]
    rate = lambda c, t0, t1: (c[edges.index(t1)] - c[edges.index(t0)]) / (t1 - t0)
    oracle_rates = [rate(o, t0, t1) for t0, t1 in phases]
    tol = metrics.TOLERANCE * (max(oracle_rates) - min(oracle_rates))
    want = math.nan
    for t in (60.0, 80.0):
        start = max([e for e in edges if e <= max(40.0, t - metrics.SLIDE)])
        if rate(a, start, t) >= rate(o, start, t) - tol:
            want = t - 40.0
            break
    got = rec[(rec["schedule"] == name) & (rec["allocation"] == "vdr") & (rec["accounting"] == acc) & (rec["change"] == 1)]
    assert len(got) == 1 and math.isclose(got["tolerance"].iat[0], tol, rel_tol=1e-9)
    assert (math.isnan(want) and math.isnan(got["recovery_s"].iat[0])) or got["recovery_s"].iat[0] == want


def test_tables_section_and_report(reduced, tmp_path):
    root, out = reduced[:2]
    s = pd.read_parquet(out / "changing" / "schedules.parquet")
    assert len(s) == len(SCHEDULES) * len(design.ALLOCATIONS) * len(ACCOUNTINGS)
    assert set(s["vs_oracle_verdict"]) <= {"higher", "lower", "no difference"}
    assert (s[s["allocation"] == "oracle"]["regret"].abs() < 1e-9).all()
    assert ((s["regret_low"] <= s["regret"] + 1e-9) & (s["regret"] <= s["regret_high"] + 1e-9)).all()
    assert s.loc[~s["gap_defined"], "gap_closed"].isna().all()
    # The best fixed P1 is the grid's best on the held-out seeds, per schedule and accounting.
    w = pd.read_parquet(out / "changing" / "windows.parquet")
    sel = w[w["role"] == "selection"].groupby(["schedule", "accounting", "p1"])["energy"].sum()
    for (name, acc), g in sel.groupby(level=[0, 1]):
        best = s[(s["schedule"] == name) & (s["accounting"] == acc) & (s["allocation"] == "best_fixed")]["p1"].iat[0]
        assert float(best) == float(g.idxmax()[2])
    # Thresholds run only with a resting cost: the same runs scored under both accountings.
    th = w[(w["allocation"] == "threshold_step_generalist") & (w["role"] == "scored")]
    assert th.groupby("accounting")["run_id"].apply(frozenset).nunique() == 1
    md = (out / "changing" / "section.md").read_text()
    assert md.startswith("## When the environment changes")
    assert md.count("against the per-phase oracle:") == (len(design.ALLOCATIONS) - 2) * len(ACCOUNTINGS)
    assert page.changing_section(out) == md and page.changing_section(tmp_path) == page.NO_CHANGING
    ext = out / "changing" / "adaptation_extension.md"
    ext.write_text("### Generalists\n\ntext\n")
    try:
        assert page.adaptation_section(out).endswith("### Generalists\n\ntext\n")
    finally:
        ext.unlink()


def test_bad_input_is_refused_and_writes_nothing(tmp_path, capsys):
    root = tmp_path / "store"
    assert cli.main(["run", "--store", str(root), "--schedules", "switch_60_150", "nonsense"]) == 2
    assert "unknown schedule 'nonsense'" in capsys.readouterr().err
    assert cli.main(["run", "--store", str(root), "--allocations", "best_fixed", "oracle", "lucky"]) == 2
    assert "unknown allocation 'lucky'" in capsys.readouterr().err
    assert cli.main(["run", "--store", str(root), "--no-generalist", "--allocations", "best_fixed", "oracle"]) == 2
    assert "python -m pipelines.adaptation run" in capsys.readouterr().err
    assert not root.exists()
    with pytest.raises(ValueError, match="must hold best_fixed and oracle"):
        design.Design(str(root), allocations=["vdr"])
    with pytest.raises(ValueError, match="period 3000"):
        design.schedules(periods=[3000.0])
    with pytest.raises(MissingData, match="pipelines.adaptation run"):
        metrics.oracle_p1(root, SCHEDULES)


def test_schedules_straddle_the_settling_time_and_phases_are_right():
    s = design.schedules()
    assert len(s) == 10
    sw = s["switch_60_150"]
    assert len(sw.phases) == 16 and [p.rate for p in sw.phases[:3]] == [0.25, 0.01, 0.25]
    assert all(p.n_robots == 60 for p in sw.phases) and sw.changes[:2] == [150.0, 300.0]
    g = s["grow_5_10"]
    assert g.pool == 10 and [(p.n_robots, p.rate) for p in g.phases] == [(5, 0.05), (10, 0.05)] and g.changes == [1200.0]
    d = g.apply(compose("adaptation"))
    assert d["swarm"]["schedule"] == [[0.0, 5], [1200.0, 10]] and d["supply"]["rate"] == 0.05
    d = sw.apply(compose("adaptation"))
    assert d["supply"]["rate"] is None and d["supply"]["schedule"][1] == [150.0, 0.01] and d["supply"]["initial"] == 0
    from_dict(d)     # a valid config


def _synthetic(energies: dict, name="s", acc="no_resting_cost", active=1000.0) -> pd.DataFrame:
    """Windows of one-window runs with the given cumulative energies per allocation."""
    rows = []
    for alloc, values in energies.items():
        for i, e in enumerate(values):
            rows.append({"schedule": name, "allocation": alloc, "accounting": acc, "role": "scored", "seed": i,
                         "run_id": f"{alloc}{i}", "p1": 0.01, "start": 0.0, "end": 100.0, "energy": e,
                         "active_robot_seconds": active, "rate": e / 100})
    return pd.DataFrame(rows)


def test_verdicts_and_gap_find_a_real_difference_and_none_where_there_is_none():
    rng = np.random.default_rng(3)
    base = rng.normal(0, 1, 20)
    w = pd.concat([_synthetic({"oracle": 100 + base, "best_fixed": 50 + base[::-1], "vdr": 75 + rng.normal(0, 1, 20),
                               "vdr_generalist": 100 + rng.normal(0, 1, 20)}, name=n) for n in ("a", "b")])
    s = metrics.summarise(w, n_boot=500).set_index(["schedule", "allocation"])
    assert (s.loc[(slice(None), "vdr"), "vs_oracle_verdict"] == "lower").all()
    assert (s.loc[(slice(None), "vdr"), "vs_best_fixed_verdict"] == "higher").all()
    assert (s.loc[(slice(None), "vdr_generalist"), "vs_oracle_verdict"] == "no difference").all()
    closed = s.loc[("a", "vdr")]
    assert abs(closed["gap_closed"] - 0.5) < 0.05 and closed["gap_closed_low"] < 0.5 < closed["gap_closed_high"]
    assert math.isclose(closed["regret"], 100 + base.mean() - closed["energy"], abs_tol=1e-9)
    # No gap between the oracle and the best fixed P1: the share closed is not computed.
    w = _synthetic({"oracle": 10 + base, "best_fixed": 10 + base[::-1], "vdr": 5 + base})
    s = metrics.summarise(w, n_boot=500)
    assert not s["gap_defined"].any() and s["gap_closed"].isna().all()


def test_recovery_is_the_first_window_near_the_oracle_and_never_when_it_stays_below():
    ph = [design.Phase(0.0, 120.0, 5, 0.25), design.Phase(120.0, 360.0, 5, 0.01)]
    edges = np.array([0.0, 60.0, 120.0, 180.0, 240.0, 300.0, 360.0])
    oracle = np.array([0.0, 60.0, 120.0, 120.0, 120.0, 120.0, 120.0])     # rate 1, then 0
    assert math.isclose(metrics.tolerance(edges, oracle, ph), 0.1)            # 10 % of (1 - 0)
    # The allocation loses 0.5 per s for 60 s after the change, then matches the oracle: its
    # 120 s window still holds the loss at 240 s (rate -0.25), not at 300 s.
    alloc = np.array([0.0, 60.0, 120.0, 90.0, 90.0, 90.0, 90.0])
    assert metrics.recovery_times(edges, alloc, oracle, ph, 0.1)[0] == 300.0 - 120.0
    never = np.array([0.0, 60.0, 120.0, 90.0, 60.0, 30.0, 0.0])
    assert np.isnan(metrics.recovery_times(edges, never, oracle, ph, 0.1)[0])
    assert metrics.recovery_times(edges, oracle, oracle, ph, 0.1)[0] == 60.0
