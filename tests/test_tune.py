"""The tuner, ``hydra/sweeper=tune`` (forage.tune), run as a user runs it (``python -m forage``).

Small budgets on short runs: a user objective with a known optimum; a one-dimensional fixed P1
against the adaptation study's grid on the same seeds; two cells whose optima differ; failed
trials; a SIGKILL mid-batch and the resumed tuning against one never killed; held-out seeds
disjoint from the tuning seeds; a bad search space refused in one line with nothing written.
"""
from __future__ import annotations

import copy
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from forage import measures, runs
from forage.config import config_hash, from_dict
from forage.tune import HELD_OUT_FROM, SEEDS_FROM
from pipelines.studies import tuning as tuning_figure
from pipelines.studies.adaptation.design import P1_GRID
from conftest import compose_config

# The fixed P1 of the adaptation study, its bounds widened so that any P1 in [0, 1] is valid.
FIXED_P1 = ("algorithm.leave.rule=fixed", "algorithm.leave.p_min=0", "algorithm.leave.p_max=1")
OBJECTIVES = '''
import math

def known(run):
    """Best at delta = 1e-3, whatever the simulation did: -(log10 delta + 3)^2."""
    return -(math.log10(run.config["algorithm"]["leave"]["delta"]) + 3) ** 2
'''


def tune(tmp: Path, *args: str, env=None, check: bool = True, popen: bool = False):
    """``python -m forage +experiment=set1 -m hydra/sweeper=tune`` with outputs and store under ``tmp``."""
    cmd = [sys.executable, "-m", "forage", "+experiment=set1", "-m", "hydra/sweeper=tune",
           f"store.root={tmp / 'store'}", f"hydra.sweeper.out={tmp}", f"hydra.sweep.dir={tmp / 'hydra'}",
           "hydra.launcher.n_jobs=1", *args]
    if popen:
        return subprocess.Popen(cmd, cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    res = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=600)
    res.text = res.stdout + res.stderr   # Hydra logs to stdout, forage's errors go to stderr
    if check and res.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} exited {res.returncode}\n{res.text[-3000:]}")
    return res


def trials_of(tmp: Path, name: str) -> pd.DataFrame:
    return pd.read_parquet(tmp / "tune" / name / "trials.parquet")


def best_trial(trials: pd.DataFrame, key: str) -> float:
    """The parameter of the best complete trial on the tuning seeds (maximised)."""
    t = trials[(trials.role == "tuning") & (trials.state == "complete")]
    return float(t.loc[t["score"].idxmax(), key])


def grid_values(root: Path, cells: list[tuple[str, ...]], seeds, base=()) -> pd.DataFrame:
    """net_energy of every positive P1 of the adaptation study's grid, per cell, mean over ``seeds``
    (a plain sweep of the grid, run here)."""
    cfgs, rows = [], []
    for cell in cells:
        composed = asdict(compose_config("+experiment=set1", *base, *FIXED_P1, *cell, f"store.root={root}"))
        for p in P1_GRID[1:]:
            for s in seeds:
                d = copy.deepcopy(composed)
                d["algorithm"]["leave"]["p_initial"], d["seed"] = p, s
                cfgs.append(from_dict(d))
                rows.append((" ".join(cell), p, s))
    assert {o.status for o in runs.execute(cfgs)} <= {"done", "skipped"}
    v = measures.per_run(root, "set1", [config_hash(c) for c in cfgs], "net_energy")
    frame = pd.DataFrame(rows, columns=["cell", "p1", "seed"]).assign(value=v.to_numpy())
    return frame.groupby(["cell", "p1"])["value"].mean().unstack("cell")


def within_a_grid_step(p: float, grid_best: float) -> bool:
    """``p`` lies between the grid's neighbours of ``grid_best`` (the grid is log-spaced above 0)."""
    g = list(P1_GRID[1:])
    i = g.index(grid_best)
    return g[max(i - 1, 0)] <= p <= g[min(i + 1, len(g) - 1)]


