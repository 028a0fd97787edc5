"""The regime study: the design, runs stopped at t, the cells table recomputed from the store, the
report section (pipelines.studies.regime: design, table, section)."""
import json
import math

import numpy as np
import pandas as pd
import pytest

from forage import store
from forage.config import from_dict
from forage.model import Model
from pipelines.base import compose, load, nested, text
from pipelines.report import check, page, verdicts
from pipelines.studies.regime import cli as regime_cli, design, section as regime_section, table
from pipelines.stats import bimodality, rule_replay, streak_lengths

UNIT = 30.0         # the read-out unit of the reduced runs (s, above the search times): runs last 5 x UNIT
SEEDS = 3
N_CELLS = 3


def test_design_spans_the_ranges_in_balanced_levels():
    p = design.points(64)
    assert list(p.columns) == ["cell", *design.INPUTS] and list(p["cell"]) == list(range(1, 65))
    for key, spec in design.INPUTS.items():
        if isinstance(spec, design.Continuous):
            assert spec.low <= p[key].min() < spec.low + 0.1 * (spec.high - spec.low)
            assert spec.high - 0.1 * (spec.high - spec.low) < p[key].max() <= spec.high
            # Space-filling: every eighth of the range holds 8 of the 64 cells (Sobol balance).
            bins = np.floor((p[key] - spec.low) / (spec.high - spec.low) * 8).clip(0, 7)
            assert np.bincount(bins.astype(int), minlength=8).min() >= 6
        else:
            assert set(p[key]) == set(spec.values)
            assert p[key].value_counts().nunique() == 1      # equal counts per level
    # 8 shape groups (radius x dt) of 8 cells each: the mixed batches.
    assert p.groupby(["swarm.object_radius", "timing.dt"]).size().tolist() == [8] * 8
    assert design.points(5).equals(p.head(5))                  # a reduced design is part of the full one


def test_design_keeps_the_papers_tables_and_is_valid_everywhere():
    d = design.design("unused", n_cells=64, seeds=1)
    assert len(d) == 2 * 65
    set1, set2 = compose.compose("set1"), compose.compose("set2")
    varied = set(design.INPUTS) | {"timing.duration", "record.every", "experiment", "store.root", "seed"}
    flat = lambda c: {k: json.dumps(v) for k, v in _flatten(c).items() if k not in varied}
    for c in d:
        paper = set1 if c["experiment"] == "regime_set1" else set2
        assert flat(c) == flat(paper), "only the regime's inputs, the duration and the sampling may differ"
        unit = paper["timing"]["duration"]
        assert c["timing"]["duration"] == 5 * unit and c["record"]["every"] == unit
        m = Model.from_config(from_dict(c))                      # validates: speed x dt <= radius, multiples of dt
        assert m.n_steps == round(5 * unit / c["timing"]["dt"])
    defaults = [c for c in d if c["robot"]["speed"] == 0.1 and c["timing"]["dt"] == 0.1]
    assert len(defaults) == 2 and all(c["arena"]["side"] == 3.0 and c["robot"]["heading_noise"] == 0.15 for c in defaults)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_cell_ids_match_the_design_and_name_strangers(caplog):
    defaults = compose.compose("regime_set1")
    p = design.points(4)
    cfgs = [nested.copy(defaults) for _ in range(3)]
    for key in design.INPUTS:
        nested.put(cfgs[1], key, float(p.loc[2, key]))       # design point 3
    nested.put(cfgs[2], "robot.speed", 0.4321)
    assert table.cell_ids(cfgs, defaults, 4) == [0, 3, 65]
    assert "outside the design" in caplog.text


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """N_CELLS design cells + the defaults, SEEDS seeds, 5 x UNIT s, through the CLI; the paper's sets
    at duration UNIT with the same seeds beside them; then the analysis and the report."""
    from pipelines.__main__ import run as pipelines_run
    from forage import runs

    tmp = tmp_path_factory.mktemp("regime")
    root, out = tmp / "store", tmp / "out"
    assert regime_cli.main(["run", "--store", str(root), "--cells", str(N_CELLS), "--seeds", str(SEEDS),
                        "--paper-duration", str(UNIT), "--n-jobs", "1"]) == 0
    paper = []
    for name in ("set1", "set2"):
        base = compose.compose(name)
        for seed in range(SEEDS):
            c = json.loads(json.dumps(base))
            c["timing"]["duration"], c["record"]["every"], c["seed"], c["store"]["root"] = UNIT, UNIT, seed, str(root)
            paper.append(from_dict(c))
    assert {o.status for o in runs.execute(paper, n_jobs=1)} == {"done"}
    assert regime_cli.main(["analyse", "--store", str(root), "--out", str(out), "--n-jobs", "2"]) == 0
    pipelines_run(root, out)
    return root, out


