"""The generalist and specialist settings (pipelines/studies/changing/: objective, families, generalist,
specialist): the normalisation by each cell's gap, the tuner's combine function against a plain loop,
and a reduced tuning -> scoring -> analysis end to end into tmp_path (tiny durations, one cell)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from forage.measures import ACCOUNTINGS
from pipelines.studies.changing import families, generalist, objective, specialist


def _grid(cell_rows):
    """A synthetic adaptation fixed-P1 table: (n, supply_rate, p1, seed, delivered, out) rows."""
    rows = [{"n_robots": n, "speed": 0.1, "supply": "rate", "supply_rate": r, "p1_fixed": p, "seed": s,
             "delivered": d, "robot_seconds_out": o, "duration": 60.0, "rule": "fixed", "factor": 5}
            for n, r, p, s, d, o in cell_rows]
    return pd.DataFrame(rows)


def test_energy_per_item_is_the_accountings_price_of_a_robot_second_out():
    for name, c in ACCOUNTINGS.items():
        assert objective.ENERGY_PER_ITEM[name] == pytest.approx(c.energy_per_item / (c.cost_out - c.cost_resting))
    assert objective.ENERGY_PER_ITEM["no_resting_cost"] == pytest.approx(100.0)
    assert objective.ENERGY_PER_ITEM["resting_cost"] == pytest.approx(400.0 / 3)


def test_share_is_one_at_the_best_zero_where_nobody_forages_and_undefined_without_a_gap():
    # Cell A: P1 = 0.01 best (2 items, 50 s out per seed); cell B: every P1 > 0 loses, P1 = 0 best.
    grid = _grid([(5, 0.25, 0.0, 1000, 0, 0.0), (5, 0.25, 0.0, 1001, 0, 0.0),
                  (5, 0.25, 0.01, 1000, 2, 50.0), (5, 0.25, 0.01, 1001, 2, 50.0),
                  (5, 0.25, 0.1, 1000, 2, 180.0), (5, 0.25, 0.1, 1001, 3, 400.0),
                  (10, 0.01, 0.0, 1000, 0, 0.0), (10, 0.01, 0.01, 1000, 0, 30.0), (10, 0.01, 0.1, 1000, 1, 300.0)])
    refs = objective.references(None, grid)
    a = refs[(refs["n_robots"] == 5) & (refs["accounting"] == "no_resting_cost")].iloc[0]
    assert a["best_p1"] == 0.01 and a["reference"] == pytest.approx(100 * 2 - 50) and a["gap_positive"]
    b = refs[refs["n_robots"] == 10]
    assert (b["best_p1"] == 0.0).all() and not b["gap_positive"].any() and (b["reference"] == 0).all()
    # The energy identity: the share of the gap from E_none to E_best equals the ratio of net' values.
    c = ACCOUNTINGS["resting_cost"]
    active = 5 * 60.0
    e = lambda d, o: c.energy_per_item * d - c.cost_out * o - c.cost_resting * (active - o)
    e_none, e_best = e(0, 0.0), e(2, 50.0)
    for d, o in ((2, 50.0), (0, 0.0), (3, 400.0), (1, 10.0)):
        frame = pd.DataFrame({"delivered": [d], "robot_seconds_out": [o]})
        ref = refs[(refs["n_robots"] == 5) & (refs["accounting"] == "resting_cost")]["reference"].iat[0]
        got = objective.share(objective.net(frame, "resting_cost"), ref)[0]
        assert got == pytest.approx((e(d, o) - e_none) / (e_best - e_none))
    assert objective.share([1.0, 0.0], [150.0, 150.0]).tolist() == [1 / 150, 0.0]
    assert math.isnan(objective.share([5.0], [0.0])[0]) and math.isnan(objective.share([5.0], [-1.0])[0])


def test_references_break_ties_towards_the_smaller_p1():
    grid = _grid([(5, 0.25, 0.0, 1000, 0, 0.0), (5, 0.25, 0.02, 1000, 1, 50.0), (5, 0.25, 0.04, 1000, 1, 50.0)])
    refs = objective.references(None, grid)
    assert set(refs["best_p1"]) == {0.02}


def test_combine_is_the_mean_over_cells_of_the_mean_share_over_seeds(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    cells = ["swarm.robots=5 robot.speed=0.1 supply=respawn", "swarm.robots=10 robot.speed=0.3 supply=respawn",
             "swarm.robots=2 robot.speed=0.1 supply=rate supply.rate=0.25 supply.initial=0"]
    ref = {c: float(r) for c, r in zip(cells, rng.uniform(50, 500, len(cells)))}
    refs = pd.DataFrame({"accounting": "resting_cost", "cell": cells, "reference": [ref[c] for c in cells]})
    path = objective.write_references(refs, "resting_cost", tmp_path)
    monkeypatch.setenv(objective.REFERENCES_ENV, str(path))
    runs = pd.DataFrame([{"cell": c, "seed": s, "run_id": f"{i}{s}", "value": float(rng.normal(100, 80))}
                         for i, c in enumerate(cells) for s in range(4) if not (i == 2 and s == 3)])
    expected, n = 0.0, 0
    for c in cells:
        values = [v for cc, v in zip(runs["cell"], runs["value"]) if cc == c]
        expected += sum(values) / len(values) / ref[c]
        n += 1
    assert objective.combine(runs) == pytest.approx(expected / n)
    with pytest.raises(KeyError, match="no reference"):
        objective.combine(runs.assign(cell="swarm.robots=99 robot.speed=0.1 supply=respawn"))
    bad = objective.write_references(refs.assign(reference=[0.0, 1.0, 1.0]), "resting_cost", tmp_path / "bad")
    monkeypatch.setenv(objective.REFERENCES_ENV, str(bad))
    with pytest.raises(ValueError, match="<= 0"):
        objective.combine(runs)


def test_the_command_line_of_a_tuning_and_the_chosen_overrides(tmp_path):
    cell = objective.cell_overrides(10, 0.3, "rate", 0.01)
    assert cell == "swarm.robots=10 robot.speed=0.3 supply=rate supply.rate=0.01 supply.initial=0"
    argv = families.command("s", tmp_path, "threshold_sigmoid-resting_cost", "threshold_sigmoid", "resting_cost",
                            [cell], 900.0, generalist.TUNE)
    assert "hydra/sweeper=tune" in argv and "+experiment=generalist_tune" in argv
    assert "nest.cost_resting=0.0025" in argv and f'hydra.sweeper.over=["{cell}"]' in argv
    assert f"hydra.sweeper.combine={families.COMBINE}" in argv and "algorithm.threshold.learn=choice(true,false)" in argv
    assert any(a.startswith("hydra.sweeper.energy_per_item=133.3") for a in argv)
    with pytest.raises(Exception, match="no best.yaml"):
        families.chosen(tmp_path / "nothing")
    assert set(generalist.TUNINGS) == {(f, a) for f in ("fixed", "vdr", "constant") for a in ACCOUNTINGS} | {
        ("threshold_step", "resting_cost"), ("threshold_sigmoid", "resting_cost")}


CELL = (5, 0.3, "rate", 0.25)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny adaptation store (one cell, 60 s runs), then two generalist tunings and one specialist."""
    from pipelines.studies.adaptation.cli import run as adaptation_run

    base = tmp_path_factory.mktemp("generalist")
    root, out = str(base / "store"), str(base / "out")
    adaptation_run(root, seeds=2, selection_seeds=2, n_robots=[CELL[0]], speeds=[CELL[1]], supplies=[CELL[2:]],
                   unit=12.0, n_jobs=1)
    refs = objective.references(root)
    assert refs["gap_positive"].all(), refs      # the cell must have a gap to tune for
    tunings = (("fixed", "no_resting_cost"), ("threshold_step", "resting_cost"))
    kw = dict(n_jobs=1, trials=2, seeds=1, held_out=1, top=1, batch=2)
    tuned = generalist.tune(root, out, cells=[CELL], tunings=tunings, specialist_cells=[CELL],
                            specialist_families=["vdr"], **kw)
    counts = generalist.run(root, out, seeds=2, n_jobs=1, tunings=tunings)
    written = generalist.analyse(root, out, seeds=2, tunings=tunings)
    return {"root": root, "out": out, "tuned": tuned, "counts": counts, "written": written, "tunings": tunings,
            "refs": refs}


