"""Hydra launchers beyond forage's own (docs/launchers.md): same sweep, same store; and the
progress output of long work (forage/progress.py).

A sweep of 4 seeds run through forage's default launcher (one batch of 4 trials,
conftest.cli_reference, shared with the worker and fault tests) is the reference; Hydra's basic
launcher (the suite's one basic-launcher check), joblib (worker processes) and submitit_local (separate
interpreters fed by pickles, as on SLURM) run the same jobs one trial per job and must write
the same values in every table. Columns that record when, how fast and by which command a run
was made are ignored; everything else, including every event and trajectory sample, must match.
"""
from __future__ import annotations

import io
import logging
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from forage import progress, store
from conftest import CLI_SMALL, CLI_SWEEP

SWEEP = (*CLI_SMALL, *CLI_SWEEP)
# When, how fast and by what a run was made: differs between any two executions.
VOLATILE = {"created_at", "wall_s", "command", "git_revision", "git_dirty", "versions", "forage_version"} | set(store.STORAGE_COLUMNS)


def sweep_store(forage_cli, cwd: Path, launcher: str) -> Path:
    root = cwd / f"store-{launcher}"
    forage_cli(*SWEEP, f"store.root={root}", f"hydra/launcher={launcher}", cwd=cwd)
    return root


def table_values(root: Path, table: str) -> pd.DataFrame:
    """A table without volatile columns, rows in a canonical order."""
    df = store.read(root, table)
    df = df.drop(columns=[c for c in df.columns if c in VOLATILE])
    return df.sort_values(list(df.columns), kind="stable").reset_index(drop=True)


@pytest.fixture(scope="module")
def reference(cli_reference) -> Path:
    """The sweep through forage's default launcher (batched): conftest.cli_reference."""
    return cli_reference


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "joblib", "submitit_local"])
def test_launcher_writes_the_same_store_as_forage_launcher(forage_cli, tmp_path, reference, launcher):
    root = sweep_store(forage_cli, tmp_path, launcher)
    for t in store.TABLES:
        pd.testing.assert_frame_equal(table_values(root, t), table_values(reference, t), check_exact=True,
                                      obj=f"{launcher}: table {t}")
    assert store.verify(root)["complete"] == store.verify(reference)["complete"]


def test_slurm_launcher_config_overlays_submitit_slurm(repo):
    """conf/hydra/launcher/slurm.yaml is found, extends submitit_slurm and its values win."""
    from hydra import compose, initialize_config_module

    ours = yaml.safe_load((repo / "conf" / "hydra" / "launcher" / "slurm.yaml").read_text())
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        cfg = compose("config", overrides=["hydra/launcher=slurm"], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    settings = {k: v for k, v in ours.items() if k not in ("defaults", "submitit_folder")}
    assert settings, "slurm.yaml sets nothing: the overlay check is vacuous"
    for key, value in settings.items():
        assert launcher[key] == value, f"hydra.launcher.{key}: {launcher[key]!r}, slurm.yaml says {value!r}"


# ---------------------------------------------------------------------------------------------
# Progress (forage/progress.py): a bar on a terminal, silence elsewhere, one summary line.


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def drive(stream) -> None:
    """A sweep of 3 runs: one batch of 2 trials of 500 steps, then one skipped run."""
    with progress.sweep(total=3, stream=stream) as bar:
        with bar.trial(500, n_trials=2) as tick:
            for step in range(50, 501, 50):
                tick(step)
        bar.advance(2)
        bar.advance(1)


def test_progress_is_silent_when_stderr_is_not_a_terminal(monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    out = io.StringIO()
    drive(out)
    with progress.trial(100, stream=out) as tick:
        tick(100)
    assert out.getvalue() == ""
    assert not progress.Sweep(1, stream=out).draw


def test_progress_draws_bars_on_a_terminal(monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    term = Terminal()
    drive(term)
    text = term.getvalue()
    assert "forage sweep" in text and "3/3" in text and "100%" in text
    # The trial bar is drawn below the sweep bar and cleared when its batch ends (leave=False).
    assert "2 trials" in text and "/500" in text


def test_progress_environment_switch_overrides_the_terminal(monkeypatch):
    monkeypatch.setenv(progress.ENV, "0")
    term = Terminal()
    drive(term)
    assert term.getvalue() == ""
    monkeypatch.setenv(progress.ENV, "1")
    out = io.StringIO()
    drive(out)
    assert progress.Sweep(1, stream=out).draw and "3/3" in out.getvalue()


def test_a_sweep_that_is_off_never_draws_not_even_on_a_terminal(monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    term = Terminal()
    with progress.sweep(total=2, stream=term, enable=False) as bar:
        with bar.trial(10) as tick:
            tick(10)
        bar.advance(2)
    assert term.getvalue() == "" and bar.done == 2
    assert not progress.Sweep.off().draw


def test_trial_ticks_are_absolute_and_monotone(monkeypatch):
    monkeypatch.setenv(progress.ENV, "1")
    out = io.StringIO()
    with progress.trial(100, stream=out, leave=True) as tick:
        for s in (10, 30, 30, 20, 100):  # a repeated or smaller count adds nothing
            tick(s)
    assert "100/100" in out.getvalue() and "130" not in out.getvalue()


def test_summary_line_names_counts_time_and_store():
    line = progress.summary(18, 2, 1, ["/data/store"], wall_s=12.34)
    assert line == "forage: 18 runs done, 2 skipped (already complete), 1 failed; store: /data/store; 12.3 s"
    assert "\n" not in line
    assert progress.summary(1, 0, 0, ["a", "b"]).startswith("forage: 1 run done,")


def test_log_records_during_a_drawn_sweep_go_above_the_bar(monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    handler = logging.StreamHandler(sys.stderr)  # a console handler, as Hydra installs one
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with progress.sweep(total=1) as bar:
            assert handler not in root.handlers, "the console handler was not redirected through tqdm"
            logging.getLogger("forage.runs").warning("run abc written")
            bar.advance(1)
        assert handler in root.handlers, "the console handler was not restored"
    finally:
        root.removeHandler(handler)
    text = term.getvalue()
    assert "run abc written\n" in text and "1/1" in text