@pytest.mark.slow
def test_cells_table_has_the_issues_columns(reduced):
    _, out = reduced
    df = pd.read_parquet(out / "regime" / "cells.parquet")
    assert len(df) == 2 * (N_CELLS + 1) * len(design.FACTORS)
    need = ["experiment", "cell", "t", *design.INPUTS, "runs", "run_ids", "trips_per_robot", "mean_q",
            "p1_longest_success", "p1_longest_failure", "p1_streak_needed_success", "p1_streak_needed_failure",
            "p1_at_min", "p1_at_max", "p1_bc", "p1_dip_p", "forager_gof_p", "forager_d_low", "forager_d_high",
            "forager_smallest_margin", "forager_equivalence_p", "forager_difference_p", "forager_decision", "kappa",
            *(f"{c}_verdict" for c in table.CLAIMS)]
    assert not [c for c in need if c not in df.columns]
    assert sorted(df["t"].unique()) == [UNIT * f for f in design.FACTORS]
    assert (df["runs"] == SEEDS).all() and df["run_ids"].map(len).eq(SEEDS).all()
    s1, s2 = df[df.experiment == "regime_set1"], df[df.experiment == "regime_set2"]
    assert s1["subtask_type1_verdict"].isna().all() and s1["preferences_verdict"].isna().all() and s1["kappa"].isna().all()
    ok = {"reproduced", "not reproduced", "inconclusive", "partly reproduced"}
    assert set(s2["preferences_verdict"]) <= ok and set(s1["task_allocation_verdict"]) <= ok
    # The streak needed is the rule's, replayed: Set I's P1 (delta 0.0003) needs 16 successes to p_max.
    assert set(s1["p1_streak_needed_success"]) == {rule_replay.needed_streak("vdr", 0.04, 0.002, 0.08, 0.0003, True)}
    # Replaying each robot's outcomes up to t gives its sampled value at t: log and samples agree.
    assert (s1["p1_replay_error"] == 0).all() and s1["pobj1_replay_error"].isna().all()
    assert (s2[["p1_replay_error", "pobj1_replay_error", "pobj2_replay_error"]] == 0).all().all()
    # Trips pile up with time in every cell.
    assert (df.groupby(["experiment", "cell"])["trips_per_robot"].diff().dropna() >= 0).all()


@pytest.mark.slow
def test_cells_values_recompute_from_the_store(reduced):
    """A sample of rows, recomputed from the raw tables with no code of pipelines.base.load or the regime table."""
    root, out = reduced
    df = pd.read_parquet(out / "regime" / "cells.parquet")
    for _, r in df.sample(6, random_state=1).iterrows():
        only = [("experiment", "==", r["experiment"]), ("run_id", "in", list(r["run_ids"]))]
        runs = store.read(root, "runs", filters=only)
        assert len(runs) == r["runs"]
        cfg = json.loads(runs["config"].iloc[0])
        assert all(math.isclose(nested.get(cfg, k), r[k]) for k in design.INPUTS)
        n = round(r["t"] / cfg["timing"]["dt"])
        ev = store.read(root, "events", filters=only)
        ev = ev[ev["step"] <= n]
        tr = store.read(root, "trajectories", filters=only)
        p1 = tr.loc[tr["step"] == n, "p1"].to_numpy()
        robots = len(runs) * cfg["swarm"]["robots"]
        assert len(p1) == robots
        assert r["trips_per_robot"] == pytest.approx((ev["kind"] == "leave").sum() / robots)
        delivered = ((ev["kind"] == "arrive") & (ev["object_type"] > 0)).sum()
        assert r["mean_q"] == pytest.approx(delivered / (delivered + (ev["kind"] == "timeout").sum()))
        lv = cfg["algorithm"]["leave"]
        assert r["p1_at_max"] == pytest.approx(np.mean(np.abs(p1 - lv["p_max"]) < 1e-12))
        assert r["p1_at_min"] == pytest.approx(np.mean(np.abs(p1 - lv["p_min"]) < 1e-12))
        bc = bimodality.bimodality_coefficient(p1)
        assert (math.isnan(bc) and math.isnan(r["p1_bc"])) or r["p1_bc"] == pytest.approx(bc)
        # The verdicts follow from the row's own numbers by the report's rules.
        s = {"dip_pvalue": r["p1_dip_p"], "bimodality_coefficient": r["p1_bc"], "span": r["p1_span"]}
        assert r["task_allocation_verdict"] == verdicts.verdict("two_peaks", s)
        eq = {"decision": r["forager_decision"], "pvalue_equivalence": r["forager_equivalence_p"],
              "pvalue_difference": r["forager_difference_p"]}
        assert r["binomial_foragers_verdict"] == verdicts.verdict("binomial", {"equivalence": eq})
        if r["forager_decision"] != "undefined":
            assert r["forager_d_low"] <= r["forager_dispersion"] <= r["forager_d_high"]
            assert (r["forager_decision"] == "equivalent") == (r["forager_smallest_margin"] < verdicts.MARGIN)