def test_end_to_end_writes_every_output_with_computed_verdicts(tiny):
    assert set(tiny["tuned"]) == {"fixed-no_resting_cost", "threshold_step-resting_cost",
                                  specialist.name("vdr", objective.cell_overrides(*CELL))}
    assert not tiny["counts"].get("failed")
    for key, path in tiny["written"].items():
        assert path.exists() and path.stat().st_size > 0, key
    gen = pd.read_parquet(tiny["written"]["generalist"])
    # fixed under no_resting_cost; the step threshold scored under both accountings from the same runs.
    assert set(zip(gen["family"], gen["accounting"])) == {("fixed", "no_resting_cost"), ("threshold_step", "no_resting_cost"),
                                                          ("threshold_step", "resting_cost")}
    assert (gen.loc[gen["family"] == "threshold_step", "tuned_under"] == "resting_cost").all()
    assert gen["training"].all() and (gen["runs"] == 2).all()
    for name in ("vs_fixed", "vs_oracle"):
        assert gen[f"{name}_verdict"].isin(["higher", "lower", "no difference", ""]).all()
    assert gen["vs_oracle_verdict"].isin(["higher", "lower", "no difference"]).all()
    ok = gen["gap_positive"]
    assert ok.any()
    assert gen.loc[ok, "share"].to_numpy() == pytest.approx((gen.loc[ok, "net_energy"] / gen.loc[ok, "net_energy_oracle"]).to_numpy())
    assert gen.loc[~ok, "share"].isna().all()
    # The step threshold against the fixed generalist under no_resting_cost: the same runs' scores.
    row = gen[(gen["family"] == "threshold_step") & (gen["accounting"] == "no_resting_cost")].iloc[0]
    assert row["vs_fixed_difference"] == pytest.approx(row["net_energy"] - row["net_energy_fixed"])
    spec = pd.read_parquet(tiny["written"]["specialist"])
    assert list(spec["family"]) == ["vdr"] and spec["vs_oracle_verdict"].iat[0] in ("higher", "lower", "no difference")
    assert spec["p_min_below_paper"].iat[0] == (spec["p_min"].iat[0] < 0.002)
    tun = pd.read_parquet(tiny["written"]["tuning"])
    assert set(tun["tuning"]) == {"fixed-no_resting_cost", "threshold_step-resting_cost"}
    md = tiny["written"]["extension"].read_text()
    assert md.startswith("### Generalist and specialist settings") and "Was p_min the limit?" in md


