"""The paper's rules on hand-made tables, and every pipeline on a small hand-built store.

The store is written in the real layout with ``forage.store.write_run``: two runs of four
robots per experiment, with final values chosen so that the forager counts, the preference
classes, the confusion table and kappa are known by hand.
"""
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from forage import store
from forage.config import AlgorithmConfig, ForageConfig, PickupRule, SwarmConfig, TimingConfig, config_hash, model_dict
from pipelines.analyses import allocation, classify, environment
from pipelines.base import paths
from pipelines.base.load import MissingData, load
from pipelines.report import check, page, summary
from pipelines.__main__ import main, run

# --- the rules on hand-made tables ------------------------------------------------------------


def test_forager_rule_uses_each_runs_midpoint_strictly():
    rb = pd.DataFrame({
        "run_id": ["a"] * 4 + ["b"] * 3 + ["c"] * 3, "seed": [0] * 4 + [1] * 3 + [2] * 3,
        "p1_final": [0.01, 0.02, 0.05, 0.06, 0.01, 0.03, 0.05, 0.04, 0.04, 0.04]})
    assert classify.foragers(rb).tolist() == [False, False, True, True, False, False, True, False, False, False]
    assert classify.forager_counts(rb)["foragers"].tolist() == [2, 1, 0]


def test_forager_counts_are_ordered_by_seed():
    rb = pd.DataFrame({"run_id": ["x", "x", "y", "y"], "seed": [5, 5, 2, 2], "p1_final": [0.01, 0.05, 0.01, 0.01]})
    c = classify.forager_counts(rb)
    assert c["seed"].tolist() == [2, 5] and c["foragers"].tolist() == [0, 1]


def test_observed_preference_rule():
    rb = pd.DataFrame({"run_id": ["a"] * 4 + ["b"] * 2,
                       "pobj1_final": [0.01, 0.10, 0.02, 0.09, 0.075, 0.075],
                       "pobj2_final": [0.01, 0.02, 0.12, 0.09, 0.075, 0.075]})
    # run a: midpoints 0.055 and 0.065; the tie (0.09, 0.09) goes to type 2. Run b: all equal,
    # nobody is below the midpoint, all ties -> type 2.
    assert classify.observed_preference(rb).tolist() == ["loafer", "type1", "type2", "type2", "type2", "type2"]
    assert classify.preference_ties(rb) == 3


def test_expected_preference_rule():
    rb = pd.DataFrame({"capability_1": [0.4, 0.6, 0.2, 0.7, 0.5, 0.49],
                       "capability_2": [0.3, 0.2, 0.6, 0.7, 0.1, 0.499]})
    assert classify.expected_preference(rb).tolist() == ["loafer", "type1", "type2", "type2", "type1", "loafer"]


def test_floor_at_follows_the_object_log():
    log = pd.DataFrame({"object": [0, 1, 0, 0], "object_type": [1, 2, 1, 1], "step": [0, 0, 5, 9],
                        "x": [0.5, -0.5, 0.5, 0.9], "y": [0.0] * 4, "kind": ["placed", "placed", "picked", "placed"]})
    assert environment.floor_at(log, 4)["object"].tolist() == [0, 1]
    assert environment.floor_at(log, 5)["object"].tolist() == [1]
    f9 = environment.floor_at(log, 9)
    assert f9["object"].tolist() == [0, 1] and f9["x"].tolist() == [0.9, -0.5]


def test_histogram_bins_hold_whole_lattice_steps():
    r = {"p_initial": 0.04, "p_min": 0.002, "p_max": 0.08, "delta": 0.0015}
    e = allocation.bin_edges(r)
    w = np.diff(e)
    assert np.allclose(w, w[0]) and (w[0] / r["delta"]) == pytest.approx(round(w[0] / r["delta"]))
    assert e[0] <= r["p_min"] and e[-1] >= r["p_max"] and len(e) - 1 <= allocation.MAX_BINS + 2
    lattice = r["p_initial"] + r["delta"] * np.arange(-25, 27)
    assert np.min(np.abs(lattice[:, None] - e[None, :])) == pytest.approx(r["delta"] / 2)
    for delta in (0.0003, 0.0015, 0.0025):   # m odd and even: p_initial's bin is centred on it
        e = allocation.bin_edges(dict(r, delta=delta))
        j = np.searchsorted(e, r["p_initial"]) - 1
        assert abs((e[j] + e[j + 1]) / 2 - r["p_initial"]) <= delta / 2 + 1e-15


