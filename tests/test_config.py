"""Validation before anything is written (issue 6): every rule names key, value and rule.

Four layers are tested: ``from_dict`` (OmegaConf's typing against the schema, unknown keys, and
``config.validate``: ranges, orderings, geometry, learning rules); Hydra composing against the
schema, its errors worded by ``forage.__main__.composition_error``; the command-line pre-flight of
config groups ``check_overrides`` (unknown options listed); and the CLI itself, which must exit
non-zero with one line on stderr, no traceback, and leave the store byte-for-byte untouched,
for single runs and for sweeps.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os

import pytest
from hydra import compose as hydra_compose
from hydra import initialize_config_module
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ConfigKeyError

from forage import runs
from forage.__main__ import check_overrides, composition_error, config_groups, one_line
from forage.config import ConfigError, config_hash, from_dict, model_dict, to_dict
from forage.model import Model

SMALL = ("+experiment=set2", "timing.duration=20", "timing.search_time=5", "swarm.robots=5", "swarm.objects=[4,4]")


@pytest.fixture(scope="module")
def base(compose) -> dict:
    """A valid Set II config as the plain dict the entry point hands to from_dict."""
    return to_dict(compose(*SMALL))


def _with(d: dict, path: tuple, value) -> dict:
    d = copy.deepcopy(d)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


# (path, value, key named in the error, fragment of the rule)
BAD = [
    (("swarm", "robots"), 0, "swarm.robots", "positive integer"),
    (("swarm", "robots"), 2.5, "swarm.robots", "must be an integer"),
    (("swarm", "robots"), True, "swarm.robots", "must be an integer"),
    (("swarm", "robots"), "abc", "swarm.robots", "must be an integer"),
    (("swarm", "robots"), None, "swarm.robots", "must be an integer"),
    (("swarm", "objects"), [3], "swarm.objects", "list of two"),
    (("swarm", "objects"), [-1, 3], "swarm.objects[0]", "non-negative integer"),
    (("swarm", "objects"), [2, 1.5], "swarm.objects[1]", "must be an integer"),
    (("swarm", "objects"), 3, "swarm.objects", "must be a list"),
    (("swarm", "objects"), [0, 0], "swarm.objects", "at least one"),
    (("swarm", "objects"), [3000, 3000], "swarm.objects", "do not fit"),
    (("swarm", "capability"), [0.6, 0.2], "swarm.capability", "low must be <= high"),
    (("swarm", "capability"), [0.0, 1.5], "swarm.capability[1]", "[0, 1]"),
    (("swarm", "object_radius"), 0.0, "swarm.object_radius", "> 0"),
    (("algorithm", "leave", "p_min"), 1.5, "algorithm.leave.p_min", "probability in [0, 1]"),
    (("algorithm", "leave", "p_min"), -0.1, "algorithm.leave.p_min", "probability in [0, 1]"),
    (("algorithm", "leave", "p_min"), math.nan, "algorithm.leave.p_min", "finite"),
    (("algorithm", "leave", "p_max"), math.inf, "algorithm.leave.p_max", "finite"),
    (("algorithm", "leave", "p_min"), "abc", "algorithm.leave.p_min", "number"),
    (("algorithm", "leave", "p_min"), 0.09, "algorithm.leave.p_min", "<= algorithm.leave.p_max"),
    (("algorithm", "leave", "p_initial"), 0.001, "algorithm.leave.p_initial", "[p_min, p_max]"),
    (("algorithm", "leave", "p_initial"), 0.5, "algorithm.leave.p_initial", "[p_min, p_max]"),
    (("algorithm", "leave", "delta"), -0.001, "algorithm.leave.delta", ">= 0"),
    (("algorithm", "leave", "delta"), math.nan, "algorithm.leave.delta", "finite"),
    (("algorithm", "name"), "foo", "algorithm.name", "valid: original, modified"),
    (("algorithm", "pickup", "p_max"), 1.2, "algorithm.pickup.p_max", "probability in [0, 1]"),
    (("algorithm", "pickup", "p_min"), [0.002, 0.5], "algorithm.pickup.p_min[1]", "<= algorithm.pickup.p_max"),
    (("algorithm", "pickup", "p_initial"), [0.075], "algorithm.pickup.p_initial", "list of two"),
    (("algorithm", "pickup", "delta"), "x", "algorithm.pickup.delta", "number"),
    (("algorithm", "pickup", "delta"), True, "algorithm.pickup.delta", "number"),
    (("algorithm", "pickup", "update"), "sometimes", "algorithm.pickup.update", "valid: attempt, trip"),
    (("algorithm", "pickup"), None, "algorithm.pickup", "needs pick-up parameters"),
    (("algorithm", "pickup"), [1], "algorithm.pickup", "must be a mapping with keys p_initial"),
    (("algorithm", "leave"), None, "algorithm.leave", "must be a mapping with keys p_initial"),
    # The learning rules and the type assignment (forage.rules), resolved before anything runs.
    (("algorithm", "leave", "rule"), "vdrr", "algorithm.leave.rule", "unknown learning rule; valid: vdr, constant, fixed"),
    (("algorithm", "leave", "rule"), "", "algorithm.leave.rule", "one of vdr, constant, fixed"),
    (("algorithm", "leave", "rule"), "no_such_module_xyz:rule", "algorithm.leave.rule", "cannot import learning rule"),
    (("algorithm", "leave", "rule"), "forage.rules:no_such_rule", "algorithm.leave.rule", "cannot import learning rule"),
    (("algorithm", "leave", "rule"), "forage.rules:RULES", "algorithm.leave.rule", "is not a function"),
    (("algorithm", "leave", "rule"), ["vdr"], "algorithm.leave.rule", "must be a string"),
    (("algorithm", "pickup", "rule"), "VDR", "algorithm.pickup.rule", "unknown learning rule; valid: vdr, constant, fixed"),
    (("algorithm", "pickup", "rule"), "no_such_module_xyz.sub:rule", "algorithm.pickup.rule", "cannot import learning rule"),
    (("algorithm", "pickup", "rule"), "math:pi", "algorithm.pickup.rule", "is not a function"),
    (("algorithm", "assign"), "coin", "algorithm.assign", "unknown type assignment; valid: proportional, uniform"),
    (("algorithm", "assign"), "Uniform", "algorithm.assign", "valid: proportional, uniform"),
    (("timing", "dt"), 0.0, "timing.dt", "> 0"),
    (("timing", "dt"), -0.1, "timing.dt", "> 0"),
    (("timing", "dt"), math.nan, "timing.dt", "finite"),
    (("timing", "duration"), 0.0, "timing.duration", "> 0"),
    (("timing", "duration"), 20.05, "timing.duration", "multiple of timing.dt"),
    (("timing", "search_time"), 25.0, "timing.search_time", "<= timing.duration"),
    (("timing", "search_time"), 5.05, "timing.search_time", "multiple of timing.dt"),
    (("record", "every"), 0.15, "record.every", "multiple of timing.dt"),
    (("record", "every"), 0.0, "record.every", "> 0"),
    (("robot", "speed"), 1.0, "robot.speed", "must not exceed robot.radius"),
    (("robot", "radius"), 0.0, "robot.radius", "> 0"),
    (("robot", "heading_noise"), -0.1, "robot.heading_noise", ">= 0"),
    (("arena", "shape"), "hex", "arena.shape", "valid: square, circle"),
    (("arena", "side"), None, "arena.side", "needs arena.side > 0"),
    (("arena", "side"), -3.0, "arena.side", "needs arena.side > 0"),
    (("arena", "radius"), 1.0, "arena.radius", "leave it null"),
    (("arena", "nest_radius"), 1.45, "arena.nest_radius", "no floor"),
    (("arena", "nest_radius"), 0.01, "arena.nest_radius", "must exceed robot.radius"),
    (("seed",), -1, "seed", "[0, 2**63)"),
    (("seed",), 2**63, "seed", "[0, 2**63)"),
    (("seed",), True, "seed", "must be an integer"),
    (("seed",), 1.5, "seed", "must be an integer"),
    (("experiment",), "a/b", "experiment", "names a folder"),
    (("experiment",), "", "experiment", "names a folder"),
    (("experiment",), "_hidden", "experiment", "names a folder"),
    (("experiment",), None, "experiment", "must be a string"),
    (("store", "root"), "", "store.root", "non-empty path"),
    (("typo",), 5, "typo", "unknown key; valid keys at the top level: experiment, seed"),
    (("swarm", "typo"), 5, "swarm.typo", "unknown key; valid keys in swarm: robots, objects"),
    (("algorithm", "pickup", "typo"), 5, "algorithm.pickup.typo", "valid keys in algorithm.pickup"),
    (("swarm",), [1, 2], "swarm", "must be a mapping with keys robots, objects"),
    (("arena", "side"), "x", "arena.side", "must be a number or null"),
    (("experiment",), "${nowhere}", "experiment", "cannot resolve"),
]


@pytest.mark.parametrize("path,value,key,rule", BAD, ids=[f"{'.'.join(b[0])}={b[1]!r}" for b in BAD])
def test_bad_value_names_key_value_and_rule(base, path, value, key, rule):
    with pytest.raises(ConfigError) as err:
        from_dict(_with(base, path, value))
    e = err.value
    assert e.key == key
    assert rule in e.rule
    assert str(e).startswith(f"invalid config: {key}=") and "\n" not in str(e)
    if key == ".".join(path) and not (isinstance(value, float) and math.isnan(value)):
        assert e.value == value


@pytest.mark.parametrize("value", ["uniform", "coin"])
def test_assign_with_the_original_algorithm_is_rejected(compose, value):
    d = to_dict(compose("+experiment=set1"))
    d["algorithm"]["assign"] = value
    with pytest.raises(ConfigError) as err:
        from_dict(d)
    assert (err.value.key, err.value.value) == ("algorithm.assign", value)
    assert "applies only to the modified algorithm" in err.value.rule


def test_a_bad_rule_is_rejected_before_anything_runs(compose, tmp_path):
    """A config built by hand (no from_dict) with an unimportable rule: runs.execute validates
    every config before the first trial, so nothing is simulated and the store is not created."""
    root = tmp_path / "store"
    good = compose(*SMALL, f"store.root={root}")
    bad = compose(*SMALL, "seed=1", f"store.root={root}")
    bad.algorithm.pickup.rule = "no_such_module_xyz:rule"
    with pytest.raises(ConfigError, match="algorithm.pickup.rule='no_such_module_xyz:rule': cannot import"):
        runs.execute([good, bad])
    bad.algorithm.pickup.rule = "forage.rules:ASSIGNMENTS"
    with pytest.raises(ConfigError, match="is not a function"):
        Model.from_config(bad)
    assert not root.exists()


def test_rule_keys_reach_the_model(compose):
    cfg = compose(*SMALL, "algorithm.leave.rule=constant", "algorithm.pickup.rule=forage.rules:fixed",
                  "algorithm.assign=uniform")
    assert (cfg.algorithm.leave.rule, cfg.algorithm.pickup.rule, cfg.algorithm.assign) == \
        ("constant", "forage.rules:fixed", "uniform")
    m = Model.from_config(cfg)
    assert (m.leave_rule, m.pickup_rule, m.assign) == ("constant", "forage.rules:fixed", "uniform")
    default = Model.from_config(compose(*SMALL))
    assert (default.leave_rule, default.pickup_rule, default.assign) == ("vdr", "vdr", "proportional")
    # Rules and assignment fix the code path of a batch, so they are part of its shape key.
    assert m.shape_key() != default.shape_key()
    original = Model.from_config(compose("+experiment=set1", "algorithm.leave.rule=fixed"))
    assert (original.leave_rule, original.pickup_rule, original.assign) == ("fixed", None, "proportional")


def test_rule_keys_enter_the_run_id(compose):
    base = compose(*SMALL)
    assert model_dict(base)["algorithm"]["leave"]["rule"] == "vdr"
    assert model_dict(base)["algorithm"]["pickup"]["rule"] == "vdr"
    assert model_dict(base)["algorithm"]["assign"] == "proportional"
    ids = {config_hash(compose(*SMALL, *o)) for o in
           [(), ("algorithm.leave.rule=constant",), ("algorithm.pickup.rule=constant",), ("algorithm.assign=uniform",)]}
    assert len(ids) == 4


def test_pickup_with_the_original_algorithm_is_rejected(compose):
    d = to_dict(compose("+experiment=set1"))
    d["algorithm"]["pickup"] = to_dict(compose("+experiment=set2"))["algorithm"]["pickup"]
    with pytest.raises(ConfigError, match="apply only to algorithm=modified"):
        from_dict(d)


@pytest.mark.parametrize("overrides", [
    ("+experiment=set1",), ("+experiment=set2",), ("+experiment=set2", "algorithm.pickup.update=trip"),
    ("+experiment=set2", "arena=circle"), ("+experiment=set2", "algorithm.pickup.p_initial=[0.05,0.1]"),
    ("+experiment=set1", "swarm.objects=[0,10]"),
])
def test_valid_configs_pass(compose, overrides):
    cfg = compose(*overrides)
    assert from_dict(to_dict(cfg)) == cfg


def test_ints_hash_like_floats(base, compose):
    """timing.duration=20 from a plain dict is the run the CLI writes for timing.duration=20."""
    as_int = _with(_with(base, ("timing", "duration"), 20), ("arena", "side"), 3)
    assert isinstance(from_dict(as_int).timing.duration, float)
    assert config_hash(from_dict(as_int)) == config_hash(compose(*SMALL))
    # The pick-up parameters are typed Any (one number or a list of two): their ints too.
    assert config_hash(compose(*SMALL, "algorithm.pickup.p_max=1", "algorithm.pickup.p_min=[0,0.001]")) == \
        config_hash(compose(*SMALL, "algorithm.pickup.p_max=1.0", "algorithm.pickup.p_min=[0.0,0.001]"))


# run_ids of configs written before the learning-rule keys existed (computed with the hand-typed
# config.py): apart from those keys, the model_dict and so the run_id must not change.
RUN_IDS_WITHOUT_RULE_KEYS = {
    ("+experiment=set1",): "115da9b9c24e",
    ("+experiment=set1", "timing.duration=20", "timing.search_time=5"): "2f4e124b56a7",
    ("+experiment=set2",): "e5cee0261832",
    ("+experiment=set2", "algorithm.pickup.p_max=[1,1]", "algorithm.pickup.delta=0", "algorithm.pickup.p_initial=1"):
        "aea5c12006fd",
    ("+experiment=set2", "arena=circle", "arena.radius=2"): "4155685aa8f6",
}


@pytest.mark.parametrize("overrides", list(RUN_IDS_WITHOUT_RULE_KEYS), ids=" ".join)
def test_run_ids_unchanged_but_for_the_rule_keys(compose, overrides):
    d = model_dict(compose(*overrides))
    d["algorithm"]["leave"].pop("rule")
    d["algorithm"].pop("assign")
    if d["algorithm"]["pickup"] is not None:
        d["algorithm"]["pickup"].pop("rule")
    text = json.dumps(d, sort_keys=True, separators=(",", ":"))
    assert hashlib.sha256(text.encode()).hexdigest()[:12] == RUN_IDS_WITHOUT_RULE_KEYS[overrides]


# ---------------------------------------------------------------------------------------------
# The command-line pre-flight.


@pytest.mark.parametrize("overrides,key,rule", [
    (["algorithm=foo"], "algorithm", "unknown algorithm; valid: modified, original"),
    (["algorithm=original,foo"], "algorithm", "unknown algorithm; valid: modified, original"),
    (["arena=hex"], "arena", "unknown arena; valid: circle, square"),
    (["+experiment=set9"], "experiment", "unknown experiment; valid: "),
    (["experiment=set2"], "experiment", "write +experiment=set2"),
    (["foo/bar=x"], "foo/bar", "unknown config group"),
    (["seed=range(3)", "swarm=a,default"], "swarm", "unknown swarm; valid: default"),
])
def test_check_overrides_rejects(overrides, key, rule):
    with pytest.raises(ConfigError) as err:
        check_overrides(overrides)
    assert err.value.key == key
    assert rule in err.value.rule


def test_check_overrides_accepts_the_public_keys():
    check_overrides(["+experiment=set2", "seed=range(20)", "hydra/launcher=basic", "hydra.job.chdir=false",
                     "store.root=/tmp/x", "algorithm.pickup.p_min=0.01", "swarm.objects=[3,4]", "swarm.objects.0=3",
                     "algorithm=original,modified", "arena=glob(*)", "timing.duration=20", "record.every=0.5",
                     "~robot.clearance", "++seed=3"])


def test_groups_match_the_schema_choices():
    groups = config_groups()
    assert groups["algorithm"] == ["modified", "original", "threshold"]
    assert groups["nest"] == ["default"]
    assert groups["arena"] == ["circle", "square"]
    assert {"set1", "set2"} <= set(groups["experiment"])


# ---------------------------------------------------------------------------------------------
# Hydra composing against the schema: OmegaConf's errors as one-line ConfigErrors.


def _compose_error(*overrides: str):
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        try:
            hydra_compose("config", overrides=list(overrides))
        except ConfigCompositionException as e:
            return e
    pytest.fail(f"composing {overrides} did not fail")


@pytest.mark.parametrize("overrides,message", [
    (["swarm.typo=5"], "swarm.typo=5: unknown key; valid keys in swarm: robots, objects, capability, object_radius"),
    (["typo=5"], "typo=5: unknown key; valid keys at the top level: experiment, seed, algorithm"),
    (["+experiment=set2", "algorithm.pickup.typo=1"], "algorithm.pickup.typo=1: unknown key; valid keys in algorithm.pickup"),
    (["swarm.robots=abc"], "swarm.robots='abc': must be an integer"),
    (["swarm.robots=2.5"], "swarm.robots=2.5: must be an integer"),
    (["swarm.objects=[1,2.5]"], "swarm.objects[1]=2.5: must be an integer"),
    (["swarm.objects=3"], "swarm.objects=3: must be a list"),
    (["algorithm.leave.p_min=abc"], "algorithm.leave.p_min='abc': must be a number"),
    (["algorithm.leave=5"], "algorithm.leave=5: must be a mapping with keys p_initial, p_min, p_max, delta, rule"),
    (["swarm.robots.x=1"], "swarm.robots.x=1: swarm.robots is a value, it has no keys below it"),
    (["seed=abc"], "seed='abc': must be an integer"),
])
def test_composition_error_names_key_value_and_rule(overrides, message):
    err = composition_error(_compose_error(*overrides), overrides)
    assert isinstance(err, ConfigError)
    assert str(err) == f"invalid config: {message}" or str(err).startswith(f"invalid config: {message}")


@pytest.mark.parametrize("overrides,message", [
    (["+typo=5"], "typo=5: unknown key; valid keys at the top level"),
    (["++typo=5"], "typo=5: unknown key"),
    (["+swarm.typo=5"], "swarm.typo=5: unknown key; valid keys in swarm"),
    (["+experiment=set2", "+algorithm.pickup.typo=1"], "algorithm.pickup.typo=1: unknown key; valid keys in algorithm.pickup"),
    (["algorithm.leave.rule=no_such_module_xyz:f"], "algorithm.leave.rule='no_such_module_xyz:f': cannot import learning rule"),
    (["algorithm.assign=uniform"], "algorithm.assign='uniform': the type assignment applies only to the modified algorithm"),
])
def test_keys_added_with_plus_are_rejected_by_from_dict(compose, overrides, message):
    """Hydra adds a key with + or ++ even to a structured config: from_dict's merge rejects it."""
    with pytest.raises(ConfigError) as err:
        compose(*overrides)
    assert str(err.value).startswith(f"invalid config: {message}")


