"""Mixed-parameter batches (docs/performance.md): the trials of one batch may differ in every
parameter that does not change array shapes, and a trial's records are the same alone, in a
batch of its own config, or at any position of a mixed batch, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

from forage import trial
from forage.model import Model

from conftest import assert_same_record
from test_batch import assert_eventful

SHORT = ("timing.duration=40",)
# One cell per line: each differs from the others in several per-trial parameters.
CELLS = {
    "original": [
        ("+experiment=set1", "timing.search_time=10"),
        ("+experiment=set1", "timing.search_time=5", "robot.speed=0.3", "algorithm.leave.delta=0.001"),
        ("+experiment=set1", "timing.search_time=8", "robot.heading_noise=0.5", "arena.side=2.5",
         "arena.nest_radius=0.4", "swarm.capability=[0.5,1.0]", "algorithm.leave.p_initial=0.06"),
        ("+experiment=set1", "timing.search_time=10", "timing.dt=0.2", "timing.duration=80", "robot.speed=0.15",
         "record.every=2.0"),
    ],
    "modified": [
        ("+experiment=set2", "timing.search_time=10"),
        ("+experiment=set2", "timing.search_time=6", "robot.speed=0.25", "algorithm.pickup.delta=[0.001,0.01]",
         "algorithm.pickup.p_initial=[0.05,0.1]"),
        ("+experiment=set2", "timing.search_time=10", "arena.side=4.0", "algorithm.leave.p_max=0.2",
         "algorithm.pickup.p_max=0.3", "swarm.capability=[0.2,0.9]"),
    ],
}


def _models(compose, name):
    return [Model.from_config(compose(*cell, *([] if "timing.duration=80" in cell else SHORT))) for cell in CELLS[name]]


@pytest.mark.parametrize("name", CELLS)
def test_a_trial_is_the_same_alone_and_in_a_mixed_batch(compose, name):
    models = _models(compose, name)
    assert len({m.shape_key() for m in models}) == 1
    assert len({m.batch_key() for m in models}) == len(models)     # every cell differs
    seeds = [3, 4]
    alone = {(i, s): trial.run(m, [s])[0] for i, m in enumerate(models) for s in seeds}
    assert_eventful(alone.values())
    jobs = [(i, s) for s in seeds for i in range(len(models))]
    for order in (jobs, jobs[::-1], jobs[1::2] + jobs[::2]):
        recs = trial.run([models[i] for i, _ in order], [s for _, s in order])
        for (i, s), rec in zip(order, recs):
            assert_same_record(rec, alone[i, s], f"{name}: cell {i} seed {s} in order {order}")


def test_mixed_cells_really_differ(compose):
    """The equality above is not vacuous: the cells' records differ from one another."""
    models = _models(compose, "original")
    recs = trial.run(models, [3] * len(models))
    finals = [r.robots["p1_final"] for r in recs]
    assert all(not np.array_equal(finals[0], f) for f in finals[1:])


def test_a_batch_of_different_shapes_is_refused(compose):
    a = Model.from_config(compose("+experiment=set1", *SHORT))
    b = Model.from_config(compose("+experiment=set1", *SHORT, "swarm.robots=10"))
    with pytest.raises(ValueError, match="shape_key"):
        trial.run([a, b], [0, 1])
    with pytest.raises(ValueError, match="2 models for 3 seeds"):
        trial.run([a, a], [0, 1, 2])


def test_contact_geometry_is_part_of_the_shape(compose):
    """Radii and clearance fix the neighbour search of a batch: trials differing in them never
    share one (the launcher groups by shape_key, and trial.run refuses such a batch)."""
    a = Model.from_config(compose("+experiment=set1", *SHORT))
    for extra in ("robot.radius=0.04", "swarm.object_radius=0.03", "robot.clearance=0.02"):
        b = Model.from_config(compose("+experiment=set1", *SHORT, extra))
        assert a.shape_key() != b.shape_key(), extra
        with pytest.raises(ValueError, match="shape_key"):
            trial.run([a, b], [0, 1])