# --- a hand-built store -----------------------------------------------------------------------

P1 = {0: [0.01, 0.02, 0.05, 0.06], 1: [0.03, 0.03, 0.03, 0.07]}            # 2 and 1 foragers
POBJ1 = {0: [0.01, 0.10, 0.02, 0.09], 1: [0.075] * 4}
POBJ2 = {0: [0.01, 0.02, 0.12, 0.09], 1: [0.075] * 4}
CAP = {0: [(0.2, 0.3), (0.8, 0.1), (0.1, 0.9), (0.9, 0.6)], 1: [(0.1, 0.1), (0.6, 0.2), (0.3, 0.7), (0.4, 0.45)]}
# expected -> observed, by hand from the rules above
CONFUSION = {"loafer": {"loafer": 1, "type1": 0, "type2": 2}, "type1": {"loafer": 0, "type1": 1, "type2": 2},
             "type2": {"loafer": 0, "type1": 0, "type2": 2}}
KAPPA = (0.5 - 18 / 64) / (1 - 18 / 64)   # p_o = 4/8; rows 3,3,2; columns 1,1,6


def _config(experiment: str, seed: int) -> ForageConfig:
    modified = experiment == "set2"
    alg = AlgorithmConfig(name="modified" if modified else "original", pickup=PickupRule() if modified else None)
    return ForageConfig(experiment=experiment, seed=seed, algorithm=alg, swarm=SwarmConfig(robots=4, objects=[1, 1]),
                        timing=TimingConfig(duration=10.0, search_time=5.0))


