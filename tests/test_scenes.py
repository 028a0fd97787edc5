"""Scene tests of the contact rules (paper Sec. II-A-1..5, II-B-1..5; docs/model.md sec. 2).

Each test builds a scene by hand (``trial.init`` monkeypatched to place the robots and objects
and set headings and capabilities), runs a few steps with ``trial.run`` and checks the outcome
against the paper's rule by geometry (half-planes, perpendicularity, distances), never by equality
with ``bench/reference.py``: a misreading shared by both would pass such a comparison.

A bounce heading is uniform on the half-circle away from the obstacle, so a bounce is checked by
its half-plane. Every scene runs on ``SEEDS`` in one batch, and ``assert_bounced_away`` also
checks, on the run's own step stream (docs/model.md sec. 4), that the raw bounce draw pointed
towards the obstacle for some seeds and away from it for others, so both branches of the flip
occurred. Each test says in a comment what a broken rule it would catch.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from forage import trial
from forage.model import Model
from forage.state import RESTING, RETURNING, SEARCHING

SEEDS = tuple(range(16))
KINDS = {name: i for i, name in enumerate(trial.EVENT_KINDS)}
# A short run in which every robot leaves the nest at step 1 (P1 = 1) and moves straight ahead
# unless a contact rule turns it (no heading noise). Scenes that need more override these.
SCENE = ("algorithm.leave.p_initial=1.0", "algorithm.leave.p_max=1.0", "robot.heading_noise=0")
EPS = 1e-9


@dataclass
class Played:
    """The states of a scene at steps 0..T (step 0: as placed), all trials (one per seed).

    pos, heading: (T+1, B, N, 2); phase, carrying, ignore, assigned: (T+1, B, N);
    on_floor: (T+1, B, M); bounce: (T+1, B, N, 2) the raw bounce draw of each step (row 0 unused).
    """

    model: Model
    records: list
    pos: np.ndarray
    heading: np.ndarray
    phase: np.ndarray
    carrying: np.ndarray
    ignore: np.ndarray
    assigned: np.ndarray
    on_floor: np.ndarray
    bounce: np.ndarray

    @property
    def step_len(self) -> float:
        return self.model.cfg.robot.speed * self.model.cfg.timing.dt

    def reach(self, what: str) -> float:
        """Contact distance between centres (the brief of ``phases.Params``)."""
        rb, sw = self.model.cfg.robot, self.model.cfg.swarm
        return {"robot": 2 * rb.radius + rb.clearance,
                "object": rb.radius + sw.object_radius + rb.clearance,
                "nest": self.model.cfg.arena.nest_radius + rb.radius + rb.clearance,
                "wall": rb.radius + rb.clearance}[what]

    def events(self, kind: str, step: int | None = None):
        """(trial, robot, object) of the events of ``kind`` (at ``step`` if given)."""
        out = []
        for b, rec in enumerate(self.records):
            ev = rec.events
            sel = ev["kind"] == KINDS[kind]
            if step is not None:
                sel &= ev["step"] == step
            out += [(b, int(r), int(o)) for r, o in zip(ev["robot"][sel], ev["object"][sel])]
        return out


def play(compose, monkeypatch, robots, objects, *overrides, steps=10, search=None, experiment="set1",
         capability=(0.0, 0.0), pobj=None, seeds=SEEDS) -> Played:
    """Run a hand-made scene.

    Args:
        robots: per robot ((x, y), (hx, hy)); the heading is normalised here. All robots start
            resting and (P1 = 1) leave at step 1.
        objects: per object ((x, y), type), type-1 objects first (the order of ``swarm.objects``).
        capability: (c1, c2) for every robot, or one pair per robot.
        pobj: (P_obj-1, P_obj-2) for every robot (modified algorithm), e.g. (0.15, 0) to assign type 1.
        steps: control steps to run (``timing.dt`` = 0.1 s); search: steps of a search (default
            ``steps``: a time-out at the end of the last step; 1: at the end of step 1).
    """
    kinds = [k for _, k in objects]
    assert kinds == sorted(kinds), "list type-1 objects first"
    cfg = compose(f"+experiment={experiment}", *SCENE, f"timing.duration={steps / 10:g}",
                  f"timing.search_time={(search or steps) / 10:g}", f"swarm.robots={len(robots)}",
                  f"swarm.objects=[{kinds.count(1)},{kinds.count(2)}]", *overrides)
    model = Model.from_config(cfg)
    N = len(robots)
    cap = np.broadcast_to(np.asarray(capability, float), (N, 2))
    real_init = trial.init
    snaps = []

    def snap(swarm, objs):
        snaps.append((swarm.pos.copy(), swarm.heading.copy(), swarm.phase.copy(), swarm.carrying.copy(),
                      swarm.ignore.copy(), swarm.assigned.copy(), objs.on_floor.copy()))

    def init(models, streams, arenas):
        swarm, objs = real_init(models, streams, arenas)
        for n, ((x, y), (hx, hy)) in enumerate(robots):
            swarm.pos[:, n] = (x, y)
            swarm.heading[:, n] = np.array([hx, hy]) / np.hypot(hx, hy)
        for j, ((x, y), _) in enumerate(objects):
            objs.pos[:, j] = (x, y)
        swarm.capability[:] = np.tile(cap, (swarm.n_trials, 1))
        if pobj is not None:
            swarm.pobj[:] = pobj
        snap(swarm.view(), objs)
        return swarm, objs

    monkeypatch.setattr(trial, "init", init)
    records = trial.run(model, list(seeds), observer=lambda step, swarm, objs: snap(swarm, objs))
    pos, heading, phase, carrying, ignore, assigned, on_floor = (np.stack(a) for a in zip(*snaps))
    # The raw bounce draws of the run: the same step stream trial.run consumes (model.md sec. 4).
    T = model.n_steps
    u = trial._Streams(seeds, N, T).block_draws(T)[:, trial.U_BOUNCE].reshape(T, len(seeds), N)
    a = 2 * np.pi * np.concatenate([np.zeros((1, len(seeds), N)), u])
    bounce = np.stack([np.cos(a), np.sin(a)], axis=-1)
    return Played(model, records, pos, heading, phase, carrying, ignore, assigned, on_floor, bounce)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def dot(a, b):
    return np.sum(np.asarray(a) * np.asarray(b), axis=-1)


def assert_bounced_away(new_h, away, raw):
    """A bounce: ``new_h`` (B, 2) is the raw draw ``raw`` (B, 2) or its opposite, on the half-circle
    facing ``away`` (B, 2) or (2,); and across the seeds the raw draw fell on both sides."""
    away = np.broadcast_to(unit(away), new_h.shape)
    assert (dot(new_h, away) >= -EPS).all(), f"headings towards the obstacle: {dot(new_h, away)}"
    same = np.linalg.norm(new_h - raw, axis=-1) < EPS
    opposite = np.linalg.norm(new_h + raw, axis=-1) < EPS
    assert (same | opposite).all(), "the new heading is not the step's bounce draw (or its flip)"
    towards = dot(raw, away) < 0
    assert towards.any() and (~towards).any(), "the seeds do not exercise both halves of the draw"


def wall_normal(shape: str, p):
    """Outward unit normal of the wall nearest to p (2,): the test's own geometry."""
    if shape == "circle":
        return unit(p)
    i = int(np.argmax(np.abs(p)))
    n = np.zeros(2)
    n[i] = np.sign(p[i])
    return n


