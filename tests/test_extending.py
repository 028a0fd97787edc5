"""docs/extending.md as a user follows it: the rule saved from its code block, both commands run
as written (with a temporary store), and every stored P1 value replayed with the user's rule; the
leave policy saved from its block, its command run, and every decision replayed from the store."""
from __future__ import annotations

import json
import re
import shlex

import numpy as np
import pytest

from forage import rules, store

pytestmark = pytest.mark.slow


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def _section(text: str, title: str) -> str:
    """The text of the section ``## title`` (up to the next ``## ``)."""
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


@pytest.fixture(scope="module")
def guide(repo):
    return _section((repo / "docs" / "extending.md").read_text(), "A learning rule of your own")


@pytest.fixture(scope="module")
def policy_guide(repo):
    return _section((repo / "docs" / "extending.md").read_text(), "A leave policy of your own")


def _replayed_exactly(root, rule) -> int:
    runs = store.read(root, "runs")
    events = store.read(root, "events").sort_values(["run_id", "seq"])
    checked = 0
    for _, run in runs.iterrows():
        lv = json.loads(run["config"])["algorithm"]["leave"]
        assert lv["rule"] == "my_rules:cautious"
        for _, ev in events[events.run_id == run["run_id"]].groupby("robot"):
            outcome = (ev.kind == "timeout") | ((ev.kind == "arrive") & (ev.object_type > 0))
            ok = (ev.kind[outcome] == "arrive").tolist()
            want = rules.replay(ok, lv["p_initial"], lv["p_min"], lv["p_max"], lv["delta"], rule)
            np.testing.assert_array_equal(ev.p1[outcome].to_numpy(), want)
            checked += len(want)
    return checked


def test_the_worked_example_runs_and_replays(guide, tmp_path, forage_cli, monkeypatch):
    code, = _blocks(guide, "python")
    (tmp_path / "my_rules.py").write_text(code)
    commands = [c.strip() for c in _blocks(guide, "bash")]
    assert len(commands) == 2
    overlay, = _blocks(guide, "yaml")
    (tmp_path / "conf-mine" / "experiment").mkdir(parents=True)
    (tmp_path / "conf-mine" / "experiment" / "cautious.yaml").write_text(overlay)
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_rules
    for i, command in enumerate(commands):
        argv = shlex.split(command)
        assert argv[:3] == ["python", "-m", "forage"]
        root = tmp_path / f"store{i}"
        argv = [a if not a.startswith("store.root=") else f"store.root={root}" for a in argv[3:]]
        forage_cli(*argv, "timing.duration=60", cwd=tmp_path)
        assert len(store.read(root, "runs")) == 4
        assert _replayed_exactly(root, my_rules.cautious) > 20
    # The user's rule is not the VDR: the same outcomes replayed with the VDR give other values.
    runs = store.read(tmp_path / "store0", "runs")
    assert set(runs.experiment) == {"set1"}
    assert set(store.read(tmp_path / "store1", "runs").experiment) == {"cautious"}
    with pytest.raises(AssertionError):
        _replayed_exactly(tmp_path / "store0", rules.vdr)


def test_a_rule_that_cannot_be_imported_is_refused(tmp_path, forage_rejects):
    code, _, err = forage_rejects("+experiment=set1", "algorithm.leave.rule=my_rules:nope", f"store.root={tmp_path / 's'}",
                                  cwd=tmp_path)
    assert code == 2
    assert "algorithm.leave.rule" in err and "my_rules:nope" in err
    assert not (tmp_path / "s").exists()


