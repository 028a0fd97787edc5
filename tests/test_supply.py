"""The object supply (docs/model.md sec. 1): the paper's respawn and the Poisson ``rate`` supply.

The rate supply's appearances are read from the ``objects`` log (``placed`` rows after step 0)
and checked against the Poisson process they should follow, across runs and time windows; the
floor cap is checked on the state after every step. The paper's supply keeps every record of
every existing config (bench/golden.py) and its run ids.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from forage import trial
from forage.config import ConfigError, config_hash, model_dict
from forage.model import Model
from conftest import assert_same_record, compose_config, observe

WINDOW = 10.0      # seconds per counting window


def _appearances(rec, dt, n_steps, k):
    """(W,) appearances of type k per window of WINDOW seconds (placements after the start)."""
    ob = rec.objects
    placed = (ob["kind"] == trial.PLACED) & (ob["step"] > 0) & (ob["object_type"] == k)
    per = round(WINDOW / dt)
    return np.bincount((ob["step"][placed] - 1) // per, minlength=n_steps // per)[: n_steps // per]


def _poisson_gof(counts, lam):
    """p-value of a chi-square goodness of fit of counts to Poisson(lam), bins 0, 1, 2, 3+."""
    observed = np.array([(counts == 0).sum(), (counts == 1).sum(), (counts == 2).sum(), (counts >= 3).sum()])
    pmf = stats.poisson.pmf([0, 1, 2], lam)
    expected = counts.size * np.append(pmf, 1 - pmf.sum())
    return stats.chisquare(observed, expected).pvalue


@pytest.fixture(scope="module")
def uncapped():
    """Set I with an empty start and a rate far below what would fill the floor: every draw appears."""
    cfg = compose_config("+experiment=set1", "supply=rate", "supply.rate=[0.05,0.12]", "supply.initial=0",
                         "timing.duration=120")
    m = Model.from_config(cfg)
    return m, trial.run(m, list(range(40)))


def test_rate_supply_appearances_fit_a_poisson_process(uncapped):
    m, recs = uncapped
    dt = m.cfg.timing.dt
    for k, rate in zip((1, 2), m.supply_rate):
        counts = np.concatenate([_appearances(r, dt, m.n_steps, k) for r in recs])   # runs x windows
        lam = rate * WINDOW
        assert counts.size == 40 * 12
        # The total over every run and window, and the distribution of the counts per window.
        total = counts.sum()
        mu = lam * counts.size
        assert stats.poisson.cdf(total, mu) > 1e-3 and stats.poisson.sf(total - 1, mu) > 1e-3, (k, total, mu)
        assert _poisson_gof(counts, lam) > 1e-3
        # Variance equals the mean (a Poisson process, not a regular or clumped one).
        assert abs(counts.var(ddof=1) / counts.mean() - 1) < 0.25
        # The test has power: the same counts reject a rate 40 % off.
        assert _poisson_gof(counts, 1.4 * lam) < 1e-3 or stats.poisson.cdf(total, 1.4 * mu) < 1e-3
        # Counts in early and late windows alike (the process does not drift).
        per_window = counts.reshape(40, 12)
        assert stats.mannwhitneyu(per_window[:, :6].ravel(), per_window[:, 6:].ravel()).pvalue > 1e-3


def test_rate_supply_starts_with_the_initial_objects_and_never_lets_one_reappear(uncapped):
    m, recs = uncapped
    for rec in recs:
        ob = rec.objects
        assert not (ob["step"] == 0).any()            # supply.initial=0: an empty floor at the start
        # Every object id alternates placed, picked, placed, ...; its first row is a placement.
        for j in np.unique(ob["object"]):
            kinds = ob["kind"][ob["object"] == j]
            assert (kinds[::2] == trial.PLACED).all() and (kinds[1::2] == trial.PICKED).all()
    # Objects were delivered and none reappeared: under respawn every delivering step has a
    # placement at that step; here only as often as an appearance falls on it by chance.
    hits = steps = 0
    for rec in recs:
        ev, ob = rec.events, rec.objects
        delivering = np.unique(ev["step"][(ev["kind"] == trial.ARRIVE) & (ev["object_type"] > 0)])
        steps += delivering.size
        hits += np.isin(delivering, ob["step"][ob["kind"] == trial.PLACED]).sum()
    assert steps > 50 and hits / steps < 0.1, (hits, steps)


def test_rate_supply_never_exceeds_the_floor_cap():
    cfg = compose_config("+experiment=set2", "supply=rate", "supply.rate=[2.0,5.0]", "supply.initial=[0,2]",
                         "swarm.objects=[3,4]", "timing.duration=60")
    ro = observe(Model.from_config(cfg), (0, 1, 2))
    cap = ro.model.n_objects
    for k in (1, 2):
        floor = (ro.on_floor & (ro.kind == k)).sum(axis=2)              # (T, B)
        assert floor.max() <= cap[k - 1]
        # At this rate the floor is at the cap nearly always: the check is not vacuous.
        assert (floor == cap[k - 1]).mean() > 0.9
    for rec in ro.records:
        ob = rec.objects
        assert ((ob["step"] == 0) & (ob["kind"] == trial.PLACED)).sum() == 2
        # A placement is never on a slot already on the floor: the log alternates per object.
        for j in np.unique(ob["object"]):
            kinds = ob["kind"][ob["object"] == j]
            assert (kinds[::2] == trial.PLACED).all() and (kinds[1::2] == trial.PICKED).all()


def test_rate_supply_is_the_same_alone_and_in_a_mixed_batch():
    a = Model.from_config(compose_config("+experiment=set2", "supply=rate", "supply.rate=0.3", "timing.duration=40"))
    b = Model.from_config(compose_config("+experiment=set2", "supply=rate", "supply.rate=[0.02,0.6]", "timing.duration=40"))
    assert a.shape_key() == b.shape_key()            # the rate does not split a batch
    mixed = trial.run([a, b, a], [3, 4, 5])
    alone = trial.run(b, [4])[0]
    assert_same_record(mixed[1], alone, "supply.rate=[0.02,0.6] in a mixed batch")


def test_the_papers_supply_keeps_its_run_id_and_stored_config():
    cfg = compose_config("+experiment=set1")
    assert cfg.supply.name == "respawn"
    assert "supply" not in model_dict(cfg)
    rate = compose_config("+experiment=set1", "supply=rate", "supply.rate=0.1")
    assert model_dict(rate)["supply"] == {"name": "rate", "rate": 0.1, "initial": None}
    assert config_hash(rate) != config_hash(cfg)
    # An integer rate is the run of the same float rate.
    assert config_hash(compose_config("+experiment=set1", "supply=rate", "supply.rate=1")) == \
        config_hash(compose_config("+experiment=set1", "supply=rate", "supply.rate=1.0"))


@pytest.mark.parametrize("overrides, key, rule", [
    (("supply=rate", "supply.rate=-0.5"), "supply.rate", ">= 0"),
    (("supply=rate", "supply.rate=[0.1,-1]"), "supply.rate[1]", ">= 0"),
    (("supply=rate", "supply.rate=[0.1,0.2,0.3]"), "supply.rate", "list of two"),
    (("supply=rate", "supply.rate=0.1", "supply.initial=31"), "supply.initial", "<= swarm.objects[0]"),
    (("supply=rate", "supply.rate=0.1", "supply.initial=[1,-2]"), "supply.initial[1]", "non-negative integer"),
    (("supply=rate", "supply.rate=null"), "supply.rate", "needs supply.rate"),
    (("supply.rate=0.1",), "supply.rate", "only to supply=rate"),
    (("supply.initial=3",), "supply.initial", "only to supply=rate"),
    (("supply.name=trickle",), "supply.name", "unknown supply"),
])
def test_bad_supply_values_name_key_value_and_rule(overrides, key, rule):
    with pytest.raises(ConfigError) as e:
        compose_config("+experiment=set1", *overrides)
    assert e.value.key == key and rule in str(e.value), str(e.value)


@pytest.mark.parametrize("experiment, rate", [("set1", "0.2"), ("set2", "[0.05,0.3]")])
def test_rate_supply_runs_from_the_command_line(tmp_path, experiment, rate):
    import shlex
    import subprocess
    import sys

    from forage import store

    root = tmp_path / "store"
    cmd = (f"{shlex.quote(sys.executable)} -m forage +experiment={experiment} supply=rate 'supply.rate={rate}' "
           f"supply.initial=0 timing.duration=40 -m 'seed=range(2)' store.root={root}")
    res = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    runs = store.read(root, "runs", strict=True)
    assert len(runs) == 2
    for c in runs["config"]:
        sp = json.loads(c)["supply"]
        assert sp["name"] == "rate" and sp["initial"] == 0
    objects = store.read(root, "objects", strict=True)
    assert not (objects["t"] == 0).any() and (objects["kind"] == "placed").any()