def test_a_user_objective_with_a_known_optimum_is_found_within_a_tenth_of_a_decade(tmp_path):
    (tmp_path / "tune_objectives.py").write_text(OBJECTIVES)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    tune(tmp_path, "swarm.robots=2", "timing.duration=1", "timing.search_time=1", "algorithm.leave.delta=tag(log,interval(1e-6,1e-1))",
         "hydra.sweeper.objective=tune_objectives:known", "hydra.sweeper.trials=24", "hydra.sweeper.seeds=1",
         "hydra.sweeper.held_out=1", "hydra.sweeper.top=2", "hydra.sweeper.name=known", env=env)
    trials = trials_of(tmp_path, "known")
    best = best_trial(trials, "algorithm.leave.delta")
    assert abs(math.log10(best) + 3) < 0.1, best   # 24 TPE trials over 5 decades
    assert trials[trials.role == "tuning"]["trial"].nunique() == 24
    # The value of each run is the function of its config: recomputed here from the trial's parameter.
    t = trials[trials.role == "tuning"]
    assert np.allclose(t["value"], -(np.log10(t["algorithm.leave.delta"]) + 3) ** 2)
    best_yaml = (tmp_path / "tune" / "known" / "best.yaml").read_text()
    assert best_yaml.startswith("# @package _global_") and "delta:" in best_yaml


def test_one_dimensional_p1_agrees_with_the_adaptation_grid_within_its_spacing(tmp_path):
    cell = ("swarm.robots=60", "timing.duration=30")
    tune(tmp_path, *cell, *FIXED_P1, "algorithm.leave.p_initial=tag(log,interval(1e-5,1))", "hydra.sweeper.trials=16",
         "hydra.sweeper.seeds=3", "hydra.sweeper.held_out=2", "hydra.sweeper.top=2", "hydra.sweeper.name=p1",
         "hydra.sweeper.extra=[{algorithm.leave.p_initial:0}]")
    trials = trials_of(tmp_path, "p1")
    grid = grid_values(tmp_path / "store", [cell], range(SEEDS_FROM, SEEDS_FROM + 3))[" ".join(cell)]
    tuned = best_trial(trials, "algorithm.leave.p_initial")
    assert within_a_grid_step(tuned, float(grid.idxmax())), (tuned, grid.to_dict())
    # The extra candidate P1 = 0 was scored beside the search, on the same seeds (no robot leaves: 0).
    extra = trials[trials.trial == -1]
    assert set(extra.seed) == set(range(SEEDS_FROM, SEEDS_FROM + 3)) and (extra["value"] == 0).all()


def test_two_cells_that_pull_the_optimum_apart_are_tuned_on_their_mean(tmp_path):
    cells = [("swarm.robots=5",), ("swarm.robots=60",)]
    base = ("timing.duration=30",)
    tune(tmp_path, *base, *FIXED_P1, "algorithm.leave.p_initial=tag(log,interval(1e-5,1))", "hydra.sweeper.trials=16",
         "hydra.sweeper.seeds=3", "hydra.sweeper.held_out=0", "hydra.sweeper.name=two",
         "hydra.sweeper.over=['swarm.robots=5','swarm.robots=60']")
    trials = trials_of(tmp_path, "two")
    assert set(trials.cell) == {"swarm.robots=5", "swarm.robots=60"}
    grid = grid_values(tmp_path / "store", cells, range(SEEDS_FROM, SEEDS_FROM + 3), base)
    a, b = float(grid["swarm.robots=5"].idxmax()), float(grid["swarm.robots=60"].idxmax())
    both = float(grid.mean(axis=1).idxmax())
    assert a != b, grid          # the cells pull the optimum apart ...
    assert min(a, b) <= both <= max(a, b)   # ... the mean of the two lies between them ...
    tuned = best_trial(trials, "algorithm.leave.p_initial")
    assert within_a_grid_step(tuned, both), (tuned, grid)   # ... and the tuner finds the mean's
    # A trial's score is the mean over cells of the mean over seeds of its runs.
    t = trials[(trials.role == "tuning") & (trials.state == "complete")]
    for _, g in t.groupby("trial"):
        assert math.isclose(g["score"].iat[0], g.groupby("cell")["value"].mean().mean())


def test_a_rejected_setting_is_a_failed_trial_with_its_reason_not_an_abort(tmp_path):
    # p_min above p_initial = 0.04 is refused by the config: those trials fail, the others run.
    res = tune(tmp_path, "swarm.robots=5", "timing.duration=5", "timing.search_time=5", "algorithm.leave.p_min=tag(log,interval(1e-3,1))",
               "hydra.sweeper.trials=8", "hydra.sweeper.seeds=2", "hydra.sweeper.held_out=1", "hydra.sweeper.top=1",
               "hydra.sweeper.name=fails")
    trials = trials_of(tmp_path, "fails")
    failed = trials[trials.state == "failed"]
    complete = trials[(trials.state == "complete") & (trials.role == "tuning")]
    assert len(failed) and len(complete)
    assert (failed["algorithm.leave.p_min"] > 0.04).all() and (complete["algorithm.leave.p_min"] <= 0.04).all()
    assert failed["reason"].str.startswith("config rejected: invalid config: algorithm.leave.p_").all() and failed["run_id"].isna().all()
    assert "failed: config rejected" in res.text