def test_settings_give_the_chosen_overrides_and_rebuild_the_scored_runs(tiny):
    got = generalist.settings(tiny["out"], tiny["tunings"])
    assert got[("threshold_step", "no_resting_cost")] == got[("threshold_step", "resting_cost")]
    assert "algorithm=threshold" in got[("threshold_step", "resting_cost")]
    assert set(ACCOUNTINGS["resting_cost"].nest_overrides()) <= set(got[("threshold_step", "resting_cost")])
    assert any(o.startswith("algorithm.leave.p_initial=") for o in got[("fixed", "no_resting_cost")])
    # Scoring again runs nothing: the settings rebuild the same run ids.
    again = generalist.run(tiny["root"], tiny["out"], seeds=2, n_jobs=1, tunings=tiny["tunings"])
    assert set(again) <= {"skipped", "seconds"}


def test_the_configs_of_a_setting_are_hydras_composition_of_each_cell():
    from pipelines.base.compose import compose

    setting = families.fixed_overrides("threshold_sigmoid") + ["algorithm.threshold.range.1=7.5",
                                                               "algorithm.threshold.learn=true"]
    cells = [objective.cell_overrides(10, 0.3, "rate", 0.01), objective.cell_overrides(2, 0.1, "respawn", None),
             objective.cell_overrides(80, 0.1, "rate", 0.25)]
    got = families.configs(generalist.SCORE, setting, cells, 60.0, "store")
    for cell in cells:
        assert got[cell] == compose(generalist.SCORE, *setting, *cell.split(), "timing.duration=60.0", "store.root=store")
    assert got[cells[0]]["algorithm"]["threshold"]["range"] == [0.0, 7.5] and got[cells[0]]["nest"]["cost_resting"] == 0.0025
    # Several settings in one call: each the same as alone.
    other = families.fixed_overrides("vdr") + ["algorithm.leave.p_min=1e-05"]
    both = families.configs_of(generalist.SCORE, {"a": (setting, cells), "b": (other, cells[1:])}, 60.0, "store")
    assert both["a"] == got and list(both["b"]) == cells[1:]
    for cell in cells[1:]:
        assert both["b"][cell] == compose(generalist.SCORE, *other, *cell.split(), "timing.duration=60.0", "store.root=store")


