"""The adaptation study (pipelines.adaptation): the design, the held-out choice of the best fixed
P1, efficiency recomputed from the event log by an independent loop, gains and the report section."""
import math
from dataclasses import asdict

import numpy as np
import pandas as pd
import pytest

from forage import store
from forage.config import NestConfig, ThresholdConfig, config_hash, from_dict
from pipelines.base import compose, nested
from pipelines.report import page
from pipelines.studies.adaptation import cli, design, gain, section
from pipelines.stats import pvalues
from test_efficiency import _dry_loop, nest_from_events   # the obvious nest energy, from the event log
from test_efficiency import _loop as obvious_loop  # the independent loop over the event log

UNIT = 20.0         # read-out unit of the reduced runs (s): they last 5 x UNIT
REDUCED = ["--n-robots", "2", "10", "--speeds", "0.1", "--supplies", "respawn", "rate:0.1",
           "--seeds", "3", "--selection-seeds", "2", "--paper-duration", str(UNIT), "--n-jobs", "1"]



def test_design_holds_the_arena_fixed_and_scores_on_other_seeds_than_it_selects_on():
    d = design.Design("unused")
    set1 = compose.compose("set1")
    runs = d.stage1()
    cells = len(design.N_ROBOTS) * len(design.SPEEDS) * len(design.SUPPLIES)
    per_cell = (3 + len(design.THRESHOLDS)) * design.SEEDS + len(design.P1_GRID) * design.SELECTION_SEEDS
    assert len(runs) == cells * per_cell
    assert {c["arena"]["side"] for c in runs} == {3.0} and {tuple(c["swarm"]["objects"]) for c in runs} == {(30, 35)}
    assert {c["swarm"]["robots"] for c in runs} == set(design.N_ROBOTS)
    assert {c["timing"]["duration"] for c in runs} == {5 * set1["timing"]["duration"]}
    fixed = [c for c in runs if c["algorithm"]["leave"]["rule"] == "fixed"]
    grid = {c["algorithm"]["leave"]["p_initial"] for c in fixed if c["seed"] >= design.SELECTION_SEED}
    assert grid == set(design.P1_GRID) and min(grid) == 0.0 and max(grid) == 1.0   # both bounds
    scored_fixed = [c for c in fixed if c["seed"] < design.SELECTION_SEED]
    assert {c["algorithm"]["leave"]["p_initial"] for c in scored_fixed} == {set1["algorithm"]["leave"]["p_initial"]}
    adaptive = [c for c in runs if c["algorithm"]["leave"]["rule"] != "fixed"]
    assert max(c["seed"] for c in adaptive) < design.SELECTION_SEED
    # Fixed P1 = p_initial is Set I's config with rule=fixed (5 x its duration), bounds untouched.
    c = next(c for c in scored_fixed if c["swarm"]["robots"] == 15 and c["robot"]["speed"] == 0.1 and c["supply"]["name"] == "respawn")
    ref = nested.copy(compose.compose("adaptation"))
    ref["algorithm"]["leave"]["rule"] = "fixed"
    ref["seed"], ref["store"]["root"] = c["seed"], "unused"
    assert config_hash(from_dict(c)) == config_hash(from_dict(ref))
    for c in runs[:: max(1, len(runs) // 200)]:
        from_dict(c)       # every config validates
    # The response thresholds: the model's defaults but the response and learning, on the scored
    # seeds, and otherwise the VDR's config of the same cell and seed.
    th = [c for c in runs if c["algorithm"]["name"] == "threshold"]
    assert len(th) == cells * len(design.THRESHOLDS) * design.SEEDS and max(c["seed"] for c in th) < design.SELECTION_SEED
    defaults = asdict(ThresholdConfig())
    for name, choice in design.THRESHOLDS.items():
        mine = [c for c in th if design.threshold_allocation(c["algorithm"]["threshold"]) == name]
        assert len(mine) == cells * design.SEEDS
        assert all(c["algorithm"]["threshold"] == {**defaults, **choice} for c in mine)
    assert {design.threshold_allocation(c["algorithm"]["threshold"]) for c in th} == set(design.THRESHOLDS)
    assert design.THRESHOLDS["threshold_learn"] == {"response": "sigmoid", "learn": True}
    assert all(c["nest"] == asdict(NestConfig()) for c in runs)     # the model's default nest, every run
    key = lambda c: (c["swarm"]["robots"], c["robot"]["speed"], str(c["supply"]), c["seed"])
    vdr = {key(c): c for c in runs
           if c["algorithm"]["name"] != "threshold" and c["algorithm"]["leave"]["rule"] == "vdr"}
    for c in th[:: 97]:
        twin = vdr[key(c)]
        assert {k: v for k, v in c.items() if k != "algorithm"} == {k: v for k, v in twin.items() if k != "algorithm"}
    with pytest.raises(ValueError, match="none of the study's allocations"):
        design.threshold_allocation({**defaults, "response": "pkg.mod:fn"})


def test_the_best_fixed_p1_is_chosen_on_the_held_out_seeds_only():
    rows = []
    for p1, sel, scored in ((0.001, 10.0, 50.0), (0.04, 30.0, 0.0), (1.0, 20.0, 100.0)):
        for seed, value in ((1000, sel), (1001, sel), (0, scored), (1, scored)):
            rows.append({"supply": "respawn", "supply_rate": None, "n_robots": 5, "speed": 0.1, "duration": 100.0,
                         "factor": 5, "t": 100.0, "rule": "fixed", "p1_fixed": p1, "seed": seed,
                         "role": "selection" if seed >= 1000 else "scored", "net_energy": value, "efficiency": 0.01})
    best = gain.select(pd.DataFrame(rows))
    assert best["best_p1"].tolist() == [0.04] and best["best_at_edge"].tolist() == [""]
    low = gain.select(pd.DataFrame(rows).assign(net_energy=lambda d: np.where(d["p1_fixed"] == 0.001, 99.0, 0.0)))
    assert low["best_at_edge"].tolist() == ["lowest"]


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("adaptation")
    root, out = tmp / "store", tmp / "out"
    assert cli.main(["run", "--store", str(root), *REDUCED]) == 0
    assert cli.main(["analyse", "--store", str(root), "--out", str(out)]) == 0
    return root, out


def test_efficiency_table_recomputed_from_the_event_log(reduced):
    root, out = reduced
    eff = pd.read_parquet(out / "adaptation" / "efficiency.parquet")
    assert list(eff.columns) == design.COLUMNS
    runs = store.read(root, "runs", filters=[("experiment", "==", "adaptation")])
    assert set(eff["run_id"]) == set(runs["run_id"]) and len(eff) == 2 * len(runs)
    assert set(eff["t"]) == {UNIT, 5 * UNIT} and set(eff["factor"]) == {1, 5}
    assert eff.loc[eff["rule"] != "fixed", "p1_fixed"].isna().all() and eff.loc[eff["rule"] == "fixed", "p1_fixed"].notna().all()
    assert set(eff["supply"]) == {"respawn", "rate"} and eff.loc[eff["supply"] == "rate", "supply_rate"].eq(0.1).all()
    ev = store.read(root, "events", filters=[("experiment", "==", "adaptation")])
    dt = 0.1
    sample = eff.groupby(["rule", "supply", "factor"]).head(2)
    n_steps = runs.set_index("run_id")["n_steps"]
    for r in sample.itertuples():
        want = obvious_loop(ev[ev["run_id"] == r.run_id], n_steps[r.run_id], dt, r.t)
        assert r.delivered == want["delivered"]
        for col in ("robot_seconds_searching", "robot_seconds_returning", "robot_seconds_out"):
            assert math.isclose(getattr(r, col), want[col], abs_tol=1e-9)
        assert math.isclose(r.net_energy, 100.0 * want["delivered"] - want["robot_seconds_out"], abs_tol=1e-6)
    # At the full duration the deliveries are the runs table's.
    full = eff[eff["factor"] == 5].set_index("run_id")
    tot = runs.set_index("run_id")[["delivered_1", "delivered_2"]].sum(axis=1)
    assert (full["delivered"] == tot.reindex(full.index)).all()
    # The rate supply starts empty: fewer deliveries at 1x than under respawn, on average.
    one = eff[eff["factor"] == 1].groupby("supply")["delivered"].mean()
    assert one["rate"] < one["respawn"]
    assert set(eff["rule"]) == {"vdr", "constant", "fixed", *design.THRESHOLDS}
    assert (eff.groupby("rule")["seed"].max().drop("fixed") < design.SELECTION_SEED).all()


def test_the_dry_risk_recomputed_from_the_event_log_and_the_configured_costs(reduced):
    root, out = reduced
    eff = pd.read_parquet(out / "adaptation" / "efficiency.parquet")
    assert eff[["nest_energy", "dry_fraction", "nest_sample_s"]].notna().all().all() and (eff["nest_sample_s"] == 10.0).all()
    runs = store.read(root, "runs", filters=[("experiment", "==", "adaptation")]).set_index("run_id")
    ev = store.read(root, "events", filters=[("experiment", "==", "adaptation"), ("kind", "in", ["leave", "arrive"])])
    nest = NestConfig()                     # the study runs the model's default nest
    sample = pd.concat([eff[eff["rule"].isin(design.THRESHOLDS)].groupby(["rule", "supply", "factor"]).head(2),
                        eff[eff["rule"] == "vdr"].groupby(["supply", "factor"]).head(1),
                        eff[eff["first_dry_s"].notna()].head(3)])
    assert sample["first_dry_s"].notna().any()          # the case the check is for: a nest that ran dry
    for r in sample.itertuples():
        run = runs.loc[r.run_id]
        every = round(10.0 / run["dt"])
        want = nest_from_events(ev[ev["run_id"] == r.run_id], int(run["n_robots"]), int(run["n_steps"]), float(run["dt"]),
                                nest, every)
        frac, first = _dry_loop(want, r.t)
        assert r.dry_fraction == pytest.approx(frac), r.run_id
        assert (math.isnan(first) and math.isnan(r.first_dry_s)) or r.first_dry_s == pytest.approx(first)
        assert r.nest_energy == pytest.approx([e for t, e in want if t <= r.t + 1e-9][-1], abs=1e-9)
    # docs/analysis.md: the nest's energy is the study's metric at E = e / (c_o - c_r), shifted by
    # the cost of resting, E(t) = E0 - c_r N t + e delivered - (c_o - c_r) (robot-seconds out +
    # dt x robots out at t: the nest charges a robot out from the step it leaves in).
    nt = store.read(root, "nest", filters=[("experiment", "==", "adaptation")], columns=["run_id", "t", "robots_out"])
    e = eff.merge(nt, on=["run_id", "t"], how="left", validate="one_to_one")
    assert e["robots_out"].notna().all()
    dc = nest.cost_out - nest.cost_resting
    want = (nest.energy_initial - nest.cost_resting * e["n_robots"] * e["t"] + nest.energy_per_item * e["delivered"]
            - dc * (e["robot_seconds_out"] + 0.1 * e["robots_out"]))
    np.testing.assert_allclose(e["nest_energy"], want, atol=1e-6)


def test_gain_table_is_computed_from_the_efficiency_table(reduced):
    root, out = reduced
    eff = pd.read_parquet(out / "adaptation" / "efficiency.parquet")
    g = pd.read_parquet(out / "adaptation" / "gain.parquet")
    assert len(g) == 2 * 2 * 2               # 2 N x 2 supplies x 2 read-outs
    for r in g.itertuples():
        cell = eff[(eff["n_robots"] == r.n_robots) & (eff["supply"] == r.supply) & (eff["factor"] == r.factor)]
        sel = cell[(cell["role"] == "selection") & (cell["rule"] == "fixed")]
        assert r.best_p1 == sel.groupby("p1_fixed")["net_energy"].mean().idxmax()
        scored = cell[cell["role"] == "scored"]
        vdr = scored[scored["rule"] == "vdr"]
        best = scored[(scored["rule"] == "fixed") & np.isclose(scored["p1_fixed"], r.best_p1)]
        assert r.runs_vdr == 3 and r.runs_best_fixed == 3 and set(best["seed"]) == {0, 1, 2}
        want = vdr["efficiency"].mean() / best["efficiency"].mean()     # NaN: no robot went out in any run
        got = r.vdr_vs_best_fixed_efficiency_ratio
        assert (not math.isfinite(want) and math.isnan(got)) or math.isclose(got, want)
        assert math.isclose(r.vdr_vs_best_fixed_net_energy_difference, vdr["net_energy"].mean() - best["net_energy"].mean(),
                            abs_tol=1e-9)
        if not math.isnan(got):
            assert r.vdr_vs_best_fixed_efficiency_low <= got <= r.vdr_vs_best_fixed_efficiency_high
        for name in design.THRESHOLDS:
            th = scored[scored["rule"] == name]
            assert getattr(r, f"runs_{name}") == 3 and set(th["seed"]) == {0, 1, 2}
            for base, runs_ in (("vdr", vdr), ("best_fixed", best)):
                c = f"{name}_vs_{base}_net_energy"
                assert math.isclose(getattr(r, f"{c}_difference"), th["net_energy"].mean() - runs_["net_energy"].mean(),
                                    abs_tol=1e-9)
                assert getattr(r, f"{c}_low") <= getattr(r, f"{c}_difference") <= getattr(r, f"{c}_high")
                assert getattr(r, f"{c}_verdict") in {"higher", "lower", "no difference"}
    for f, gf in g.groupby("factor"):
        np.testing.assert_allclose(gf["vdr_vs_best_fixed_net_energy_p_holm"],
                                   pvalues.holm(gf["vdr_vs_best_fixed_net_energy_p"].to_numpy()))
    sig = g["vdr_vs_best_fixed_net_energy_p_holm"] < pvalues.ALPHA
    assert (g.loc[~sig, "vdr_vs_best_fixed_net_energy_verdict"] == "no difference").all()
    assert set(g["vdr_vs_best_fixed_net_energy_verdict"]) <= {"higher", "lower", "no difference"}


def test_section_and_report_show_the_study(reduced, tmp_path):
    root, out = reduced
    md = (out / "adaptation" / "section.md").read_text()
    assert md.startswith("## When adaptation pays")
    for a, b in design.COMPARISONS:
        assert f"{section.NAMES[a]} against {section.NAMES[b]}, net energy" in md
    for f in ("efficiency.png", "net_energy.png", "map.png"):
        assert (out / "adaptation" / f).stat().st_size > 10_000
    g = pd.read_parquet(out / "adaptation" / "gain.parquet")
    n_hi = int((g[g["factor"] == 5]["vdr_vs_best_fixed_net_energy_verdict"] == "higher").sum())
    assert f"the VDR against the best fixed P1, net energy: higher in {n_hi} of 4 cells" in md
    # The section opens with its counts table and the map; the cell-by-cell lists are folded.
    head = md[: md.index("<!-- fold: ")]
    n_lo = int((g[g["factor"] == 5]["vdr_vs_best_fixed_net_energy_verdict"] == "lower").sum())
    assert f"| the VDR vs the best fixed P1 | net energy | 5x | {n_hi} | {n_lo} | {4 - n_hi - n_lo} |" in head
    assert "![vdr / best fixed over N x supply](../adaptation/map.png)" in head and "Higher: " not in head
    from pipelines.base import text
    main, folds = text.unfold(md)
    assert [t for t, _ in folds] == [f"At {f}x the paper's duration ({f * UNIT:g} s): every comparison, cell by cell" for f in (1, 5)]
    assert "Higher: " in folds[1][1] and "Higher: " not in main
    for name in design.THRESHOLDS:
        assert f"{section.NAMES[name]} against the best fixed P1, net energy" in md
        assert f"{section.NAMES[name]} against the VDR, efficiency" in md
        assert (out / "adaptation" / f"map_{name}.png").stat().st_size > 10_000
        n_lo = int((g[g["factor"] == 5][f"{name}_vs_vdr_net_energy_verdict"] == "lower").sum())
        assert f"{section.NAMES[name]} against the VDR, net energy: higher in " in md and f"lower in {n_lo}," in md
    assert (out / "adaptation" / "dry.png").stat().st_size > 10_000
    # The dry table: per allocation and read-out, from the efficiency table's scored runs.
    eff = pd.read_parquet(out / "adaptation" / "efficiency.parquet")
    dry = pd.read_parquet(out / "adaptation" / "dry.parquet")
    assert set(dry["allocation"]) == {"vdr", "constant", "fixed_p_initial", "best_fixed", *design.THRESHOLDS}
    assert len(dry) == 7 * len(g) and (dry["runs"] == 3).all()
    assert "### The nest's risk of running dry" in md and "sampled every 10 s" in md
    for name in design.THRESHOLDS:
        for f in (1, 5):
            runs_ = eff[(eff["rule"] == name) & (eff["factor"] == f)]
            share = runs_.groupby(["supply", "n_robots"])["dry_fraction"].mean().mean()
            ever = runs_["first_dry_s"].notna().mean()
            assert f"| {name} | {f}x ({f * UNIT:g} s) | {share:.2f} | {100 * ever:.0f} % |" in md
    assert page.adaptation_section(out) == md
    assert page.adaptation_section(tmp_path) == page.NO_ADAPTATION


def test_verdicts_find_a_real_difference_and_none_where_there_is_none():
    rng = np.random.default_rng(0)
    rows = []
    for n, shift in ((5, 300.0), (10, 0.0)):
        for rule, p1, mu in (("vdr", None, 1000 + shift), ("constant", None, 1000.0), ("fixed", 0.04, 1000.0),
                             ("threshold_step", None, 1000 - shift), ("threshold_sigmoid", None, 1000.0),
                             ("threshold_learn", None, 1000 + shift)):
            for seed in range(20):
                v = rng.normal(mu, 50)
                rows.append({"supply": "respawn", "supply_rate": None, "n_robots": n, "speed": 0.1, "duration": 100.0,
                             "factor": 5, "t": 100.0, "rule": rule, "p1_fixed": p1 if p1 else math.nan, "seed": seed,
                             "role": "scored", "net_energy": v, "efficiency": v / 1e5})
        for seed in (1000, 1001):
            rows.append({"supply": "respawn", "supply_rate": None, "n_robots": n, "speed": 0.1, "duration": 100.0,
                         "factor": 5, "t": 100.0, "rule": "fixed", "p1_fixed": 0.04, "seed": seed,
                         "role": "selection", "net_energy": 1.0, "efficiency": 1.0})
    g = gain.gain(pd.DataFrame(rows), 0.04).set_index("n_robots")
    assert g.loc[5, "vdr_vs_best_fixed_net_energy_verdict"] == "higher"
    assert g.loc[10, "vdr_vs_best_fixed_net_energy_verdict"] == "no difference"
    assert g.loc[5, "fixed_p_initial_vs_best_fixed_net_energy_difference"] == 0.0
    assert g["vdr_gap_closed"].isna().all()          # the best fixed P1 is p_initial: no gap to close
    assert g.loc[5, "threshold_step_vs_best_fixed_net_energy_verdict"] == "lower"
    assert g.loc[5, "threshold_step_vs_vdr_net_energy_verdict"] == "lower"
    assert g.loc[5, "threshold_learn_vs_best_fixed_net_energy_verdict"] == "higher"
    assert g.loc[5, "threshold_learn_vs_vdr_net_energy_verdict"] == "no difference"
    assert (g.loc[10, [f"{t}_vs_{b}_net_energy_verdict" for t in design.THRESHOLDS for b in ("vdr", "best_fixed")]]
            == "no difference").all()


def test_a_rejected_config_writes_nothing(tmp_path, capsys):
    root = tmp_path / "store"
    assert cli.main(["run", "--store", str(root), "--speeds", "5.0", "--n-robots", "2", "--seeds", "1",
                            "--selection-seeds", "1", "--paper-duration", "20"]) == 2
    assert "robot.speed" in capsys.readouterr().err
    assert not root.exists() or not any(root.rglob("*.parquet"))
    assert cli.main(["analyse", "--store", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2


def test_settle_time_is_the_first_sample_after_which_p1_stays_near_its_final_level():
    t = np.arange(0.0, 100.0, 10.0)
    p = np.array([0.04, 0.03, 0.02, 0.012, 0.011, 0.0101, 0.01, 0.01, 0.01, 0.01])
    settle, start, end = gain.settle_time(t, p)
    assert (start, end) == (0.04, 0.01) and settle == 30.0       # within 0.003 of 0.01 from t = 30 on
    assert gain.settle_time(t, np.full(10, 0.04))[0] == 0.0
    fine = np.arange(100.0)
    drift = np.where(fine < 95, 0.01, 0.03)                       # still moving in the last samples
    drift[0] = 0.04
    assert math.isnan(gain.settle_time(fine, drift)[0])