def _told(folder: Path) -> dict:
    """trial number -> state of the trials in a tuning's journal."""
    import optuna

    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(folder / "journal.log")))
    study = optuna.load_study(study_name=folder.name, storage=storage)
    return {t.number: t.state.name for t in study.get_trials(deepcopy=False)}


def test_a_tuning_killed_mid_batch_resumes_to_the_trials_of_one_never_killed(tmp_path):
    args = ("swarm.robots=10", "timing.duration=20", "algorithm.leave.delta=tag(log,interval(1e-5,1e-2))",
            "algorithm.leave.p_min=tag(log,interval(1e-6,1e-2))", "hydra.sweeper.trials=12", "hydra.sweeper.batch=4",
            "hydra.sweeper.seeds=3", "hydra.sweeper.held_out=2", "hydra.sweeper.top=2", "hydra.sweeper.name=k",
            "hydra.sweeper.sampler_kwargs={n_startup_trials:4}",   # the second batch is TPE's
            "hydra.launcher.max_batch=3")                          # a batch's 12 runs written 3 at a time
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    clean.mkdir(), killed.mkdir()
    tune(clean, *args)
    folder, written = killed / "tune" / "k", killed / "store" / "runs" / "experiment=set1"
    proc = tune(killed, *args, popen=True)
    deadline = time.monotonic() + 120
    # Killed once some runs of the second batch are written (its trials asked and run, not told).
    while time.monotonic() < deadline and proc.poll() is None and len(list(written.glob("*.parquet"))) <= 4:
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    told, stored = _told(folder), len(list(written.glob("*.parquet")))
    assert len(told) < 12 and stored > len(told) // 4 * 4, (told, stored)   # runs of trials not told
    assert not (folder / "trials.parquet").exists()
    res = tune(killed, *args)
    a, b = trials_of(clean, "k"), trials_of(killed, "k")
    pd.testing.assert_frame_equal(a, b)             # the same trials, parameters, runs and values
    assert _told(folder) == {i: "COMPLETE" for i in range(12)}   # none lost, none told twice
    assert "skipped (already complete)" in res.text and not re.search(r"\b0 skipped", res.text.split("trials told")[0])
    again = tune(killed, *args)                     # a finished tuning run again simulates nothing
    assert "0 runs done" in again.text and "chose candidate" in again.text
    pd.testing.assert_frame_equal(a, trials_of(killed, "k"))


def test_held_out_seeds_are_disjoint_from_the_tuning_seeds(tmp_path):
    tune(tmp_path, "swarm.robots=5", "timing.duration=5", "timing.search_time=5", "algorithm.leave.delta=tag(log,interval(1e-5,1e-2))",
         "hydra.sweeper.trials=4", "hydra.sweeper.seeds=3", "hydra.sweeper.held_out=4", "hydra.sweeper.top=2",
         "hydra.sweeper.name=h")
    trials = trials_of(tmp_path, "h")
    tuning, held = set(trials[trials.role == "tuning"].seed), set(trials[trials.role == "held_out"].seed)
    assert tuning == set(range(SEEDS_FROM, SEEDS_FROM + 3)) and held == set(range(HELD_OUT_FROM, HELD_OUT_FROM + 4))
    assert not tuning & held
    assert trials[trials.role == "held_out"]["trial"].nunique() == 2
    # best.yaml names the held-out score of the chosen setting and how far its tuning score was from it.
    best = (tmp_path / "tune" / "h" / "best.yaml").read_text()
    held_scores = trials[trials.role == "held_out"].groupby("trial")["score"].first()
    chosen = trials[trials.chosen]
    assert chosen["trial"].nunique() == 1 and chosen["trial"].iat[0] == held_scores.idxmax()   # the best held out
    assert f"held-out {held_scores.max():.6g}" in best
    # The figure, drawn on the analysis side from trials.parquet alone.
    figure = tuning_figure.draw(tmp_path / "tune" / "h")
    assert figure.name == "best_value.png" and figure.stat().st_size > 0
    per = tuning_figure.scores(trials)
    so_far = tuning_figure.best_so_far(per[(per.role == "tuning") & (per.trial >= 0)], "maximize")
    assert so_far.is_monotonic_increasing and so_far.iat[-1] == per[per.role == "tuning"]["score"].max()
    res = tune(tmp_path, "swarm.robots=5", "algorithm.leave.delta=tag(log,interval(1e-5,1e-2))",
               "hydra.sweeper.seeds=5", f"hydra.sweeper.held_out_from={SEEDS_FROM + 4}", "hydra.sweeper.name=h2",
               check=False)
    assert res.returncode == 2 and "hydra.sweeper.held_out_from" in res.stderr and "disjoint" in res.stderr
    assert not (tmp_path / "tune" / "h2").exists()