# ---------------------------------------------------------------------------------------------
# Searching motion, Sec. II-A


def test_no_contact_moves_one_step_along_the_noisy_heading(compose, monkeypatch):
    """Sec. II-A-1: no contact -> forward one step length, the heading turned by the noise.

    Catches: a step of the wrong length, a move along the old heading instead of the new one, a
    turn beyond ``robot.heading_noise``, and noise that is not applied (or only to one side).
    """
    noise = 0.15
    h0 = unit((np.cos(0.5), np.sin(0.5)))
    sc = play(compose, monkeypatch, [((1.0, 0.5), h0)], [((-1.0, -1.0), 1)], f"robot.heading_noise={noise}")
    move = sc.pos[1, :, 0] - sc.pos[0, :, 0]
    new = sc.heading[1, :, 0]
    np.testing.assert_allclose(np.linalg.norm(move, axis=-1), sc.step_len, rtol=1e-12)
    np.testing.assert_allclose(move / sc.step_len, new, atol=1e-12)
    turn = np.arctan2(h0[0] * new[:, 1] - h0[1] * new[:, 0], dot(new, h0))
    assert (np.abs(turn) <= noise + EPS).all()
    assert (turn > noise / 2).any() and (turn < -noise / 2).any(), f"noise not applied both ways: {turn}"
    assert (sc.phase[1] == SEARCHING).all()