@pytest.mark.slow
def test_the_default_cell_at_1x_is_the_papers_experiment(reduced):
    """A trial's state at t does not depend on its future: the default cell read at UNIT equals the
    paper's set run for UNIT seconds with the same seeds, robot for robot and event for event."""
    root, _ = reduced
    for name, paper in design.EXPERIMENTS.items():
        default = next(c for c in load.cells(root, name) if table.inputs(c.config) == table.inputs(compose.compose(name)))
        stopped = default.until(UNIT)
        ref = load.load(root, paper)
        cols = ["seed", "robot", "p1_final", "pobj1_final", "pobj2_final", "trips", "successes", "failures"]
        pd.testing.assert_frame_equal(stopped.robots[cols].reset_index(drop=True), ref.robots[cols].reset_index(drop=True))
        ecols = ["seed", "robot", "seq", "step", "kind", "object_type", "p1", "pobj1", "pobj2", "x", "y"]
        pd.testing.assert_frame_equal(stopped.events[ecols].reset_index(drop=True), ref.events[ecols].reset_index(drop=True))
        for k in (1, 2):
            assert list(stopped.runs[f"delivered_{k}"]) == list(ref.runs[f"delivered_{k}"])
        with pytest.raises(load.MissingData, match="not sampled"):
            default.until(UNIT * 1.5)


@pytest.mark.slow
def test_section_figures_and_report(reduced):
    _, out = reduced
    d = out / "regime"
    s = json.loads((d / "regime.json").read_text())
    assert len(s["claims"]) == 2 + 5 and all(c["cells"] == N_CELLS for c in s["claims"])
    conv = pd.DataFrame(s["convergence"])
    assert sorted(conv.factor[conv.experiment == "regime_set2"]) == list(design.FACTORS)
    df = pd.read_parquet(d / "cells.parquet")
    for c in s["claims"]:
        col = f"{c['claim']}_verdict"
        e = df[(df.experiment == c["experiment"]) & (df.cell > 0)]
        assert c["reproduced"] == {str(f): int((g[col] == "reproduced").sum()) for f, g in e.groupby("factor")}
        assert c["sentence"].startswith(regime_section.SET_LABELS[c["experiment"]])
    for name in s["figures"].values():
        assert (d / name).stat().st_size > 10_000
    section = (d / "section.md").read_text()
    assert section.startswith("## Where the paper's claims hold") and "Convergence at the defaults" in section
    md = (out / "report" / "index.md").read_text()
    # the section's folds (the indices) go to the report's appendix, the rest is there as written
    main, folds = text.unfold(section)
    assert main in md and all(body in md for _, body in folds)
    assert "Where the paper&#x27;s claims hold" in (out / "report" / "index.html").read_text()
    # it opens with the counts per verdict of every claim and read-out, then the maps
    head = section[: section.index("\n- ")]
    for c in s["claims"]:
        for f, v in c["verdicts"].items():
            row = (f"| {regime_section.SET_LABELS[c['experiment']]} | {regime_section.CLAIM_LABELS[c['claim']]} | {f}x | "
                   + " | ".join(str(v.get(k, 0)) for k in regime_section.VERDICT_ORDER))
            assert row in head
    assert "![map_regime_set1](../regime/regime_map_regime_set1.png)" in head
    assert check.problems(out, ["set1", "set2"], regime=True) == []


def test_report_says_when_the_regime_study_is_absent(tmp_path):
    assert page.regime_section(tmp_path) == page.NO_REGIME
    assert any("missing regime output" in p for p in check.regime_problems(tmp_path))


