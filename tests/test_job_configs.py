"""The launcher composes a sweep once per choice of config groups (forage.job_configs): over a corpus
of override sets, every job's task config, run id and error is the one Hydra's full composition
of that job gives, and a value sweep of k cells is composed once."""
from __future__ import annotations

import pytest
from hydra import initialize_config_module
from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra._internal.utils import create_config_search_path
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.types import RunMode
from omegaconf import OmegaConf

from forage import composition
from forage import job_configs
from forage.config import config_hash, from_dict

composition.register()   # the schema and the launcher plugin

_store = ConfigStore.instance()
# Experiment files of the corpus (names no real experiment uses): references between task keys,
# a reference into hydra, a resolver, a value that is a mapping.
_store.store(group="experiment", name="_cf_refs", package="_global_",
             node={"store": {"root": "out/${experiment}/${seed}"}, "record": {"every": "${timing.dt}"}})
_store.store(group="experiment", name="_cf_hydra_ref", package="_global_", node={"store": {"root": "${hydra:job.name}"}})
_store.store(group="experiment", name="_cf_resolver", package="_global_", node={"store": {"root": "${oc.env:HOME}/s"}})
_store.store(group="experiment", name="_cf_params", package="_global_",
             node={"hydra": {"sweeper": {"params": {"robot.speed": "0.05,0.1", "seed": "range(2)"}}}})

