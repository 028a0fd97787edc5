"""Environments that change during a run (docs/model.md sec. 7): ``supply.schedule``,
``swarm.schedule`` and ``algorithm.leave.schedule``.

Guard rails first: the run ids of configs that use no schedule (the paper's respawn, the rate
supply, thresholds, the fixed rule) are pinned to the values main computed before the schedules
existed, so an unset schedule provably leaves every run id alone (bench/golden.py checks the
records, ``rate`` and ``rate_set2`` among them).
"""
from __future__ import annotations

import pytest

from forage.config import config_hash
from conftest import compose_config

# Computed with the code before the schedules (commit d251247): an unset schedule is left out of
# model_dict, so these must not move.
RUN_IDS_BEFORE_SCHEDULES = {
    ("+experiment=set1",): "75c8c4e8a263",
    ("+experiment=set2",): "67efa3e38918",
    ("+experiment=set1", "supply=rate", "supply.rate=0.1"): "3dc045e24404",
    ("+experiment=set1", "supply=rate", "supply.rate=0.25", "supply.initial=0", "timing.duration=1800"): "448b5b55a93c",
    ("+experiment=set2", "supply=rate", "supply.rate=[0.05,0.3]", "supply.initial=[0,2]"): "407864ce0fc3",
    ("+experiment=set1", "algorithm=threshold"): "a7f38c739f2f",
    ("+experiment=set1", "algorithm.leave.rule=fixed"): "90ee2bca8f22",
    ("+experiment=set1", "swarm.robots=40", "timing.duration=1800"): "5808c334ba80",
}


@pytest.mark.parametrize("overrides", list(RUN_IDS_BEFORE_SCHEDULES), ids=" ".join)
def test_run_ids_without_schedules_are_those_before_schedules(overrides):
    assert config_hash(compose_config(*overrides)) == RUN_IDS_BEFORE_SCHEDULES[overrides]
