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

from conftest import REPO, SHORT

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


# -- fixed costs: how often the command composes its config (issue 17, point 4) -------------------

# ``python -m forage`` in a process that counts Hydra's config loads (``load_configuration`` of
# its config loader: the master config, a job's config, the run-mode detection each call it once).
COUNTING = """
import sys
from hydra._internal.config_loader_impl import ConfigLoaderImpl
import forage.__main__ as cli
real, calls = ConfigLoaderImpl.load_configuration, []
def counted(self, *args, **kwargs):
    calls.append(kwargs.get("run_mode"))
    return real(self, *args, **kwargs)
ConfigLoaderImpl.load_configuration = counted
sys.argv = ["forage", *sys.argv[1:]]
try:
    cli.cli()
finally:
    print(f"load_configuration calls: {len(calls)}", file=sys.stderr)
"""


@pytest.mark.parametrize("args, loads, seeds", [
    (["+experiment=set2", "-m", "seed=range(3)"], 1, [0, 1, 2]),         # the mission's command: the master only
    (["+experiment=set2", "seed=4"], 1, [4]),                             # a single run
    (["-m", "seed=0,1", "swarm.robots=10,12"], 2, [0, 0, 1, 1]),         # the master and one per choice of groups (issue 26)
    (["hydra.mode=MULTIRUN", "seed=0,1"], 2, [0, 1]),                     # no -m: Hydra's own detection runs
], ids=["seed-sweep", "single-run", "two-cells", "mode-override"])
def test_a_command_composes_its_config_once_per_cell(tmp_path, args, loads, seeds):
    script = tmp_path / "counting.py"
    script.write_text(COUNTING)
    root = tmp_path / "store"
    res = subprocess.run([sys.executable, str(script), *args, *SHORT, f"store.root={root}"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"load_configuration calls: {loads}" in res.stderr, (
        f"expected {loads} Hydra config loads (if 0: Hydra no longer composes through "
        f"ConfigLoaderImpl.load_configuration, update COUNTING)\n{res.stderr}")
    assert sorted(_runs(root)["seed"]) == seeds


def test_hydra_still_detects_the_run_mode_as_forage_assumes():
    """forage.__main__.hydra_run_mode replaces ``Hydra.get_mode`` while Hydra runs: this pins the
    Hydra internals it relies on. If it fails, Hydra changed them: read hydra_run_mode again."""
    import inspect

    from hydra._internal import utils as hydra_utils
    from hydra._internal.hydra import Hydra

    assert list(inspect.signature(Hydra.get_mode).parameters) == ["self", "config_name", "overrides"]
    assert "hydra.get_mode(config_name=config_name, overrides=overrides)" in inspect.getsource(hydra_utils._run_hydra)
    run_app = inspect.getsource(hydra_utils._run_app)
    # A mode of None is decided by the command line's -m, written as an override.
    assert "if mode is None:" in run_app
    assert 'overrides.extend(["hydra.mode=RUN"])' in run_app and 'overrides.extend(["hydra.mode=MULTIRUN"])' in run_app


EXPERIMENTS = sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("overrides", [[], ["-m", "seed=range(3)"], ["hydra/launcher=joblib"], ["hydra/launcher=submitit_local"],
                                       ["hydra/launcher=slurm"], ["hydra/sweeper=basic"],
                                       *[[f"+experiment={e}"] for e in EXPERIMENTS]], ids=str)
def test_the_run_mode_forage_answers_is_hydras(overrides):
    """Where forage skips Hydra's run-mode detection, Hydra would have found no mode either."""
    from hydra import initialize_config_module
    from hydra._internal.utils import get_args_parser
    from hydra.core.config_store import ConfigStore
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    import forage.__main__ as cli

    args, _ = get_args_parser().parse_known_args(overrides)
    assert cli.run_mode_is_unset(args)
    task = [o for o in overrides if o != "-m"]
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        hydra = GlobalHydra.instance().hydra
        cfg = hydra.compose_config("config", overrides=task, run_mode=RunMode.MULTIRUN, validate_sweep_overrides=False)
        assert cfg.hydra.mode is None
        assert hydra.get_mode(config_name="config", overrides=task) is None
        assert not cli._stored_mode(ConfigStore.instance().repo)   # with every plugin's configs stored


@pytest.mark.parametrize("argv", [["hydra.mode=MULTIRUN"], ["+hydra.mode=RUN"], ["hydra.searchpath=[pkg://x]"],
                                  ["--config-dir", "."], ["--config-name", "config"], ["hydra={mode:RUN}"]], ids=str)
def test_the_run_mode_is_left_to_hydra_where_something_may_set_it(argv):
    from hydra._internal.utils import get_args_parser

    import forage.__main__ as cli

    args, _ = get_args_parser().parse_known_args(argv)
    assert not cli.run_mode_is_unset(args)


def _basic_sweeper_jobs(params: dict, task: list[str]) -> list[list[str]]:
    """The jobs' overrides as Hydra's basic sweeper (and so forage's) makes them."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()] + task)
    return BasicSweeper.split_arguments(parsed, None)[0]


@pytest.mark.parametrize("task, taken", [
    (["+experiment=set2", "seed=range(4)", "store.root=x"], True),
    (["seed=0,7", "timing.duration=20", "+experiment=set1"], True),
    (["+experiment=_seed_params"], True),                     # the seed sweep in hydra.sweeper.params
    (["+experiment=set2", "seed=range(2)", "swarm.objects=[10, 12]"], False),   # a job reads [10,12]
    (["seed=range(2)", "timing.duration=20", "timing.duration=30"], False),     # a job has the last only
    (["seed=range(2)", "swarm.robots=10,12"], False),         # two cells, neither the master's
    (["seed=range(2)", "+experiment=_seed_in_root2"], False),  # a value interpolates the seed
    (["+experiment=_sweep_params"], False),                   # the sweeper adds a value override
], ids=str)
def test_the_master_configs_cell_is_what_hydra_composes(task, taken, monkeypatch):
    """The jobs of the sweep's master cell get the master config with their seed, never composed
    (taken), and that is exactly Hydra's composition of each job (forage.launcher.master_cell)."""
    from hydra import initialize_config_module
    from hydra.core.config_store import ConfigStore
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from forage import launcher

    store = ConfigStore.instance()
    store.store(group="experiment", name="_seed_params", package="_global_",
                node={"timing": {"duration": 20.0}, "hydra": {"sweeper": {"params": {"seed": "range(3)"}}}})
    store.store(group="experiment", name="_sweep_params", package="_global_",
                node={"hydra": {"sweeper": {"params": {"seed": "range(3)", "timing.duration": "20"}}}})
    store.store(group="experiment", name="_seed_in_root2", package="_global_", node={"store": {"root": "out/${seed}"}})
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=[*task, "hydra.mode=MULTIRUN"], run_mode=RunMode.MULTIRUN)
        params = master.hydra.sweeper.params
        params = OmegaConf.to_container(params) if params is not None else {}
        jobs = _basic_sweeper_jobs(params, task)
        assert (launcher.master_cell(OverridesParser.create(), master) is not None) or not taken
        calls = []
        real = loader.load_sweep_config
        monkeypatch.setattr(loader, "load_sweep_config", lambda m, o: calls.append(o) or real(m, o))
        fast = launcher.compose_jobs(loader, master, jobs)
        monkeypatch.undo()
        assert (calls == []) == taken
        assert fast == [launcher.job_config(loader.load_sweep_config(master, j)) for j in jobs]


def test_a_missing_config_group_still_fails_the_sweep():
    """A master config skips a mandatory group (``???``) that a job's composition fails on: the
    master's cell is then composed, and fails as Hydra fails."""
    from hydra import initialize_config_module
    from hydra.core.config_store import ConfigStore
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import ConfigCompositionException
    from hydra.types import RunMode

    from forage import launcher

    ConfigStore.instance().store(group="experiment", name="_no_arena", package="_global_",
                                 node={"defaults": [{"override /arena": "???"}]})
    task = ["+experiment=_no_arena", "seed=range(2)"]
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=task, run_mode=RunMode.MULTIRUN)
        with pytest.raises(ConfigCompositionException, match="You must specify 'arena'"):
            launcher.compose_jobs(loader, master, _basic_sweeper_jobs({}, task))