def write_synthetic_run(root, experiment: str, seed: int, delivered_2: int = 0) -> str:
    cfg = _config(experiment, seed)
    rid = config_hash(cfg)
    N, modified = 4, experiment == "set2"
    nan = np.full(N, np.nan)
    robots = {
        "run_id": [rid] * N, "algorithm": [cfg.algorithm.name] * N, "seed": np.full(N, seed), "robot": np.arange(N),
        "capability_1": np.array([c[0] for c in CAP[seed]]), "capability_2": np.array([c[1] for c in CAP[seed]]),
        "p1_initial": np.full(N, 0.04), "p1_final": np.array(P1[seed]),
        "pobj1_initial": np.full(N, 0.075) if modified else nan, "pobj1_final": np.array(POBJ1[seed]) if modified else nan,
        "pobj2_initial": np.full(N, 0.075) if modified else nan, "pobj2_final": np.array(POBJ2[seed]) if modified else nan,
        "trips": np.array([1, 1, 0, 0]), "successes": np.array([1, 0, 0, 0]), "failures": np.array([0, 1, 0, 0]),
    }
    # robot 0 fetches object 0 (type 1) and delivers it; robot 1 times out and walks home.
    ev = [(0, 1, "leave", 1, -1), (1, 2, "leave", 1, -1), (0, 5, "pickup_success", 1, 0), (0, 9, "arrive", 1, 0),
          (1, 50, "timeout", 1, -1), (1, 60, "arrive", 0, -1)]
    ne = len(ev)
    events = {"run_id": [rid] * ne, "seed": np.full(ne, seed), "robot": np.array([e[0] for e in ev]), "seq": np.arange(ne),
              "step": np.array([e[1] for e in ev]), "t": np.array([e[1] * 0.1 for e in ev]), "kind": [e[2] for e in ev],
              "object_type": np.array([e[3] for e in ev]), "object": np.array([e[4] for e in ev]),
              "p1": np.full(ne, 0.04), "pobj1": np.full(ne, 0.075) if modified else np.full(ne, np.nan),
              "pobj2": np.full(ne, 0.075) if modified else np.full(ne, np.nan), "x": np.zeros(ne), "y": np.zeros(ne)}
    steps = [0, 7, 100]
    tr = {k: [] for k in ("step", "robot", "x", "y", "phase", "carrying", "p1")}
    for s in steps:
        for n in range(N):
            tr["step"].append(s); tr["robot"].append(n); tr["x"].append(0.1 * n); tr["y"].append(0.0)
            tr["phase"].append("returning" if (s == 7 and n == 0) else "resting")
            tr["carrying"].append(1 if (s == 7 and n == 0) else 0)
            tr["p1"].append(P1[seed][n] if s == 100 else 0.04)
    nt = len(tr["step"])
    pob = np.full(nt, 0.075) if modified else np.full(nt, np.nan)
    trajectories = {"run_id": [rid] * nt, "seed": np.full(nt, seed), "robot": np.array(tr["robot"]),
                    "step": np.array(tr["step"]), "t": np.array(tr["step"]) * 0.1, "x": np.array(tr["x"]),
                    "y": np.array(tr["y"]), "phase": tr["phase"], "carrying": np.array(tr["carrying"]),
                    "p1": np.array(tr["p1"]), "pobj1": pob, "pobj2": pob.copy()}
    ob = [(0, 1, 0, 0.5, "placed"), (1, 2, 0, -0.5, "placed"), (0, 1, 5, 0.5, "picked"), (0, 1, 9, 0.9, "placed")]
    no = len(ob)
    objects = {"run_id": [rid] * no, "seed": np.full(no, seed), "object": np.array([o[0] for o in ob]),
               "object_type": np.array([o[1] for o in ob]), "step": np.array([o[2] for o in ob]),
               "t": np.array([o[2] * 0.1 for o in ob]), "x": np.array([o[3] for o in ob]), "y": np.zeros(no),
               "kind": [o[4] for o in ob]}
    runs = {"run_id": [rid], "algorithm": [cfg.algorithm.name], "seed": [seed],
            "config": [json.dumps(model_dict(cfg), sort_keys=True)], "config_hash": [rid], "schema_version": [1],
            "forage_version": ["test"], "created_at": ["2020-01-01T00:00:00+00:00"], "wall_s": [0.0], "n_steps": [100],
            "dt": [0.1], "delivered_1": [1], "delivered_2": [delivered_2], "n_robots": [N], "rows_robots": [N],
            "rows_events": [ne], "rows_trajectories": [nt], "rows_objects": [no], "git_revision": ["test"],
            "git_dirty": [False], "versions": ["{}"], "command": ["test"]}
    store.write_run(root, experiment, rid, {"runs": runs, "robots": robots, "events": events,
                                            "trajectories": trajectories, "objects": objects}, {"test": True})
    return rid


@pytest.fixture(scope="module")
def hand_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("hand") / "store"
    for exp in ("set1", "set2"):
        for seed in (1, 0):   # written out of order: pipelines must order by seed
            write_synthetic_run(root, exp, seed)
    return root


