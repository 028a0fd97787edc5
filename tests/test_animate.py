"""The animation of a stored run (pipelines/studies/animation.py): frames rebuilt from the store, drawn in
the paper's Figure 1 colours, written as a GIF with one image per frame."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib import animation as mpl_animation
from matplotlib.colors import to_rgb
from PIL import Image

from forage import runs as forage_runs
from forage import store
from pipelines.analyses import classify
from pipelines.base.plotting import OBJECT_COLOURS, ROBOT_COLOURS
from pipelines.studies import animation

DURATION = 60


@pytest.fixture(scope="module")
def root(compose, tmp_path_factory):
    root = tmp_path_factory.mktemp("animate-store")
    cfg = compose("+experiment=set2", f"timing.duration={DURATION}", "timing.search_time=10", "seed=3", f"store.root={root}")
    assert forage_runs.execute([cfg])[0].status == "done"
    return root


@pytest.fixture(scope="module")
def run(root):
    return animation.load(root, "set2", 3)


@pytest.fixture(scope="module")
def frames(run):
    return animation.summarise(run, every=2.0)


def test_frames_are_the_samples_every_two_seconds(run, frames):
    np.testing.assert_array_equal(frames.t, np.arange(0, DURATION + 1, 2.0))
    tr = run.trajectories
    at = tr[tr["t"] == 20.0].sort_values("robot")
    i = animation.frame_index(frames, 20.0)
    np.testing.assert_array_equal(frames.robot_xy[i], at[["x", "y"]].to_numpy())
    np.testing.assert_array_equal(frames.carrying[i], at["carrying"].to_numpy())


def test_floor_plus_carried_objects_are_conserved_in_every_frame(run, frames):
    totals = run.config["swarm"]["objects"]
    for k in (1, 2):
        floor = (frames.on_floor & (frames.object_type == k)).sum(axis=1)
        carried = (frames.carrying == k).sum(axis=1)
        np.testing.assert_array_equal(floor + carried, totals[k - 1])
    assert (frames.carrying > 0).any(), "no robot ever carries: the conservation check is vacuous"
    assert np.isfinite(frames.object_xy[frames.on_floor]).all()


def test_last_frame_counts_agree_with_the_stored_totals(root, run, frames):
    runs = store.read(root, "runs")
    np.testing.assert_array_equal(frames.delivered[-1], runs[["delivered_1", "delivered_2"]].to_numpy()[0])
    robots = store.read(root, "robots")
    assert frames.foragers[-1] == classify.foragers(robots).sum()  # Sec. V-A's rule on the final P1
    assert frames.foragers[0] == 0  # every robot starts at p_initial


def test_still_frame_shows_the_papers_colours(run, frames, tmp_path):
    i = int(np.argmax((frames.carrying > 0).sum(axis=1)))
    png = animation.still(frames, run, frames.t[i], tmp_path / "frame.png")
    px = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3).astype(int)

    def present(colour) -> bool:
        rgb = np.array(to_rgb(colour)) * 255
        return bool((np.abs(px - rgb).max(axis=1) <= 3).sum() > 20)

    carried = set(frames.carrying[i][frames.carrying[i] > 0].tolist())
    for colour in [OBJECT_COLOURS[1], OBJECT_COLOURS[2], ROBOT_COLOURS[0]] + [ROBOT_COLOURS[k] for k in carried]:
        assert present(colour), f"{colour} not in the frame"


def test_gif_has_one_image_per_frame(run, tmp_path):
    frames = animation.summarise(run, every=10.0)
    out = animation.render(frames, run, tmp_path / "run.gif", fps=5)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == len(frames.t) == DURATION // 10 + 1


def test_bad_requests_fail_with_a_message(root, run, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="multiple of the run's record.every"):
        animation.summarise(run, every=1.5)
    with pytest.raises(ValueError, match="unknown animation format"):
        animation.render(animation.summarise(run, every=30.0), run, tmp_path / "x.avi")
    monkeypatch.setattr(mpl_animation.writers, "is_available", lambda name: False)
    with pytest.raises(ValueError, match="needs ffmpeg"):
        animation.render(animation.summarise(run, every=30.0), run, tmp_path / "x.mp4")
    assert animation.main(["--store", str(root), "--experiment", "set2", "--seed", "99", "--out", str(tmp_path / "y.gif")]) == 2
    assert not (tmp_path / "y.gif").exists()


def test_cli_writes_the_gif_and_a_still(root, tmp_path):
    out = tmp_path / "anim" / "set2.gif"
    assert animation.main(["--store", str(root), "--experiment", "set2", "--seed", "3", "--every", "10",
                         "--out", str(out), "--still", str(tmp_path / "t30.png"), "--at", "30"]) == 0
    with Image.open(out) as im:
        assert im.n_frames == DURATION // 10 + 1
    with Image.open(tmp_path / "t30.png") as im:
        assert im.format == "PNG"