@pytest.mark.parametrize("headings", [((0, 1), (0, -1)), ((1, 0), (1, 0)), ((0, -1), (0, 1))],
                         ids=["towards", "parallel", "apart"])
def test_touching_robots_bounce_away_from_each_other(compose, monkeypatch, headings):
    """Sec. II-A-2: two searching robots too close -> both bounce away from each other, and keep
    bouncing on later steps while still too close (docs/model.md: "until apart" runs across
    steps); apart, they go straight on. Whatever their headings (the paper has no condition).

    Catches: a reversed or missing flip of the bounce, a bounce of only one robot of the pair, an
    away-direction taken from the wrong robot, a bounce that depends on the heading, and a bounce
    that goes on after the robots are apart.
    """
    a0, b0 = (1.0, 0.0), (1.0, 0.06)          # 6 cm apart: touching (reach 8 cm)
    sc = play(compose, monkeypatch, [(a0, headings[0]), (b0, headings[1])], [((-1.0, -1.0), 1)])
    r = sc.reach("robot")
    contact_later = False
    for s in range(1, sc.model.n_steps + 1):
        pa, pb = sc.pos[s - 1, :, 0], sc.pos[s - 1, :, 1]
        touching = np.linalg.norm(pa - pb, axis=-1) < r
        for n, away in ((0, pa - pb), (1, pb - pa)):
            new, old = sc.heading[s, :, n], sc.heading[s - 1, :, n]
            if s == 1:
                assert touching.all()
                assert_bounced_away(new, away, sc.bounce[s, :, n])
            else:
                assert (dot(new[touching], away[touching]) >= -EPS).all()
                np.testing.assert_allclose(new[~touching], old[~touching], atol=1e-12)
        # Bouncing away never brings the pair closer.
        d_after = np.linalg.norm(sc.pos[s, :, 0] - sc.pos[s, :, 1], axis=-1)
        assert (d_after[touching] >= np.linalg.norm(pa - pb, axis=-1)[touching] - EPS).all()
        contact_later |= s > 1 and touching.any()
    assert contact_later, "no seed still in contact after step 1: the multi-step bounce is untested"


def test_failed_pick_up_bounces_away_and_does_not_retry(compose, monkeypatch):
    """Sec. II-A-3, failure: the robot bounces away from the object and keeps searching; it does
    not retry the same object while still touching it (docs/model.md: one attempt per contact),
    and forgets it once out of reach.

    Catches: a bounce towards the object, a retry (or a new bounce) at every step of the
    contact, an object that is never forgotten (or forgotten while still touched).
    """
    obj = (1.05, 0.0)                           # 5 cm ahead: touching (reach 7 cm)
    sc = play(compose, monkeypatch, [((1.0, 0.0), (1, 0))], [(obj, 1), ((-1.0, -1.0), 1)], capability=(0.0, 0.0))
    assert sorted(sc.events("pickup_failure", step=1)) == [(b, 0, 0) for b in range(len(SEEDS))]
    assert len(sc.events("pickup_failure")) == len(SEEDS), "a robot retried the object"
    assert not sc.events("pickup_success")
    assert_bounced_away(sc.heading[1, :, 0], sc.pos[0, :, 0] - obj, sc.bounce[1, :, 0])
    assert (sc.ignore[1, :, 0] == 0).all()
    r = sc.reach("object")
    for s in range(2, sc.model.n_steps + 1):
        # Contact at the start of step s is sensed from the position after step s-1.
        near = np.linalg.norm(sc.pos[s - 1, :, 0] - obj, axis=-1) < r
        assert (sc.ignore[s, near, 0] == 0).all() and (sc.ignore[s, ~near, 0] == -1).all()
        # No bounce off the disregarded object: straight on (no noise, nothing else near).
        np.testing.assert_allclose(sc.heading[s, :, 0], sc.heading[1, :, 0], atol=1e-12)
    assert (np.linalg.norm(sc.pos[1, :, 0] - obj, axis=-1) < r).all(), "never touching at step 2: untested"
    assert (sc.ignore[-1, :, 0] == -1).all(), "the robot never lost contact: forgetting is untested"
    assert (sc.phase[1:-1, :, 0] == SEARCHING).all() and sc.on_floor[:, :, 0].all()