CORPUS = {
    "values": ["+experiment=set1", "robot.speed=0.1,0.101,0.2", "algorithm.leave.delta=0.0003,0.001"],
    "ints_as_floats": ["+experiment=set2", "timing.duration=20,30", "robot.speed=1,0.1", "seed=0,1"],
    "strings": ["store.root=a,'b c',\"d\"", "+experiment=set1"],
    "lists": ["+experiment=set1", "swarm.objects=[10,12],[3,4]", "swarm.capability=[0.1,0.9]"],
    "per_type_lists": ["+experiment=set2", "algorithm.pickup.p_initial=[0.05,0.1],0.07", "algorithm.pickup.p_min=0"],
    "mapping_value": ["+experiment=set2", "algorithm.leave={delta: 0.002},{p_min: 0.001}"],
    "null": ["+experiment=set2", "algorithm.pickup.p_initial=null,0.1", "supply=rate", "supply.initial=null,[5,6]"],
    "groups": ["algorithm=original,modified", "arena=square,circle", "robot.speed=0.1,0.2", "arena.side=null,3.0"],
    "group_and_package": ["+experiment=set1", "arena@arena=square,circle", "robot.speed=0.1,0.2"],
    "package_add": ["+experiment=set1", "+arena@extra=circle,square", "robot.speed=0.1,0.2"],
    "add_delete": ["+experiment=set1", "+swarm.extra=1,2", "seed=range(2)"],
    "delete_group": ["+experiment=set1", "~supply", "robot.speed=0.1,0.2"],
    "delete_key": (["+experiment=set1"], [["+experiment=set1", "~record.every"], ["+experiment=set1", "~store.root=x"],
                                          ["+experiment=set1", "robot.speed=0.2"]]),
    "force_add": ["+experiment=set1", "++timing.dt=0.05,0.1"],
    "bad_type": ["+experiment=set1", "swarm.robots=abc,12"],
    "bad_key": ["+experiment=set1", "robot.sped=0.1,0.2"],
    "bad_rule": ["+experiment=set1", "robot.speed=-1,0.1", "timing.duration=7.05"],
    "below_a_value": ["+experiment=set1", "robot.speed.x=1,2"],
    "below_null": ["+experiment=set1", "algorithm.pickup.p_min=0.1,0.2"],
    "interpolated_values": ["+experiment=set1", "robot.speed=0.1,0.2", "arena.nest_radius='${robot.speed}'"],
    "interpolated_config": ["+experiment=_cf_refs", "timing.dt=0.1,0.05", "seed=range(2)"],
    "hydra_reference": ["+experiment=_cf_hydra_ref", "robot.speed=0.1,0.2"],
    "resolver": ["+experiment=_cf_resolver", "robot.speed=0.1,0.2"],
    "escaped": ["+experiment=set1", "store.root='\\${x}',y"],
    "same_key_twice": ["+experiment=set1", "robot.speed=0.2", "robot.speed=0.1,0.3"],
    "nested_keys": (["+experiment=set2"], [["+experiment=set2", "algorithm.pickup=null", "algorithm.pickup.p_min=0.1"],
                                           ["+experiment=set2", "algorithm.pickup={p_min: 0.01}", "algorithm.pickup.p_min=0.02"],
                                           ["+experiment=set2", "algorithm.pickup.p_min=0.02", "algorithm.pickup={p_min: 0.01}"],
                                           ["+experiment=set2", "algorithm.leave=null"], ["+experiment=set2", "seed=1", "seed=2"]]),
    "seeds_only": ["+experiment=set2", "seed=range(3)"],
    "sweeper_params": ["+experiment=_cf_params"],
    "hydra_override": ["+experiment=set1", "hydra.job.chdir=false", "robot.speed=0.1,0.2"],
    "experiments": ["+experiment=set1,set2,sensitivity,baselines_set1,regime_set2,adaptation", "seed=0"],
    "rate_values": ["+experiment=adaptation", "supply=rate", "supply.initial=0", "supply.rate=0.01,0.25",
                    "swarm.robots=5,80"],
    "rate_seeds": ["+experiment=adaptation", "supply=rate", "seed=0,1,2", "supply.rate=0.01,0.25", "swarm.robots=5,80"],
    "rate_seed_forms": (["+experiment=adaptation", "supply=rate"],
                        [["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "seed=1"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "seed=2"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "seed=2.0"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "seed=3", "seed=4"],
                         ["+experiment=adaptation", "supply=rate", "seed=5", "supply.rate=0.05"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "seed=abc"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "store.root='s/${seed}'", "seed=6"],
                         ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "store.root='s/${seed}'", "seed=7"]]),
    "rate_schedule": ["+experiment=set1", "supply=rate", "supply.schedule=[[0,0.2],[30,0.01]],null",
                      "supply.rate=null,0.05"],
    "threshold": ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range=[0,2],[1,3]",
                  "algorithm.threshold.learn=true,false"],
    "list_element": ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.1=2.5,5,null,abc",
                     "swarm.objects.0=10,11"],
    "list_element_bad": (["+experiment=set1", "algorithm=threshold"],
                         [["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.2=1.0"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.x=1.0"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.1.0=1.0"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range=[0,2]",
                           "algorithm.threshold.range.1=3"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.1=3",
                           "algorithm.threshold.range=[0,2]"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.0=1",
                           "algorithm.threshold.range.1=3"],
                          ["+experiment=set1", "algorithm=threshold", "algorithm.threshold=null",
                           "algorithm.threshold.range.1=3"],
                          ["+experiment=set1", "swarm.capability.1=0.5", "swarm.capability=[0.1,0.9]"]]),
}


def _jobs(loader, task):
    if isinstance(task, tuple):   # (the master's overrides, the jobs)
        return _jobs(loader, task[0])[0], task[1]
    master = loader.load_configuration("config", overrides=[*task, "hydra.mode=MULTIRUN"], run_mode=RunMode.MULTIRUN)
    params = master.hydra.sweeper.params
    params = OmegaConf.to_container(params) if params is not None else {}
    parsed = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()] + list(task))
    return master, [j for batch in BasicSweeper.split_arguments(parsed, None) for j in batch]


def _outcome(fn):
    """(result, None) or (None, (error type, message))."""
    try:
        return fn(), None
    except Exception as e:   # noqa: BLE001  compared below, both ways
        return None, (type(e).__name__, str(e))


def _run_id(task):
    cfg, err = _outcome(lambda: from_dict(task))
    return (config_hash(cfg), cfg) if err is None else err


def _both_ways(loader, task):
    master, jobs = _jobs(loader, task)
    composer = job_configs.Composer(loader, master)
    out = []
    for job in jobs:
        fast = _outcome(lambda: composer.job(list(job)))
        full = _outcome(lambda: job_configs.job_config(loader.load_sweep_config(master, list(job))))
        out.append((job, fast, full))
    return out, composer


@pytest.fixture(scope="module")
def loader():
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        yield GlobalHydra.instance().config_loader()