def test_best_split_finds_the_threshold_and_refuses_trivial_cases():
    rows = pd.DataFrame({"trips_per_robot": [2, 4, 8, 16, 32, 64], "mean_q": [0.5, 0.1, 0.9, 0.2, 0.8, 0.3],
                         "verdict": ["not reproduced"] * 3 + ["reproduced"] * 3})
    b = regime_section.best_split(rows, candidates=("mean_q", "trips_per_robot"))
    assert (b["conditions"], b["balanced_accuracy"]) == ([("trips_per_robot", ">=", 12.0)], 1.0)
    assert (b["reproduced_inside"], b["inside"], b["reproduced_outside"], b["outside"]) == (3, 3, 0, 3)
    assert regime_section.best_split(rows.assign(verdict="reproduced"), candidates=("mean_q",)) is None
    assert regime_section.best_split(rows.assign(verdict="not reproduced"), candidates=("mean_q",)) is None
    text = regime_section.sentence("regime_set1", "task_allocation", {1: 3, 2: 4, 5: 6}, 64, b, {1: "not reproduced"})
    assert "reproduced in 3 at 1x, 4 at 2x, 6 at 5x the paper's duration, of 64 design cells" in text
    assert "it holds where trips per robot >= 12 (reproduced in 3 of the 3 read-outs there" in text
    assert "in the default cell it is not reproduced at 1x" in text


def test_best_split_takes_a_band_only_when_it_pays():
    """Reproduced where many trips AND q in a band: no single threshold separates it, the pair does."""
    rng = np.random.default_rng(3)
    trips, q = rng.uniform(1, 100, 300), rng.uniform(0, 1, 300)
    hit = (trips >= 40) & (q <= 0.7)
    rows = pd.DataFrame({"trips_per_robot": trips, "mean_q": q,
                         "verdict": np.where(hit, "reproduced", "not reproduced")})
    one = regime_section.best_split(rows, candidates=("trips_per_robot", "mean_q"))
    two = regime_section.best_split(rows, candidates=("trips_per_robot", "mean_q"), pair=("trips_per_robot", "mean_q"))
    assert len(one["conditions"]) == 1 and one["balanced_accuracy"] < 0.9
    assert two["balanced_accuracy"] == 1.0 and [c[:2] for c in two["conditions"]] == [("trips_per_robot", ">="), ("mean_q", "<=")]
    assert 35 < two["conditions"][0][2] < 45 and 0.65 < two["conditions"][1][2] < 0.75
    # A pair that does not gain enough keeps the single condition.
    easy = rows.assign(verdict=np.where(trips >= 40, "reproduced", "not reproduced"))
    assert len(regime_section.best_split(easy, ("trips_per_robot", "mean_q"), pair=("trips_per_robot", "mean_q"))["conditions"]) == 1


def test_streak_lines_are_the_rules_arithmetic():
    lines = regime_section.streak_lines(6, 8, q=[0.5, 0.9])
    assert list(lines["to_max"]) == list(streak_lengths.trips_needed(np.array([0.5, 0.9]), 6))
    assert list(lines["to_min"]) == list(streak_lengths.trips_needed(np.array([0.5, 0.1]), 8))
    assert np.isfinite(lines["to_max"]).all() and np.isfinite(lines["to_min"].iloc[0])
    assert lines["to_max"].iloc[1] < lines["to_max"].iloc[0]          # surer successes need fewer trips
    assert lines["to_min"].iloc[1] > lines["to_min"].iloc[0]          # and more to fail 8 times in a row


def test_a_bad_design_is_refused_before_anything_is_written(tmp_path, capsys):
    root = tmp_path / "store"
    assert regime_cli.main(["run", "--store", str(root), "--cells", "1", "--seeds", "1", "--paper-duration", "-5"]) == 2
    assert "timing.duration=-25" in capsys.readouterr().err and not root.exists()
    with pytest.raises(SystemExit):
        regime_cli.main(["run", "--store", str(root), "--cells", "-1"])
    assert not root.exists()


@pytest.mark.slow
def test_the_cells_table_reads_one_cell_at_a_time(reduced, monkeypatch, tmp_path):
    """Peak memory is set by the largest cell: no read of the tables asks for more than one cell's runs,
    and the table is the one the analysis wrote."""
    root, out = reduced
    asked = []
    real = load._tables
    monkeypatch.setattr(load, "_tables", lambda r, name, ids: asked.append(len(ids)) or real(r, name, ids))
    df = table.table(root, list(design.EXPERIMENTS), n_jobs=1)
    assert len(asked) == 2 * (N_CELLS + 1) and max(asked) == SEEDS
    df.to_parquet(tmp_path / "cells.parquet", index=False)        # the same round trip as the written table
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "cells.parquet"), pd.read_parquet(out / "regime" / "cells.parquet"))