def test_successful_pick_up_carries_the_object_home(compose, monkeypatch):
    """Sec. II-A-3, success: the robot carries the object and heads for the nest (the origin) at
    once, the object leaves the floor.

    Catches: a success that leaves the object on the floor or the robot searching, a carried
    type that is not the object's, and a robot that bounces or goes on searching instead of
    heading home.
    """
    p0, obj = np.array([1.0, 0.4]), (1.05, 0.4)
    sc = play(compose, monkeypatch, [(p0, (1, 0))], [((-1.0, -1.0), 1), (obj, 2)], "robot.heading_noise=0.15",
              capability=(0.0, 1.0))
    assert sorted(sc.events("pickup_success", step=1)) == [(b, 0, 1) for b in range(len(SEEDS))]
    assert (sc.phase[1, :, 0] == RETURNING).all() and (sc.carrying[1, :, 0] == 2).all()
    assert not sc.on_floor[1, :, 1].any() and sc.on_floor[1, :, 0].all()
    np.testing.assert_allclose(sc.heading[1, :, 0], np.broadcast_to(-unit(p0), (len(SEEDS), 2)), atol=1e-12)
    np.testing.assert_allclose(sc.pos[1, :, 0], np.broadcast_to(p0 - sc.step_len * unit(p0), (len(SEEDS), 2)), atol=1e-12)


@pytest.mark.parametrize("other_kind", [2, 1], ids=["other-type", "assigned-type"])
def test_modified_object_of_the_other_type_is_an_obstacle(compose, monkeypatch, other_kind):
    """Sec. II-A-3 with Sec. IV-B (docs/model.md phase 3): a robot assigned type 1 touching a type-2
    object makes no attempt and no event, and bounces away from it as from an obstacle, again at
    the next step while still touching it; the same scene with a type-1 object is a pick-up.

    Catches: an attempt on (or a pick-up of) the other type, an obstacle remembered as a failure
    (``ignore`` set), a bounce towards it, and a robot that passes through it.
    """
    near, far = (1.05, 0.0), (-1.0, -1.0)
    objects = [(far, 1), (near, 2)] if other_kind == 2 else [(near, 1), (far, 2)]
    j = 1 if other_kind == 2 else 0
    sc = play(compose, monkeypatch, [((1.0, 0.0), (1, 0))], objects, steps=2,
              experiment="set2", capability=(1.0, 1.0), pobj=(0.15, 0.0))
    assert (sc.assigned[1, :, 0] == 1).all()
    if other_kind == 1:
        assert len(sc.events("pickup_success", step=1)) == len(SEEDS)
        return
    assert not sc.events("pickup_success") and not sc.events("pickup_failure")
    assert sc.on_floor[:, :, j].all() and (sc.ignore[:, :, 0] == -1).all()
    for s in (1, 2):
        p = sc.pos[s - 1, :, 0]
        assert (np.linalg.norm(p - near, axis=-1) < sc.reach("object")).all()
        assert_bounced_away(sc.heading[s, :, 0], p - near, sc.bounce[s, :, 0])


@pytest.mark.parametrize("p0, h0", [((0.33, 0.0), (-1, 0)), ((0.0, -0.32), (0.6, 0.8)), ((-0.15, 0.2), (0.3, -1))],
                         ids=["outside-radial", "outside-oblique", "inside-nest"])
def test_nest_boundary_bounces_searching_robots_heading_in(compose, monkeypatch, p0, h0):
    """Sec. II-A-4: a searching robot (not carrying) too close to the nest boundary and heading
    inwards bounces away from the centre (docs/model.md); it moves outwards.

    Catches: a reversed flip (a bounce towards the centre), a bounce off the wrong point, and a
    nest rule that lets searching robots pass the boundary.
    """
    sc = play(compose, monkeypatch, [(p0, h0)], [((-1.0, -1.0), 1)], steps=1)
    assert np.hypot(*p0) < sc.reach("nest") and dot(h0, p0) < 0
    assert_bounced_away(sc.heading[1, :, 0], p0, sc.bounce[1, :, 0])
    assert (np.linalg.norm(sc.pos[1, :, 0], axis=-1) > np.hypot(*p0)).all()