@pytest.mark.parametrize("name", list(CORPUS))
def test_the_fast_path_composes_what_hydra_composes(loader, name):
    results, _ = _both_ways(loader, CORPUS[name])
    assert results
    for job, (fast, fast_err), (full, full_err) in results:
        assert fast_err == full_err, job
        assert fast == full, job
        if full is not None:
            assert _types(fast) == _types(full), job       # 1 and 1.0 are == but not the same run
            assert _run_id(fast) == _run_id(full), job     # run id, or the same ConfigError


def _types(node):
    if isinstance(node, dict):
        return {k: _types(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_types(v) for v in node]
    return type(node).__name__


def test_a_config_dir_experiment_composes_alike(loader, tmp_path):
    """An experiment file in a directory of the user's (``--config-dir``) is a group option of the
    search path Hydra composes from: the same configs both ways."""
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "mine.yaml").write_text(
        "# @package _global_\ndefaults:\n  - set1\n  - _self_\nexperiment: mine\ntiming:\n  duration: 20.0\n")
    path = create_config_search_path("pkg://forage.conf")
    path.prepend("command-line", f"file://{tmp_path}")     # what --config-dir does (hydra._internal.utils)
    results, composer = _both_ways(ConfigLoaderImpl(config_search_path=path),
                                   ["+experiment=mine", "robot.speed=0.1,0.2", "seed=0,1"])
    assert composer.compositions == 1
    for job, fast, full in results:
        assert fast == full, job
        assert fast[0]["experiment"] == "mine" and fast[0]["timing"]["duration"] == 20.0


@pytest.mark.parametrize("cells", [3, 40])
def test_a_value_sweep_of_k_cells_is_composed_once(loader, monkeypatch, cells):
    speeds = ",".join(f"{0.1 + i * 1e-4:.4f}" for i in range(cells))
    master, jobs = _jobs(loader, ["+experiment=set1", f"robot.speed={speeds}", "seed=0,1"])
    calls = []
    real = loader.load_sweep_config
    monkeypatch.setattr(loader, "load_sweep_config", lambda m, o: calls.append(tuple(o)) or real(m, o))
    got = job_configs.compose_jobs(loader, master, jobs)
    assert len(calls) == 1 and len(got) == 2 * cells
    assert sorted({c["robot"]["speed"] for c in got}) == sorted(float(s) for s in speeds.split(","))


def test_a_rate_supply_sweep_is_composed_once(loader):
    # conf/supply/rate.yaml's rate is ${forage_unscheduled:0.1}: forage's own resolver of the task
    # config, resolved after the overrides, so the sweep takes the fast path.
    _, composer = _both_ways(loader, ["+experiment=adaptation", "supply=rate", "supply.rate=0.01,0.05,0.25",
                                      "swarm.robots=5,80", "seed=0,1"])
    assert composer.compositions == 1
    # The jobs that differ in their seed alone share one resolution (Composer._resolved): 6, not 12.
    assert composer.resolutions == 6


def test_a_list_element_sweep_is_composed_once_per_group_choice(loader):
    # The threshold tunings search algorithm.threshold.range.1 (issue 29): a list element.
    _, composer = _both_ways(loader, ["+experiment=adaptation", "algorithm=threshold",
                                      "algorithm.threshold.range.1=0.5,4.0,20.0", "supply=respawn,rate",
                                      "swarm.robots=5,80", "seed=0,1"])
    assert composer.compositions == 2


def test_a_tuning_composes_each_choice_of_groups_once_not_once_per_candidate(loader, monkeypatch):
    from types import SimpleNamespace

    from forage.tune.sweeper import Tuner

    master, jobs = _jobs(loader, ["+experiment=adaptation", "algorithm=threshold", "supply=respawn,rate",
                                  "swarm.robots=5,80", "seed=0,1"])
    tuner = Tuner()
    tuner.config, tuner.hydra_context = master, SimpleNamespace(config_loader=loader)
    calls = []
    real = loader.load_sweep_config
    monkeypatch.setattr(loader, "load_sweep_config", lambda m, o: calls.append(tuple(o)) or real(m, o))
    for value in (0.5, 4.0, 20.0):             # three candidates, each over the same cells and seeds
        got = tuner.compose([list(j) + [f"algorithm.threshold.range.1={value}"] for j in jobs])
        assert {c["algorithm"]["threshold"]["range"][1] for c in got} == {value}
    assert len(calls) == 2                     # supply=respawn and supply=rate, once each


