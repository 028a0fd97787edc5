"""Arena geometry (paper Sec. II, III-B): unit checks, then invariants over seeded, observed runs."""
from __future__ import annotations

import numpy as np
import pytest

from forage.arena import Arena
from forage.state import RESTING, SEARCHING

SQUARE = Arena("square", 1.5, 0.3)
CIRCLE = Arena("circle", 1.7, 0.3)


def test_wall_gap_and_normal_square():
    pos = np.array([[0.0, 0.0], [1.0, 0.2], [-0.3, -1.4], [2.0, 0.0]])
    np.testing.assert_allclose(SQUARE.wall_gap(pos), [1.5, 0.5, 0.1, -0.5])
    np.testing.assert_array_equal(SQUARE.wall_normal(pos[1:]), [[1, 0], [0, -1], [1, 0]])


def test_wall_gap_and_normal_circle():
    pos = np.array([[0.0, 0.0], [0.6, 0.8], [0.0, -1.6]])
    np.testing.assert_allclose(CIRCLE.wall_gap(pos), [1.7, 0.7, 0.1])
    np.testing.assert_allclose(CIRCLE.wall_normal(pos[1:]), [[0.6, 0.8], [0.0, -1.0]])


@pytest.mark.parametrize("arena", [SQUARE, CIRCLE], ids=["square", "circle"])
def test_clamp_keeps_positions_inside_by_margin(arena):
    rng = np.random.default_rng(0)
    pos = rng.uniform(-3, 3, size=(500, 2))
    before = pos.copy()
    out = arena.clamp(pos, 0.035)
    np.testing.assert_array_equal(pos, before)  # argument untouched
    assert (arena.wall_gap(out) >= 0.035 - 1e-12).all()
    inside = arena.wall_gap(pos) >= 0.035
    np.testing.assert_array_equal(out[inside], pos[inside])  # points already inside do not move


@pytest.mark.parametrize("arena", [SQUARE, CIRCLE], ids=["square", "circle"])
def test_samplers_respect_floor_and_nest(arena):
    rng = np.random.default_rng(1)
    floor = arena.sample_floor(rng, 2000, 0.05)
    assert floor.shape == (2000, 2)
    assert (arena.wall_gap(floor) >= 0.05).all()
    assert (np.hypot(*floor.T) >= arena.nest_radius + 0.05).all()
    nest = arena.sample_nest(rng, 500, 0.035)
    assert nest.shape == (500, 2)
    assert (np.hypot(*nest.T) <= arena.nest_radius - 0.035).all()
    # Uniform on the floor: the share of points in the right half is about one half.
    assert abs((floor[:, 0] > 0).mean() - 0.5) < 0.05
    # Same generator state, same points (no hidden randomness).
    np.testing.assert_array_equal(arena.sample_floor(np.random.default_rng(3), 50, 0.05),
                                  arena.sample_floor(np.random.default_rng(3), 50, 0.05))


# ---------------------------------------------------------------------------------------------
# Invariants at every step of seeded runs (state after each step, via trial.run's observer).

NAMES = ["set1", "set2", "set2-trip", "set2-circle", "crowded", "set2-rate"]


def _arena(ro) -> Arena:
    return Arena.from_config(ro.model.cfg.arena)


@pytest.mark.parametrize("name", NAMES)
def test_robots_stay_in_the_arena(rollout, name):
    ro = rollout(name)
    r = ro.model.cfg.robot.radius
    gap = _arena(ro).wall_gap(ro.pos)
    assert gap.min() >= r - 1e-9, f"a robot body crossed the wall (gap {gap.min():.4f} < radius {r})"
    assert np.isfinite(ro.pos).all()


@pytest.mark.parametrize("name", NAMES)
def test_resting_robots_are_in_the_nest(rollout, name):
    ro = rollout(name)
    resting = ro.phase == RESTING
    r = np.hypot(ro.pos[..., 0], ro.pos[..., 1])
    assert resting.any() and (~resting).any()  # both cases occur, so the check is not vacuous
    assert (r[resting] < ro.model.cfg.arena.nest_radius).all()


@pytest.mark.parametrize("name", NAMES)
def test_robots_start_resting_in_the_nest(rollout, name):
    ro = rollout(name)
    cfg = ro.model.cfg
    # After step 1 a robot has moved at most one step from where it started, inside the nest,
    # and none can be returning yet.
    step_len = cfg.robot.speed * cfg.timing.dt
    assert ro.steps[0] == 1
    assert (np.hypot(ro.pos[0, ..., 0], ro.pos[0, ..., 1]) < cfg.arena.nest_radius + step_len + 1e-12).all()
    assert set(np.unique(ro.phase[0])) <= {RESTING, SEARCHING}
    for rec in ro.records:
        assert (rec.events["step"] >= 1).all()


@pytest.mark.parametrize("name", NAMES)
def test_floor_objects_lie_on_the_floor_without_overlap(rollout, name):
    ro = rollout(name)
    arena = _arena(ro)
    r_obj = ro.model.cfg.swarm.object_radius
    T, B, M, _ = ro.opos.shape
    # Check every 10th step (objects move only when delivered and respawned).
    for t in range(0, T, 10):
        for b in range(B):
            p = ro.opos[t, b][ro.on_floor[t, b]]
            assert (arena.wall_gap(p) >= r_obj - 1e-12).all()
            assert (np.hypot(*p.T) >= arena.nest_radius + r_obj - 1e-12).all()
            d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
            np.fill_diagonal(d, np.inf)
            assert d.min() >= 2 * r_obj, f"objects overlap at step {ro.steps[t]} of trial {b}"