def test_robots_leaving_the_nest_heading_out_are_not_turned(compose, monkeypatch):
    """Sec. II-A-4 (docs/model.md phase 4): the nest rule turns only robots heading inwards, so a
    robot leaving the nest heading outwards goes straight out; one leaving heading inwards (as
    after an arrival) is turned outwards once, then goes straight out. Both are out of the nest
    after the run.

    Catches: a nest rule that bounces every robot inside the boundary (robots trapped in the nest
    or turned at every step), and one that never turns inward-heading robots.
    """
    out0, in0 = (0.15, 0.05), (-0.15, 0.0)
    sc = play(compose, monkeypatch, [(out0, (1, 0.2)), (in0, (1, 0))], [((-1.0, -1.0), 1)], steps=40)
    np.testing.assert_allclose(sc.heading[:, :, 0], np.broadcast_to(unit((1, 0.2)), sc.heading[:, :, 0].shape), atol=1e-12)
    assert_bounced_away(sc.heading[1, :, 1], in0, sc.bounce[1, :, 1])
    later = sc.heading[2:, :, 1]
    np.testing.assert_allclose(later, np.broadcast_to(sc.heading[1, :, 1], later.shape), atol=1e-12)
    assert (np.linalg.norm(sc.pos[-1], axis=-1) > sc.reach("nest")).all()


WALL_SCENES = {
    "square-side": ("square", (1.46, 0.2), (1, 0)),
    "square-oblique": ("square", (-0.3, -1.46), (0.6, -0.8)),
    "square-corner": ("square", (1.46, 1.455), (0.8, 0.6)),
    "circle": ("circle", 1.66 * unit((np.cos(2.0), np.sin(2.0))), (np.cos(2.3), np.sin(2.3))),
}


@pytest.mark.parametrize("name", list(WALL_SCENES))
def test_wall_bounces_robots_heading_into_it(compose, monkeypatch, name):
    """Sec. II-A-5: a searching robot too close to the arena wall and heading into it is bounced
    back: its new heading points inwards; it stays inside the arena.

    Catches: a reversed flip (a heading out through the wall), a wrong wall normal (the corner
    and the circle), and a wall rule that is not applied.
    """
    shape, p0, h0 = WALL_SCENES[name]
    p0 = np.asarray(p0)
    sc = play(compose, monkeypatch, [(p0, h0)], [((-1.0, -1.0), 1)], f"arena={shape}", steps=1)
    # In the corner both walls are within reach and ahead: away from both (docs/model.md).
    n = np.array([1.0, 1.0]) if name == "square-corner" else wall_normal(shape, p0)
    half = 1.5 if shape == "square" else 1.7
    gap = half - (np.abs(p0).max() if shape == "square" else np.hypot(*p0))
    assert gap < sc.reach("wall") and dot(h0, n) > 0
    assert_bounced_away(sc.heading[1, :, 0], -n, sc.bounce[1, :, 0])


@pytest.mark.parametrize("h0", [(0, 1), (-1, 0.5)], ids=["along", "away"])
def test_wall_does_not_turn_robots_heading_along_or_away(compose, monkeypatch, h0):
    """Sec. II-A-5 (docs/model.md: "when the robot is heading into it"): near the wall but not
    heading into it, the robot goes straight on.

    Catches: a wall rule that bounces every robot within reach of the wall.
    """
    sc = play(compose, monkeypatch, [((1.46, 0.2), h0)], [((-1.0, -1.0), 1)], steps=1)
    np.testing.assert_allclose(sc.heading[1, :, 0], np.broadcast_to(unit(h0), (len(SEEDS), 2)), atol=1e-12)


