"""The command line end to end (issues 2 and 3): ``python -m forage ...`` into a temporary store.

Each test runs the CLI as a subprocess in a scratch working directory (Hydra writes outputs/ there)
and reads the store back with pandas. Short runs (SHORT) except the paper-config tests.
"""
from __future__ import annotations

import json
import shlex
import subprocess
import sys

import pandas as pd
import pytest

from conftest import SHORT

# -m after an override is the README command itself: test_readme_command_as_typed_in_bash.
PLACEMENTS = {
    "first": ["-m", "+experiment=set1", "seed=range(3)", *SHORT, "store.root={root}"],
    "last": ["+experiment=set1", "seed=range(3)", *SHORT, "store.root={root}", "-m"],
    "long-form": ["+experiment=set1", "seed=range(3)", "--multirun", *SHORT, "store.root={root}"],
}


def _runs(root) -> pd.DataFrame:
    return pd.read_parquet(f"{root}/runs")


@pytest.mark.parametrize("where", list(PLACEMENTS))
def test_multirun_flag_anywhere(tmp_path, forage_cli, quiet, where):
    root = tmp_path / "store"
    res = forage_cli(*(a.format(root=root) for a in PLACEMENTS[where]), cwd=tmp_path)
    quiet(res, tmp_path)
    runs = _runs(root)
    assert sorted(runs.seed) == [0, 1, 2]
    assert set(runs.experiment.astype(str)) == {"set1"} and set(runs.algorithm) == {"original"}
    robots = pd.read_parquet(f"{root}/robots")
    assert len(robots) == 3 * 15 and set(robots.run_id) == set(runs.run_id)


def test_readme_command_as_typed_in_bash(tmp_path, quiet):
    # The documented command with bash's quotes, through a real shell: -m after an override.
    root = tmp_path / "store"
    cmd = (f"{shlex.quote(sys.executable)} -m forage +experiment=set1 -m 'seed=range(3)' "
           f"{' '.join(SHORT)} store.root={shlex.quote(str(root))}")
    res = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    quiet(res, tmp_path)
    assert sorted(_runs(root).seed) == [0, 1, 2]


def test_single_run_without_multirun(tmp_path, forage_cli, quiet):
    root = tmp_path / "store"
    res = forage_cli("+experiment=set1", "seed=7", *SHORT, f"store.root={root}", cwd=tmp_path)
    quiet(res, tmp_path)
    runs = _runs(root)
    assert runs.seed.tolist() == [7]
    assert len(pd.read_parquet(f"{root}/robots")) == 15


def test_default_store_is_relative_to_the_working_directory(tmp_path, forage_cli, quiet):
    res = forage_cli("+experiment=set1", "-m", "seed=range(2)", *SHORT, cwd=tmp_path)
    quiet(res, tmp_path)
    root = tmp_path / "outputs" / "store"
    assert sorted(_runs(root).seed) == [0, 1]
    # Rerunning the same command addresses the same runs: nothing new is written.
    before = sorted(p.name for p in root.rglob("*.parquet"))
    res = forage_cli("+experiment=set1", "-m", "seed=range(2)", *SHORT, cwd=tmp_path)
    quiet(res, tmp_path)
    assert sorted(p.name for p in root.rglob("*.parquet")) == before
    assert sorted(_runs(root).seed) == [0, 1]


def test_set2_both_update_modes(tmp_path, forage_cli, quiet):
    root = tmp_path / "store"
    res = forage_cli("+experiment=set2", "-m", "seed=range(2)", "algorithm.pickup.update=attempt,trip", *SHORT,
                     f"store.root={root}", cwd=tmp_path)
    quiet(res, tmp_path)
    runs = _runs(root)
    assert len(runs) == 4 and set(runs.algorithm) == {"modified"} and set(runs.experiment.astype(str)) == {"set2"}
    modes = sorted(json.loads(c)["algorithm"]["pickup"]["update"] for c in runs.config)
    assert modes == ["attempt", "attempt", "trip", "trip"]
    robots = pd.read_parquet(f"{root}/robots", filters=[("experiment", "==", "set2")])
    assert robots[["pobj1_final", "pobj2_final"]].notna().all().all()
    ev = pd.read_parquet(f"{root}/events")
    assert set(ev.object_type[ev.kind == "leave"]) == {1, 2}


# Paper Tables I-IV (Set I) and V-IX (Set II), as the stored config must hold them.
PAPER = {
    "set1": {"swarm.robots": 15, "swarm.objects": [30, 35], "swarm.capability": [0.0, 1.0],
             "timing.duration": 180.0, "timing.search_time": 15.0,
             "algorithm.name": "original", "algorithm.leave.p_max": 0.08, "algorithm.leave.p_min": 0.002,
             "algorithm.leave.p_initial": 0.04, "algorithm.leave.delta": 0.0003},
    "set2": {"swarm.robots": 15, "swarm.objects": [30, 35], "swarm.capability": [0.0, 1.0],
             "timing.duration": 300.0, "timing.search_time": 25.0,
             "algorithm.name": "modified", "algorithm.leave.p_max": 0.08, "algorithm.leave.p_min": 0.002,
             "algorithm.leave.p_initial": 0.04, "algorithm.leave.delta": 0.0015,
             "algorithm.pickup.p_max": 0.15, "algorithm.pickup.p_min": 0.002,
             "algorithm.pickup.p_initial": 0.075, "algorithm.pickup.delta": 0.0025,
             "algorithm.pickup.update": "attempt"},
}


def _get(cfg: dict, dotted: str):
    for part in dotted.split("."):
        cfg = cfg[part]
    return cfg


@pytest.mark.parametrize("exp", ["set1", "set2"])
def test_paper_experiment_through_the_cli(tmp_path, forage_cli, quiet, exp):
    root = tmp_path / "store"
    res = forage_cli(f"+experiment={exp}", "-m", "seed=range(2)", f"store.root={root}", cwd=tmp_path)
    quiet(res, tmp_path)
    runs = _runs(root)
    assert sorted(runs.seed) == [0, 1]
    for c, n_steps in zip(runs.config, runs.n_steps):
        cfg = json.loads(c)
        assert {k: _get(cfg, k) for k in PAPER[exp]} == PAPER[exp]
        assert n_steps == round(cfg["timing"]["duration"] / cfg["timing"]["dt"])
    robots = pd.read_parquet(f"{root}/robots")
    assert len(robots) == 30 and (robots.trips > 0).any() and (robots.successes > 0).any()
    assert runs.delivered_1.sum() > 0 and runs.delivered_2.sum() > 0
