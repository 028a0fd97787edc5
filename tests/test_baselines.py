"""pipelines.baselines: the design, the efficiency table (from pipelines.efficiency), verdicts."""
import json
import math

import numpy as np
import pandas as pd
import pytest

from forage import store
from pipelines.analyses import efficiency
from pipelines.studies import baselines


def _loop_seconds_out(events: pd.DataFrame, n_steps: int, dt: float) -> float:
    """The obvious version: walk each robot's events, open a trip at leave, close it at arrive."""
    total = 0
    for _, ev in events.sort_values("seq").groupby("robot"):
        left = None
        for step, kind in zip(ev["step"], ev["kind"]):
            if kind == "leave":
                assert left is None
                left = step
            elif kind == "arrive":
                total += step - left
                left = None
        if left is not None:
            total += n_steps - left
    return total * dt


def test_design_scales_the_paper_density_and_keeps_the_defaults():
    d = baselines.design("unused", seeds=1)
    assert len(d) == (3 + 2) * 2 * 5
    for c in d:
        n = c["swarm"]["robots"]
        assert c["swarm"]["objects"] == [round(30 * n / 15), round(35 * n / 15)]
        assert sum(c["swarm"]["objects"]) / c["arena"]["side"] ** 2 == pytest.approx(65 / 9, rel=0.05)
        assert c["arena"]["nest_radius"] / c["arena"]["side"] == pytest.approx(0.1)
        assert c["robot"]["speed"] in (0.1, 0.3)
    n15 = [c for c in d if c["swarm"]["robots"] == 15 and c["robot"]["speed"] == 0.1]
    assert {c["arena"]["side"] for c in n15} == {3.0} and {tuple(c["swarm"]["objects"]) for c in n15} == {(30, 35)}
    s1 = [c for c in n15 if c["experiment"] == "baselines_set1"]
    assert sorted(c["algorithm"]["leave"]["rule"] for c in s1) == ["constant", "fixed", "vdr"]
    assert {c["timing"]["duration"] for c in s1} == {180.0} and {c["algorithm"]["leave"]["delta"] for c in s1} == {0.0003}
    s2 = [c for c in n15 if c["experiment"] == "baselines_set2"]
    assert sorted(c["algorithm"]["assign"] for c in s2) == ["proportional", "uniform"]
    assert {c["timing"]["duration"] for c in s2} == {300.0} and {c["algorithm"]["name"] for c in s2} == {"modified"}


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """2 seeds, N in (5, 15), 40 s runs, through the driver; then the analysis."""
    tmp = tmp_path_factory.mktemp("baselines")
    root, out = tmp / "store", tmp / "out"
    assert baselines.main(["run", "--store", str(root), "--seeds", "2", "--n-robots", "5", "15",
                           "--duration", "40", "--n-jobs", "1"]) == 0
    assert baselines.main(["analyse", "--store", str(root), "--out", str(out)]) == 0
    return root, out