def test_bad_input_is_refused_before_anything_is_written(tiny, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="trials=0: must be an integer >= 1"):
        generalist.tune(tiny["root"], out, trials=0)
    with pytest.raises(generalist.MissingData, match="training cell .*swarm.robots=80"):
        generalist.tune(tiny["root"], out, cells=[(80, 0.1, "rate", 0.01)])
    assert not out.exists()
    with pytest.raises(generalist.MissingData, match="python -m pipelines.changing run"):
        generalist.settings(out)


def test_tune_many_runs_two_chains_at_once_and_a_familys_tunings_in_turn(monkeypatch):
    """The lanes: tunings of one family and experiment one after the other in the order given (the
    second finds the first's runs in the store), different families at the same time; a failure is
    raised and stops the tunings not started."""
    import threading
    import time

    log, lock = [], threading.Lock()

    def fake(root, out, name, family, accounting, cells, duration, experiment, **kw):
        with lock:
            log.append(("start", name))
        time.sleep(0.05 if name == "bad" else 0.3)
        if name == "bad":
            raise RuntimeError("tuning bad failed (exit 1): boom")
        with lock:
            log.append(("end", name))
        return {"folder": name, "kw": kw}

    monkeypatch.setattr(families, "tune_one", fake)
    jobs = [("fixed-a", "fixed", "a", [], 60.0, "g"), ("vdr-a", "vdr", "a", [], 60.0, "g"),
            ("fixed-b", "fixed", "b", [], 60.0, "g"), ("fixed-s", "fixed", "b", [], 60.0, "s")]
    got = families.tune_many("root", "out", jobs, lanes=2, n_jobs=4, trials=3)
    assert list(got) == ["fixed-a", "vdr-a", "fixed-b", "fixed-s"]
    assert got["vdr-a"] == {"folder": "vdr-a", "kw": {"trials": 3, "n_jobs": 2}}     # the cores shared by the lanes
    # One family's tunings in turn; the first two chains started before either ended.
    assert log.index(("end", "fixed-a")) < log.index(("start", "fixed-b"))
    assert log[:2] == [("start", "fixed-a"), ("start", "vdr-a")] or log[:2] == [("start", "vdr-a"), ("start", "fixed-a")]
    # Two lanes: the third chain waits for a lane.
    assert log.index(("start", "fixed-s")) > min(log.index(("end", "fixed-a")), log.index(("end", "vdr-a")))
    # One lane: one after the other in the order given.
    log.clear()
    assert families.tune_many("root", "out", jobs, lanes=1, n_jobs=2)["fixed-a"]["kw"] == {"n_jobs": 2}
    assert [n for k, n in log if k == "start"] == ["fixed-a", "fixed-b", "vdr-a", "fixed-s"]
    assert all(log[2 * i][1] == log[2 * i + 1][1] for i in range(4))
    # A failure: raised; the tunings running beside it finish, the ones not started never start (the
    # failed tuning's lane takes the next chain before the failure is seen, the last one waits).
    log.clear()
    bad = [("bad", "vdr", "a", [], 60.0, "g"), ("fixed-a", "fixed", "a", [], 60.0, "g"),
           ("vdr-b", "constant", "a", [], 60.0, "g"), ("late", "threshold_step", "a", [], 60.0, "g")]
    with pytest.raises(RuntimeError, match="tuning bad failed"):
        families.tune_many("root", "out", bad, n_jobs=2)      # lanes: one per core
    started = {n for k, n in log if k == "start"}
    assert {"bad", "fixed-a"} <= started and "late" not in started and ("end", "fixed-a") in log
    with pytest.raises(ValueError, match="lanes=0: must be an integer >= 1"):
        families.tune_many("root", "out", jobs, lanes=0)