def test_one_line_flattens_hydra_errors():
    cause = ConfigKeyError("Key 'typo' not in 'SwarmConfig'\n    full_key: swarm.typo\n    object_type=SwarmConfig")
    exc = ConfigCompositionException("Could not override 'swarm.typo'.\nTo append to your config use +swarm.typo=5")
    exc.__cause__ = cause
    line = one_line(exc)
    assert "\n" not in line
    assert "Could not override 'swarm.typo'" in line and "Key 'typo' not in 'SwarmConfig'" in line
    assert "full_key" not in line


# ---------------------------------------------------------------------------------------------
# Through the CLI: one line, non-zero exit, the store untouched.


def _snapshot(root) -> dict:
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            st = os.stat(os.path.join(dirpath, f))
            out[os.path.join(dirpath, f)] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


@pytest.fixture(scope="module")
def existing_store(tmp_path_factory, compose):
    """A store holding one complete run, to check that rejected commands leave it untouched."""
    root = tmp_path_factory.mktemp("cfgstore") / "store"
    runs.execute([compose(*SMALL, f"store.root={root}")])
    return root


CLI_BAD = [
    (["+typo=5"], "typo=5", "unknown key"),
    (["swarm.typo=5"], "swarm.typo=5", "unknown key"),
    (["algorithm=foo"], "algorithm='foo'", "valid: modified, original"),
    (["algorithm.leave.p_min=1.5"], "algorithm.leave.p_min=1.5", "probability"),
    (["swarm.robots=abc"], "swarm.robots='abc'", "must be an integer"),
    (["+experiment=set1", "algorithm.pickup.p_min=0.5"], "algorithm.pickup.p_min=0.5", "only to algorithm=modified"),
    (["-m", "seed=0,1", "algorithm.leave.p_min=0.001,1.5"], "algorithm.leave.p_min=1.5", "before any job ran"),
    (["-m", "seed=0,abc"], "seed='abc'", "must be an integer"),
    (["+experiment=set1", "algorithm.assign=uniform"], "algorithm.assign='uniform'", "applies only to the modified algorithm"),
    (["+experiment=set1", "-m", "seed=0,1", "algorithm.assign=uniform"], "algorithm.assign='uniform'",
     "applies only to the modified algorithm"),
    (["+experiment=set1", "algorithm.pickup.rule=constant"], "algorithm.pickup.rule='constant'", "only to algorithm=modified"),
    (["algorithm.assign=coin"], "algorithm.assign='coin'", "valid: proportional, uniform"),
    (["algorithm.leave.rule=no_such_module_xyz:rule"], "algorithm.leave.rule='no_such_module_xyz:rule'", "cannot import"),
    (["-m", "seed=0,1", "algorithm.pickup.rule=forage.rules:RULES"], "algorithm.pickup.rule='forage.rules:RULES'",
     "is not a function"),
]