@pytest.mark.parametrize("space, key, words", [
    ("algorithm.leave.dleta=tag(log,interval(1e-5,1e-2))", "algorithm.leave.dleta", "unknown key"),
    ("algorithm.leave.delta=interval(0.01,0.001)", "algorithm.leave.delta", "empty interval"),
    ("algorithm.leave.p_min=tag(log,interval(0,1e-2))", "algorithm.leave.p_min", "log interval"),
    ("seed=range(0,5)", "seed", "set by the tuner"),
])
def test_a_bad_search_space_is_refused_in_one_line_and_nothing_is_written(tmp_path, space, key, words):
    res = tune(tmp_path, space, check=False)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and words in lines[0], res.stderr
    assert not (tmp_path / "store").exists() and not (tmp_path / "tune").exists()


def test_the_tuners_measures_are_the_studies_on_the_same_runs(tmp_path):
    # forage.measures.per_run (the tuner's) against pipelines' efficiency.read and read_dry.
    from pipelines.analyses import efficiency

    root = tmp_path / "store"
    composed = asdict(compose_config("+experiment=set1", "swarm.robots=8", "timing.duration=20", f"store.root={root}"))
    cfgs = []
    for delta, seed in ((1e-4, 0), (1e-3, 1), (1e-2, 2)):
        d = copy.deepcopy(composed)
        d["algorithm"]["leave"]["delta"], d["seed"] = delta, seed
        cfgs.append(from_dict(d))
    runs.execute(cfgs)
    ids = [config_hash(c) for c in cfgs]
    for until in (None, 12.0):
        studies = efficiency.read(root, "set1", ids, None if until is None else [until]).set_index("run_id")
        dry = efficiency.read_dry(root, "set1", ids, [20.0 if until is None else until]).set_index("run_id")
        for q in ("net_energy", "efficiency", "delivered", "robot_seconds_out"):
            got = measures.per_run(root, "set1", ids, q, until)
            assert np.allclose(got.to_numpy(), studies.loc[ids, q].to_numpy(float), equal_nan=True), q
        for q in ("nest_energy", "dry_fraction"):
            got = measures.per_run(root, "set1", ids, q, until)
            assert np.allclose(got.to_numpy(), dry.loc[ids, q].to_numpy(float), equal_nan=True), q
    with pytest.raises(ValueError, match="unknown quantity"):
        measures.per_run(root, "set1", ids, "energy")


def per_cell_normalised(runs: pd.DataFrame) -> float:
    return float((runs["value"] / runs.groupby("cell")["value"].transform("max")).mean())


def test_a_user_combine_receives_the_trials_runs_with_their_cells():
    from forage.tune.objective import Objective

    runs_ = pd.DataFrame({"cell": ["a", "a", "b", "b"], "seed": [0, 1, 0, 1], "run_id": list("wxyz"),
                          "value": [1.0, 3.0, 10.0, 30.0]})
    assert Objective("net_energy").trial_value(runs_) == (2.0 + 20.0) / 2   # mean over cells of the seeds' mean
    # A user's function normalises per cell: each run's value over the best of its cell.
    assert math.isclose(Objective("net_energy", combine="test_tune:per_cell_normalised").trial_value(runs_), 2 / 3)
    with pytest.raises(Exception, match="hydra.sweeper.combine"):
        Objective("net_energy", combine="no_such_module:f")
    with pytest.raises(Exception, match="hydra.sweeper.objective"):
        Objective("energy")
    assert Objective("dry_fraction").direction == "minimize" and Objective("net_energy").direction == "maximize"