def test_group_choices_are_composed_once_each_and_slow_jobs_every_time(loader):
    _, composer = _both_ways(loader, ["algorithm=original,modified", "robot.speed=0.1,0.2,0.3"])
    assert composer.compositions == 2              # one per group choice (the full side composes its 6 itself)
    master, jobs = _jobs(loader, ["+experiment=set1", "+swarm.extra=1,2,3"])
    composer = job_configs.Composer(loader, master)
    for job in jobs:
        _outcome(lambda: composer.job(list(job)))
    assert composer.compositions == 3              # '+key=' is composed by Hydra, job by job


def test_the_seed_cell_of_the_master_config_is_not_composed(loader):
    master, jobs = _jobs(loader, ["+experiment=set2", "seed=range(5)"])
    composer = job_configs.Composer(loader, master)
    got = composer.jobs(jobs)
    assert composer.compositions == 0
    assert [c["seed"] for c in got] == list(range(5))


def test_a_bad_value_is_reported_as_the_full_composition_reports_it(loader):
    """The launcher's pre-flight names the first failing job with Hydra's error, as before."""
    results, _ = _both_ways(loader, ["+experiment=set1", "robot.speed=0.1,abc"])
    (_, ok, _), (_, bad, full) = results
    assert ok[1] is None and bad[1] is not None and bad == full
    assert "robot.speed=abc" in bad[1][1]


def test_from_dict_types_as_one_merge_does(loader):
    """forage.config.from_dict types section by section (cached); a value of the wrong type, an
    unknown key or an added key fails with the message of the whole-config merge."""
    from forage import config

    master, _ = _jobs(loader, ["+experiment=set2"])
    data = job_configs.job_config(master)
    cases = [data, dict(data, seed=5), {**data, "robot": {**data["robot"], "speed": 1}},
             {**data, "robot": {**data["robot"], "speed": "x"}}, {**data, "robot": {**data["robot"], "sped": 1}},
             {**data, "swarm": {**data["swarm"], "objects": [1.0, 2]}}, {**data, "extra": 1}, {**data, "robot": 5},
             {**data, "experiment": 7}, {**data, "store": {"root": "${experiment}"}}, {**data, "seed": "3"},
             {**data, "algorithm": {**data["algorithm"], "pickup": {**data["algorithm"]["pickup"], "p_min": [0, 1]}}}]
    for d in cases:
        fast, fast_err = _outcome(lambda: config.from_dict(d))
        slow, slow_err = _outcome(lambda: config._from_dict(d))
        assert fast_err == slow_err, d
        assert fast == slow, d
        if slow is not None:
            assert _types(config.to_dict(fast)) == _types(config.to_dict(slow))


@pytest.mark.parametrize("s", ["robot.speed=0.1", "robot.speed=1", "seed=7", "seed=-3", "seed=+5", "seed=0",
                               "a.b-c.d_e=12.5000", "x=-0.0", "timing.dt=0.05", "seed=007", "seed=1_000",
                               "robot.speed=1e-3", "robot.speed=.5", "robot.speed=5.", "seed= 5", "seed=5 ",
                               "robot.speed=nan", "+seed=3", "~seed=3", "seed@pkg=3", "seed=3,4", "a/b=1"])
def test_a_plain_number_is_read_as_the_grammar_reads_it(s):
    parser = OverridesParser.create()
    fast, want = _outcome(lambda: job_configs.parse_override(parser, s)), _outcome(lambda: parser.parse_overrides([s])[0])
    if want[1] is not None:
        assert fast[1] == want[1]
        return
    got, expected = fast[0], want[0]
    assert (got.type, got.key_or_group, got.value_type, got.package, got.input_line) == \
        (expected.type, expected.key_or_group, expected.value_type, expected.package, expected.input_line)
    assert type(got.value()) is type(expected.value())
    assert got.value() == expected.value() or (got.value() != got.value() and expected.value() != expected.value())