# Each rejection is checked in this process (``forage.__main__.cli``, what the console script
# runs); the first also as a subprocess, the command line as a user types it.
@pytest.mark.parametrize("args,named,rule", CLI_BAD, ids=[" ".join(c[0]) for c in CLI_BAD])
def test_cli_rejects_with_one_line_and_writes_nothing(forage_cli, forage_rejects, tmp_path, existing_store, args,
                                                      named, rule):
    before = _snapshot(existing_store)
    given = {a.split("=")[0].lstrip("+") for a in args}
    small = [a for a in SMALL if a.split("=")[0].lstrip("+") not in given]
    line = (*small, *args, f"store.root={existing_store}")
    if args == CLI_BAD[0][0]:
        res = forage_cli(*line, cwd=tmp_path, check=False)
        code, out, err = res.returncode, res.stdout, res.stderr
    else:
        code, out, err = forage_rejects(*line, cwd=tmp_path)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, out + err
    assert len(lines) == 1, err
    assert lines[0].startswith("forage: ") and named in lines[0] and rule in lines[0], lines[0]
    assert "Traceback" not in out + err
    assert _snapshot(existing_store) == before


def test_cli_rejects_before_creating_a_new_store(forage_rejects, tmp_path):
    root = tmp_path / "new-store"
    code, _, err = forage_rejects(*SMALL, "-m", "seed=range(3)", "timing.search_time=30", f"store.root={root}", cwd=tmp_path)
    assert code == 2 and "timing.search_time=30.0" in err
    assert not root.exists()


def test_compose_many_is_compose_of_each_job():
    """forage.composition.compose_many (a design's cells, composed once per choice of groups) gives
    each job what compose gives it alone: values, list elements, group choices, a rate supply."""
    from forage import composition

    jobs = [["+experiment=set1"], ["+experiment=set2", "algorithm.leave.delta=0.001", "seed=3"],
            ["+experiment=adaptation", "supply=rate", "supply.rate=0.05", "supply.initial=0", "swarm.robots=7"],
            ["+experiment=adaptation", "supply=rate", "supply.rate=0.25", "supply.initial=0", "swarm.robots=80"],
            ["+experiment=set1", "algorithm=threshold", "algorithm.threshold.range.1=3.0", "robot.speed=0.3"],
            ["+experiment=set1", "algorithm=threshold", "nest.cost_resting=0.0025"]]
    got = composition.compose_many(jobs)
    assert got == [composition.compose(*j) for j in jobs]
    assert got[4]["algorithm"]["threshold"]["range"][1] == 3.0 and got[3]["swarm"]["robots"] == 80
    got[0]["seed"] = -1                                  # fresh dicts: nothing shared with the next call
    assert composition.compose_many(jobs[:1])[0]["seed"] != -1