def _decisions_replayed(root, policy) -> tuple[int, int]:
    """Every decision of every step replayed from the store with ``policy``: the energy, robots
    out and objects delivered at the start of the step (the nest table and the event log), each
    resting robot's threshold (trajectories) and the run's own leave uniforms."""
    from forage import policies, trial
    from forage.config import from_dict
    from forage.model import Model

    runs = store.read(root, "runs")
    checked = left = 0
    for _, run in runs.iterrows():
        cfg = from_dict(json.loads(run["config"]))
        model = Model.from_config(cfg)
        N, T, dt = model.n_robots, model.n_steps, cfg.timing.dt
        assert model.record_every == 1, "the replay needs a sample at every step"
        one = [("run_id", "==", run["run_id"])]
        nest = store.read(root, "nest", filters=one).sort_values("step")
        tr = store.read(root, "trajectories", filters=one).sort_values(["step", "robot"])
        ev = store.read(root, "events", filters=one).sort_values("seq")
        phase = tr.phase.to_numpy().reshape(T + 1, N)
        theta = tr.threshold.to_numpy().reshape(T + 1, N)
        u = trial._Streams([int(run["seed"])], N, T).block_draws(T)[:, trial.U_LEAVE]
        robots = store.read(root, "robots", filters=one).sort_values("robot")
        cap = robots[["capability_1", "capability_2"]].to_numpy()
        counts = {k: np.zeros((T + 1, N), int) for k in ("leave", "timeout", "delivered")}
        for k, step, r, otype in zip(ev.kind, ev.step, ev.robot, ev.object_type):
            if k in ("leave", "timeout"):
                counts[k][step, r] += 1
            elif k == "arrive" and otype > 0:
                counts["delivered"][step, r] += 1
        before = {k: np.cumsum(v, axis=0) for k, v in counts.items()}   # up to the end of step t
        energy, out = nest.energy.to_numpy(), nest.robots_out.to_numpy()
        for t in range(1, T + 1):
            rest = np.flatnonzero(phase[t - 1] == "resting")
            if rest.size == 0:
                continue
            e = np.full(rest.size, energy[t - 1])
            robot = policies.Robot(threshold=theta[t - 1, rest], capability=cap[rest], trips=before["leave"][t - 1, rest],
                                   successes=before["delivered"][t - 1, rest], failures=before["timeout"][t - 1, rest])
            shared = policies.Nest(energy=e, stimulus=np.maximum(0, cfg.nest.energy_initial - e),
                                   robots_out=np.full(rest.size, out[t - 1]),
                                   delivered=np.full(rest.size, before["delivered"][t - 1].sum()),
                                   n_robots=np.full(rest.size, N), time=np.full(rest.size, (t - 1) * dt))
            want = rest[policy(robot, shared, u[t - 1, rest], np.full(rest.size, cfg.algorithm.threshold.steepness))]
            got = np.sort(ev.robot[(ev.kind == "leave") & (ev.step == t)].to_numpy())
            np.testing.assert_array_equal(got, want, err_msg=f"run {run['run_id']} step {t}")
            checked += rest.size
            left += got.size
    return checked, left


def test_the_leave_policy_example_runs_and_replays(policy_guide, tmp_path, forage_cli, monkeypatch):
    code, = _blocks(policy_guide, "python")
    (tmp_path / "my_policies.py").write_text(code)
    command, = [c.strip() for c in _blocks(policy_guide, "bash")]
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_policies
    argv = shlex.split(command)
    assert argv[:3] == ["python", "-m", "forage"]
    root = tmp_path / "store"
    argv = [a if not a.startswith("store.root=") else f"store.root={root}" for a in argv[3:]]
    forage_cli(*argv, "timing.duration=60", "record.every=0.1", cwd=tmp_path)
    runs = store.read(root, "runs")
    assert len(runs) == 4 and set(runs.experiment) == {"set1"} and set(runs.algorithm) == {"threshold"}
    checked, left = _decisions_replayed(root, my_policies.quorum)
    assert left > 10 and checked > 10 * left
    # The quorum is not the plain step response: replayed with it, some decision differs.
    with pytest.raises(AssertionError):
        _decisions_replayed(root, lambda robot, nest, u, n: nest.stimulus > robot.threshold)