def test_wall_bounces_robots_heading_into_the_other_wall_of_a_corner(compose, monkeypatch):
    """Sec. II-A-5, literal reading: in a corner both walls are too close; a robot heading into the
    farther of the two (and away from the nearer) is bounced back from it.
    """
    p0 = np.array([1.458, 1.456])               # 4.2 cm and 4.4 cm from the walls (reach 4.5 cm)
    sc = play(compose, monkeypatch, [(p0, (-0.6, 0.8))], [((-1.0, -1.0), 1)], steps=1)
    assert (dot(sc.heading[1, :, 0], (0, 1)) <= EPS).all()


# Pairs of rules that apply at once (docs/model.md phase 4: wall > object > robot > nest). The
# two away-directions are opposite, so every seed lands in exactly one of the two half-planes:
# the winner's. Robot 0 is the one checked; objects are failed on (capability 0).
PRIORITY_SCENES = {
    # name: (robots [(pos, heading)], objects [(pos, type)], the winner's away-direction)
    "wall>object": ([((1.46, 0.0), (1, 0.2))], [((1.40, 0.0), 1)], (-1, 0)),
    "wall>robot": ([((1.46, 0.0), (1, 0.2)), ((1.40, 0.0), (0, 1))], [((-1.0, -1.0), 1)], (-1, 0)),
    "object>robot": ([((1.0, 0.0), (1, 0.2)), ((0.94, 0.0), (0, 1))], [((1.05, 0.0), 1)], (-1, 0)),
    "object>nest": ([((0.33, 0.0), (-1, 0.2))], [((0.38, 0.0), 1)], (-1, 0)),
    "robot>nest": ([((0.33, 0.0), (-1, 0.2)), ((0.39, 0.0), (0, 1))], [((-1.0, -1.0), 1)], (-1, 0)),
}


@pytest.mark.parametrize("name", list(PRIORITY_SCENES))
def test_bounce_priority(compose, monkeypatch, name):
    """Sec. II-A-2..5, priority (a choice of docs/model.md phase 4; the paper gives none): when two
    rules apply, the robot bounces off the obstacle of the higher one (wall > object > robot >
    nest).

    Catches: any swap of two adjacent rules in ``BOUNCE_PRIORITY``, and a bounce away from the
    sum or the mean of the obstacles.
    """
    robots, objects, away = PRIORITY_SCENES[name]
    sc = play(compose, monkeypatch, robots, objects, steps=1)
    p = np.asarray(robots[0][0])
    # Preconditions: both rules of the pair apply to robot 0.
    for rule in name.split(">"):
        if rule == "wall":
            assert 1.5 - np.abs(p).max() < sc.reach("wall") and robots[0][1][0] > 0
        elif rule == "object":
            assert np.hypot(*(p - objects[0][0])) < sc.reach("object")
        elif rule == "robot":
            assert np.hypot(*(p - np.asarray(robots[1][0]))) < sc.reach("robot")
        else:
            assert np.hypot(*p) < sc.reach("nest") and dot(robots[0][1], p) < 0
    assert_bounced_away(sc.heading[1, :, 0], away, sc.bounce[1, :, 0])


# ---------------------------------------------------------------------------------------------
# Returning motion, Sec. II-B


def assert_heads_home(sc: Played, n: int, steps):
    """At each of ``steps`` robot n (returning) turned straight to the origin and moved one step."""
    for s in steps:
        p = sc.pos[s - 1, :, n]
        assert (sc.phase[s - 1, :, n] == RETURNING).all()
        np.testing.assert_allclose(sc.heading[s, :, n], -unit(p), atol=1e-12)
        np.testing.assert_allclose(sc.pos[s, :, n], p - sc.step_len * unit(p), atol=1e-12)


def test_returning_robots_head_straight_home(compose, monkeypatch):
    """Sec. II-B-1: a returning robot, carrying (robot 0, picked up at step 1) or not (robot 1, its
    search timed out at step 1), moves straight towards the origin, without heading noise.

    Catches: a returning robot that keeps its search heading, or whose heading is noisy or
    points anywhere but the origin.
    """
    sc = play(compose, monkeypatch, [((1.0, 0.8), (1, 0)), ((-0.9, -1.1), (0, 1))], [((1.05, 0.8), 1)],
              "robot.heading_noise=0.15", steps=20, search=1, capability=(1.0, 1.0))
    assert (sc.carrying[1, :, 0] == 1).all() and (sc.carrying[1, :, 1] == 0).all()
    assert_heads_home(sc, 0, range(2, sc.model.n_steps + 1))
    assert_heads_home(sc, 1, range(2, sc.model.n_steps + 1))


