"""docs/extending.md as a user follows it: the rule saved from its code block, both commands run
as written (with a temporary store), and every stored P1 value replayed with the user's rule."""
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


@pytest.fixture(scope="module")
def guide(repo):
    return (repo / "docs" / "extending.md").read_text()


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


def test_a_rule_that_cannot_be_imported_is_refused(tmp_path, forage_cli):
    res = forage_cli("+experiment=set1", "algorithm.leave.rule=my_rules:nope", f"store.root={tmp_path / 's'}",
                     cwd=tmp_path, check=False)
    assert res.returncode == 2
    assert "algorithm.leave.rule" in res.stderr and "my_rules:nope" in res.stderr
    assert not (tmp_path / "s").exists()