@pytest.fixture(scope="module")
def hand_out(hand_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("hand_out")
    run(hand_store, out, ["set1", "set2"])
    return out


def _summary(out, exp):
    return json.loads(paths.summary_path(out, exp).read_text())


def test_every_output_is_written(hand_out):
    assert check.problems(hand_out, ["set1", "set2"]) == []
    for stem in ("fig1_environment", "fig2_p1_set1", "fig3_foragers_set1", "fig4_p1_set2", "fig5_pobj1_set2",
                 "fig6_pobj2_set2", "fig7_foragers_set2", "fig8_preference_set2"):
        assert paths.figure_path(hand_out, stem).read_bytes()[:8] == check.PNG_SIGNATURE


def test_summary_has_the_hand_computed_numbers(hand_out):
    s = _summary(hand_out, "set2")
    assert (s["n_runs"], s["n_robots"], s["seeds"]) == (2, 4, [0, 1])
    assert s["foragers"]["counts"] == [2, 1]
    assert s["foragers"]["p_hat"] == pytest.approx(3 / 8)
    p = s["preference"]
    assert p["confusion"] == CONFUSION
    assert p["accuracy"] == pytest.approx(0.5)
    assert p["kappa"] == pytest.approx(KAPPA)
    assert p["ties"] == 5
    assert s["p1_final"]["n"] == 8 and s["p1_final"]["at_min"] == 0
    d = s["beyond"]["deliveries"]
    assert d["type1"]["per_run"] == [1, 1] and d["type2"]["per_run"] == [0, 0] and d["type1"]["matches_runs_table"]
    e = s["environment"]
    assert (e["seed"], e["step"], e["robots_carrying"], e["objects_on_floor"], e["objects_conserved"]) == (0, 7, [1, 0], [0, 1], True)
    st = s["beyond"]["streaks"]["p1"]
    assert (st["longest_success"]["max"], st["longest_failure"]["max"], st["needed_success_streak"]) == (1, 1, 16)
    s1 = _summary(hand_out, "set1")
    assert s1["algorithm"] == "original" and "preference" not in s1 and "pobj1_final" not in s1
    assert [v["id"] for v in s1["verdicts"]] == ["task_allocation", "binomial_foragers"]
    assert [v["id"] for v in s["verdicts"]] == ["task_allocation", "subtask_type1", "subtask_type2",
                                                "binomial_foragers", "preferences"]
    assert all(v["verdict"] in ("reproduced", "not reproduced", "inconclusive", "partly reproduced")
               for v in s["verdicts"] + s1["verdicts"])


def test_tables_repeat_the_summary(hand_out):
    d = paths.analysis_dir(hand_out, "set2")
    per_run = pd.read_csv(d / "foragers_per_run.csv")
    assert per_run["seed"].tolist() == [0, 1] and per_run["foragers"].tolist() == [2, 1]
    conf = pd.read_csv(d / "confusion.csv").set_index("expected")
    assert conf.loc["type1"].to_dict() == CONFUSION["type1"]
    assert "## verdicts" in (d / "tables.md").read_text()


def test_summary_is_deterministic(hand_store):
    exp = load(hand_store, "set2")
    assert summary.build(exp, seed=3) == summary.build(exp, seed=3)


def test_report_numbers_come_from_summary_json(hand_out, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(hand_out, out)
    path = paths.summary_path(out, "set1")
    s = json.loads(path.read_text())
    s["foragers"]["p_hat"] = 0.123456789
    s["verdicts"][0]["verdict"] = "edited-verdict"
    path.write_text(json.dumps(s))
    page.write(out, ["set1", "set2"])
    for name in ("index.md", "index.html"):
        text = (paths.report_dir(out) / name).read_text()
        assert "0.1235" in text and "edited-verdict" in text
        assert "../figures/fig8_preference_set2.png" in text and "Paper Fig. 8" in text


def test_check_names_what_is_missing(hand_out, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(hand_out, out)
    assert main(["--out", str(out), "--check"]) == 0
    paths.figure_path(out, "fig6_pobj2_set2").unlink()
    path = paths.summary_path(out, "set2")
    s = json.loads(path.read_text())
    del s["preference"]["kappa"]
    del s["foragers"]["gof_pvalue"]
    s["preference"]["confusion"]["type1"].pop("loafer")
    path.write_text(json.dumps(s))
    found = "\n".join(check.problems(out, ["set1", "set2"]))
    for what in ("fig6_pobj2_set2", "preference.kappa", "foragers.gof_pvalue", "type1 -> loafer"):
        assert what in found
    assert main(["--out", str(out), "--check"]) == 1
    assert main(["--out", str(tmp_path / "nothing"), "--check", "--experiments", "set1"]) == 1


def test_missing_experiment_fails_naming_it(hand_store, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--store", str(hand_store), "--out", str(out), "--experiments", "set1", "set3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m pipelines: ") and "set3" in err and "set1, set2" in err
    assert not out.exists()   # nothing written: every experiment is loaded before any output
    assert main(["--store", str(tmp_path / "no_store"), "--out", str(out)]) == 2


def test_incomplete_and_mixed_stores_are_refused(tmp_path):
    root = tmp_path / "store"
    rid = write_synthetic_run(root, "set1", 0)
    write_synthetic_run(root, "set1", 1)
    store.run_path(root, "robots", "set1", rid).unlink()
    with pytest.raises(MissingData, match="incomplete"):
        load(root, "set1")
    root2 = tmp_path / "store2"
    write_synthetic_run(root2, "set1", 0)
    cfg = _config("set1", 1)
    cfg.timing.duration = 20.0
    other = config_hash(cfg)
    src = {t: store.read(root2, t) for t in store.TABLES}
    tables = {}
    for t, df in src.items():
        d = {c: df[c].to_numpy() if df[c].dtype.kind in "fiub" else df[c].tolist() for c in store.SCHEMAS[t].names}
        d["run_id"] = [other] * len(df)
        if t == "runs":
            d["config"] = [json.dumps(model_dict(cfg), sort_keys=True)]
            d["config_hash"] = [other]
            d["seed"] = np.array([1])
        tables[t] = d
    store.write_run(root2, "set1", other, tables, {})
    with pytest.raises(MissingData, match="timing.duration"):
        load(root2, "set1")


def test_pipelines_do_not_import_the_simulator():
    # The pipelines may use the learning rules (forage.rules, numpy only), never the simulator.
    code = ("import sys, pipelines, pipelines.__main__\n"
            "import pkgutil, importlib\n"
            "for m in pkgutil.walk_packages(pipelines.__path__, 'pipelines.'):\n"
            "    importlib.import_module(m.name)\n"
            "bad = [m for m in ('forage.trial', 'forage.state', 'forage.phases', 'forage.arena', 'forage.neighbours',\n"
            "                   'forage.runs', 'forage.launcher', 'hydra') if m in sys.modules]\n"
            "assert not bad, bad\n"
            "assert 'forage.rules' in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_report_leads_with_the_verdict_table_and_folds_the_reasons(hand_out):
    md = (paths.report_dir(hand_out) / "index.md").read_text()
    html = (paths.report_dir(hand_out) / "index.html").read_text()
    head = md[: md.index("Runs analysed:")]
    assert "| claim | verdict | Holm verdict | decided by: p (Holm p) | statistic [interval] | power at these runs |" in head
    assert "foragers.equivalence.pvalue_equivalence" in head and "shown equivalent with" in head
    # the reasons are folded: an appendix in Markdown, a <details> in HTML, nothing dropped
    main, appendix = md.split("\n## Appendix\n")
    s = _summary(hand_out, "set2")
    assert "*Why each verdict: the reasons in full: in the appendix.*" in main
    assert "### A1. Why each verdict: the reasons in full" in appendix
    for v in s["verdicts"]:
        assert v["because"] in appendix and v["because"] not in main
        assert html.count("<details><summary>Why each verdict") == 1
        assert set(v["power"]) >= {"detectable", "runs", "target_power", "runs_needed", "runs_needed_note"}


def test_sections_fold_structurally_and_raw_html_stays_escaped():
    from pipelines.base import text

    md = "\n".join(["## S", "", "| a |", "|---|", "| 1 |", "", *text.fold("Per cell", ["- <b>x</b> & y"]), "", "end"])
    html = page._md_to_html(md)
    assert "<details><summary>Per cell</summary>" in html and "</details>" in html
    assert "&lt;b&gt;x&lt;/b&gt; &amp; y" in html and "<b>x</b>" not in html
    main, folds = text.unfold(md)
    assert folds == [("Per cell", "- <b>x</b> & y")] and "*Per cell: in the appendix.*" in main and "<b>x" not in main