def test_returning_robots_touching_move_away_from_each_other(compose, monkeypatch):
    """Sec. II-B-2: two returning robots (timed out at step 1) that touch at step 2 each move in
    the direction opposed to the other, not home, for that step.

    Catches: a returning robot that ignores the contact (heads home) or moves towards the other.
    """
    a0, b0 = (1.0, 0.0), (1.0, 0.095)          # 9.5 cm apart, 7.5 cm after step 1
    sc = play(compose, monkeypatch, [(a0, (0, 1)), (b0, (0, -1))], [((-1.0, -1.0), 1)],
              steps=2, search=1)
    pa, pb = sc.pos[1, :, 0], sc.pos[1, :, 1]
    assert (sc.phase[1] == RETURNING).all() and (np.linalg.norm(pa - pb, axis=-1) < sc.reach("robot")).all()
    np.testing.assert_allclose(sc.heading[2, :, 0], unit(pa - pb), atol=1e-12)
    np.testing.assert_allclose(sc.heading[2, :, 1], unit(pb - pa), atol=1e-12)
    assert (np.abs(dot(sc.heading[2, :, 0], -unit(pa))) < 0.05).all()   # not home: across it


def test_carrying_robot_touching_a_searching_robot_moves_away_from_it(compose, monkeypatch):
    """Sec. II-B-2 ("whether they are carrying objects or not"): a robot carrying an object
    (picked up at step 1) that touches a searching robot at step 2 moves away from it, here away
    from home; the searching robot bounces away from it (II-A-2).

    Catches: a contact rule of returning robots limited to returning pairs, and a carrying
    robot that pushes through towards the nest.
    """
    a0, b0, obj = (1.0, 0.0), (0.905, 0.0), (1.05, 0.0)
    sc = play(compose, monkeypatch, [(a0, (1, 0)), (b0, (1, 0))], [(obj, 1)], steps=2,
              capability=[(1.0, 1.0), (0.0, 0.0)])
    pa, pb = sc.pos[1, :, 0], sc.pos[1, :, 1]
    assert (sc.carrying[1, :, 0] == 1).all() and (sc.phase[1, :, 1] == SEARCHING).all()
    assert (np.linalg.norm(pa - pb, axis=-1) < sc.reach("robot")).all()
    np.testing.assert_allclose(sc.heading[2, :, 0], unit(pa - pb), atol=1e-12)
    assert (dot(sc.heading[2, :, 0], -unit(pa)) < -0.99).all()
    assert_bounced_away(sc.heading[2, :, 1], pb - pa, sc.bounce[2, :, 1])


@pytest.mark.parametrize("angle", [90, -90, 0, 45, -135])
def test_returning_robot_passes_an_object_along_its_edge(compose, monkeypatch, angle):
    """Sec. II-B-3: a returning robot touching an object does not pick it up; it moves along the
    tangent of the object's edge (new heading perpendicular to robot - object), on the side
    nearer the nest (a positive component towards the origin), and heads home again once clear.
    The robot meets the object at step 2, after its search timed out at step 1; ``angle`` is the
    direction from the object to the robot.

    Catches: a tangent on the side away from the nest (a reversed or missing flip: the angles
    cover both signs of the raw tangent), a heading into the object, a pick-up while returning.
    """
    obj = np.array([1.0, 0.3])
    d = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    p0 = obj + 0.0775 * d                        # out of reach (7 cm), inside it after step 1
    sc = play(compose, monkeypatch, [(p0, -d)], [(obj, 1)], steps=30, search=1,
              capability=(1.0, 1.0))
    assert (sc.phase[1, :, 0] == RETURNING).all() and not sc.events("pickup_success")
    r = sc.reach("object")
    touched = 0
    for s in range(2, sc.model.n_steps + 1):
        p, new = sc.pos[s - 1, :, 0], sc.heading[s, :, 0]
        near = np.linalg.norm(p - obj, axis=-1) < r
        if s == 2:
            assert near.all()
        np.testing.assert_allclose(dot(new[near], unit(p[near] - obj)), 0, atol=1e-12)
        assert (dot(new[near], -p[near]) > 0).all(), "the tangent is on the side away from the nest"
        np.testing.assert_allclose(new[~near], -unit(p[~near]), atol=1e-12)
        touched += near[0]
    assert sc.on_floor[:, :, 0].all()
    # It got past: it left the contact and ended nearer the nest than the object.
    assert 2 <= touched < sc.model.n_steps - 1
    assert (np.linalg.norm(sc.pos[-1, :, 0], axis=-1) < np.hypot(*obj) - r).all()