@pytest.mark.slow
def test_reduced_run_end_to_end(reduced):
    root, out = reduced
    eff = pd.read_parquet(out / "efficiency.parquet")
    assert list(eff.columns) == baselines.COLUMNS
    assert len(eff) == (3 + 2) * 2 * 2 * 2 and eff["run_id"].is_unique
    assert set(eff["n_robots"]) == {5, 15} and set(eff["cell"]) == {"default", "fast"}
    assert eff.loc[eff.experiment == "baselines_set1", "assign"].isna().all()

    runs = pd.concat([store.read(root, "runs", filters=[("experiment", "==", e)]) for e in baselines.EXPERIMENTS])
    runs = runs.set_index("run_id").loc[eff["run_id"]]
    assert (eff["delivered"].to_numpy() == (runs["delivered_1"] + runs["delivered_2"]).to_numpy()).all()
    assert eff["delivered"].sum() > 0
    assert (eff["efficiency"] == eff["delivered"] / eff["robot_seconds_out"]).all()
    assert (eff["robot_seconds_out"] == eff["robot_seconds_searching"] + eff["robot_seconds_returning"]).all()
    assert (eff[["robot_seconds_searching", "robot_seconds_returning"]] > 0).all().all()
    assert np.allclose(eff["net_energy"], 100.0 * eff["delivered"] - eff["robot_seconds_out"])
    for r, c in zip(eff.itertuples(), runs["config"]):
        c = json.loads(c)
        assert c["swarm"]["robots"] == r.n_robots and c["timing"]["duration"] == 40.0
        # Robots cannot be outside for longer than the run.
        assert 0 < r.robot_seconds_out <= r.n_robots * 40.0

    sample = eff.sample(6, random_state=0)
    for r in sample.itertuples():
        ev = store.read(root, "events", filters=[("experiment", "==", r.experiment), ("run_id", "==", r.run_id)])
        run = runs.loc[r.run_id]
        assert r.robot_seconds_out == pytest.approx(_loop_seconds_out(ev, int(run["n_steps"]), float(run["dt"])))

    fixed = eff.loc[eff.rule == "fixed", "run_id"].tolist()
    rb = store.read(root, "robots", filters=[("experiment", "==", "baselines_set1"), ("run_id", "in", fixed)])
    ev = store.read(root, "events", filters=[("experiment", "==", "baselines_set1"), ("run_id", "in", fixed)])
    assert len(rb) == eff.loc[eff.rule == "fixed", "n_robots"].sum() and len(ev) > 0
    assert (rb["p1_initial"] == 0.04).all() and (rb["p1_final"] == 0.04).all() and (ev["p1"] == 0.04).all()
    vdr = store.read(root, "robots", filters=[("experiment", "==", "baselines_set1"),
                                              ("run_id", "in", eff.loc[eff.rule == "vdr", "run_id"].tolist())])
    assert (vdr["p1_final"] != 0.04).any(), "the VDR should move P1 somewhere in 40 s"

    v = pd.read_csv(out / "verdicts.csv")
    assert len(v) == 3 * 2 * 2 and set(v["verdict"]) <= {"reproduced", "not reproduced"}
    assert ((v["p_value"] < baselines.ALPHA) == (v["verdict"] == "reproduced")).all()
    assert "vdr > fixed" in (out / "verdicts.md").read_text()
    assert "vdr/proportional > vdr/uniform" in (out / "verdicts.md").read_text()
    assert (out / "efficiency.png").stat().st_size > 10_000
    s = pd.read_csv(out / "summary.csv")
    assert ((s["ci_low"] <= s["efficiency"]) & (s["efficiency"] <= s["ci_high"])).all()


def test_verdicts_detect_a_real_difference():
    rng = np.random.default_rng(0)
    rows = []
    for exp, variant, mu in (("baselines_set1", "vdr", 2.0), ("baselines_set1", "constant", 1.0),
                             ("baselines_set1", "fixed", 1.0), ("baselines_set2", "vdr/proportional", 2.0),
                             ("baselines_set2", "vdr/uniform", 1.0)):
        rows += [{"experiment": exp, "variant": variant, "cell": "default", "n_robots": 15,
                  "efficiency": mu + 0.1 * rng.standard_normal()} for _ in range(20)]
    v = baselines.verdicts(pd.DataFrame(rows)).set_index("comparison")
    assert v.loc["vdr > fixed", "verdict"] == "reproduced" and v.loc["vdr > fixed", "p_value"] < 1e-6
    assert v.loc["constant > fixed", "verdict"] == "not reproduced"
    # Set II's claim of interest: proportional assignment beats the fair coin (one-sided that way).
    assert list(v.index) == ["vdr > fixed", "constant > fixed", "vdr/proportional > vdr/uniform"]
    assert v.loc["vdr/proportional > vdr/uniform", "verdict"] == "reproduced"
    flipped = baselines.verdicts(pd.DataFrame(rows).replace({"vdr/proportional": "vdr/uniform",
                                                             "vdr/uniform": "vdr/proportional"}))
    assert flipped.set_index("comparison").loc["vdr/proportional > vdr/uniform", "p_value"] > 0.5


def test_the_efficiency_columns_and_energy_are_pipelines_efficiency():
    assert baselines.ENERGY_PER_ITEM == efficiency.ENERGY_PER_ITEM
    measured = [c for c in efficiency.COLUMNS if c not in ("run_id", "t")]
    assert [c for c in baselines.COLUMNS if c in measured] == measured
    assert baselines.COLUMNS.index("robot_seconds_searching") == baselines.COLUMNS.index("robot_seconds_out") + 1


def test_analyse_without_runs_says_how_to_make_them(tmp_path):
    assert baselines.main(["analyse", "--store", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