def test_returning_robots_pass_the_nest_boundary_and_arrive(compose, monkeypatch):
    """Sec. II-B-4 (and II-A-4: "if the robot is carrying an object, it will be allowed to pass"):
    a returning robot, carrying (robot 0) or not (robot 1, timed out at step 1), crosses the
    nest boundary without a bounce and arrives (``arrive``) at the first step it is inside the
    nest; the carried object is delivered and a new one placed.

    Catches: a nest rule applied to returning robots (a bounce at the boundary), an arrival
    missed or early, and a delivery that is not recorded or not respawned.
    """
    sc = play(compose, monkeypatch, [((0.36, 0.02), (1, 0)), ((0.0, -0.36), (1, 0))], [((0.41, 0.02), 1)],
              steps=10, search=1, capability=(1.0, 1.0))
    nest = sc.model.cfg.arena.nest_radius
    for n in (0, 1):
        r = np.linalg.norm(sc.pos[:, :, n], axis=-1)
        # The step at whose end the robot is first inside the nest.
        inside = r < nest
        arrival = int(np.argmax(inside[:, 0]))
        assert arrival > 0 and (inside[arrival] & ~inside[arrival - 1]).all()
        # Returning, it crossed the zone where a searching robot heading in would be bounced.
        zone = r[1:arrival] < sc.reach("nest")
        assert zone.any(axis=0).all()
        assert_heads_home(sc, n, range(2, arrival + 1))
        assert (sc.phase[arrival, :, n] == RESTING).all() and (sc.phase[arrival - 1, :, n] == RETURNING).all()
        assert sorted(b for b, rob, _ in sc.events("arrive", step=arrival) if rob == n) == list(range(len(SEEDS)))
    assert all(rec.delivered == (1, 0) for rec in sc.records)
    assert all(((rec.objects["kind"] == trial.PLACED) & (rec.objects["step"] > 0)).sum() == 1 for rec in sc.records)


@pytest.mark.parametrize("shape", ["square", "circle"])
def test_returning_robots_near_the_wall_head_home(compose, monkeypatch, shape):
    """Sec. II-B-5: the wall cannot be met heading home. A robot at the wall heading into it that
    picks up an object there (robot 0) and one at the wall whose search times out (robot 1) turn
    to the origin, away from the wall, and stay inside the arena.

    Catches: the wall rule (a random bounce) applied to returning robots, and a robot pushed
    out through the wall.
    """
    if shape == "square":
        p, obj, q = (1.46, -0.3), (1.46, -0.35), (-1.46, 1.46)
    else:
        p, q = 1.66 * unit((np.cos(0.7), np.sin(0.7))), 1.66 * unit((np.cos(3.5), np.sin(3.5)))
        obj = p + 0.05 * unit((-np.sin(0.7), np.cos(0.7)))
    sc = play(compose, monkeypatch, [(p, p), (q, -np.asarray(q))], [(tuple(obj), 1)], f"arena={shape}",
              steps=10, search=1, capability=[(1.0, 1.0), (0.0, 0.0)])
    assert (sc.carrying[1, :, 0] == 1).all()
    assert_heads_home(sc, 0, range(2, sc.model.n_steps + 1))
    assert_heads_home(sc, 1, range(2, sc.model.n_steps + 1))
    np.testing.assert_allclose(sc.heading[1, :, 0], -unit(np.broadcast_to(p, (len(SEEDS), 2))), atol=1e-12)
    half, radius = (1.5 if shape == "square" else 1.7), sc.model.cfg.robot.radius
    dist = np.abs(sc.pos).max(axis=-1) if shape == "square" else np.linalg.norm(sc.pos, axis=-1)
    assert (dist <= half - radius + EPS).all()
    assert (np.diff(dist[1:], axis=0) < 0).all()
