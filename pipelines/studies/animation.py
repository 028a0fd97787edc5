"""What does a run look like as it unfolds? One stored run as an animated GIF (or MP4).

    python -m pipelines.animate --store outputs/store --experiment set2 --seed 0 \
        --out outputs/animation/set2_seed0.gif [--every 2] [--still outputs/animation/t120.png --at 120]

Colours are the paper's Figure 1 (Sec. III-B): type-1 objects green, type-2 red; robots purple
when empty, orange carrying type 1, blue carrying type 2; the nest grey. Each frame shows the
simulated time, the number of foragers and the deliveries so far.

Everything comes from the store (no simulator import): robots from the ``trajectories``
samples, the floor from the ``objects`` log (an object is on the floor from its latest
``placed`` row up to its next ``picked`` row), deliveries from the ``arrive`` events.

Forager at time t: a robot whose P1 *at time t* is strictly above the midpoint of the minimum and
maximum P1 over the run's robots *at time t*: the paper's rule (Sec. V-A), which it applies to
final values, applied to the current state (``analyses.classify.foragers``, as ``analyses.dynamics`` applies it). At t = 0
every robot has the same P1, so there are no foragers; at the end the count is the paper's.

Frames are the trajectory samples every ``--every`` seconds (a multiple of ``record.every``).
The output format follows the suffix of ``--out``: ``.gif`` (Pillow, always available) or
``.mp4`` (needs ffmpeg on PATH; without it the command fails, it does not write a GIF instead).
"""
from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import matplotlib

matplotlib.use("Agg")

import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from forage import store  # noqa: E402

from ..analyses import classify  # noqa: E402
from ..base import cli, files, plotting  # noqa: E402
from ..base.events import delivering  # noqa: E402
from ..base.load import MissingData, complete_run_ids  # noqa: E402
from ..base.plotting import NEST_COLOUR, OBJECT_COLOURS, ROBOT_COLOURS  # noqa: E402

log = logging.getLogger(__name__)
DPI = 80


@dataclass(frozen=True)
class Run:
    """One stored run: its resolved config and the rows the animation needs."""

    experiment: str
    seed: int
    run_id: str
    config: dict
    trajectories: pd.DataFrame   # one row per (sample, robot)
    objects: pd.DataFrame        # object log, in log order
    events: pd.DataFrame         # arrive events only


@dataclass(frozen=True)
class Frames:
    """Arrays of F frames, N robots, M objects. Units: metres, seconds."""

    t: np.ndarray             # (F,) simulated time
    robot_xy: np.ndarray      # (F, N, 2)
    carrying: np.ndarray      # (F, N) 0 empty, 1 type 1, 2 type 2
    object_xy: np.ndarray     # (F, M, 2) latest placed position
    on_floor: np.ndarray      # (F, M) bool
    object_type: np.ndarray   # (M,) 1 or 2
    foragers: np.ndarray      # (F,) robots above the current P1 midpoint
    delivered: np.ndarray     # (F, 2) cumulative deliveries of type 1, type 2


def load(root, experiment: str, seed: int, run_id: Optional[str] = None) -> Run:
    """Read one complete run of ``experiment`` with ``seed`` from the store.

    Args:
        run_id: needed only when several runs of the experiment share the seed (a sweep over
            other parameters, e.g. the sensitivity experiment).

    Raises:
        MissingData: no such run, several candidates, or an incomplete run.
    """
    runs = store.read(root, "runs", filters=[("experiment", "==", experiment), ("seed", "==", int(seed))])
    if run_id is not None:
        runs = runs[runs["run_id"] == run_id]
    if runs.empty:
        raise MissingData(f"store {root} has no run of experiment '{experiment}' with seed {seed}"
                          + (f" and run_id {run_id}" if run_id else "")
                          + f"; make it with: python -m forage +experiment={experiment} seed={seed} store.root={root}")
    if len(runs) > 1:
        raise MissingData(f"experiment '{experiment}' has {len(runs)} runs with seed {seed} (a sweep over other "
                          f"parameters): choose one with --run-id, one of {', '.join(sorted(runs['run_id']))}")
    row = runs.iloc[0]
    rid = str(row["run_id"])
    complete_run_ids(root, experiment, run_ids=[rid])
    only = [("experiment", "==", experiment), ("run_id", "==", rid)]
    traj = store.read(root, "trajectories", filters=only, columns=["step", "t", "robot", "x", "y", "carrying", "p1"])
    objects = store.read(root, "objects", filters=only, columns=["step", "object", "object_type", "x", "y", "kind"])
    events = store.read(root, "events", filters=only + [("kind", "==", "arrive")], columns=["step", "t", "kind", "object_type"])
    return Run(experiment, int(seed), rid, json.loads(row["config"]), traj, objects, events)


def summarise(run: Run, every: float) -> Frames:
    """The frames: one every ``every`` seconds of simulated time, from t = 0 to the end.

    Raises:
        ValueError: ``every`` is not a positive multiple of the run's ``record.every``.
    """
    rec = float(run.config["record"]["every"])
    k = every / rec
    if every <= 0 or abs(k - round(k)) > 1e-9:
        raise ValueError(f"--every {every} must be a positive multiple of the run's record.every ({rec} s)")
    tr = run.trajectories.sort_values(["step", "robot"], kind="stable")
    steps = np.sort(tr["step"].unique())
    steps = steps[:: int(round(k))]
    N = int(run.config["swarm"]["robots"])
    tr = tr[tr["step"].isin(steps)]
    F = len(steps)

    def grid(col: str) -> np.ndarray:
        return tr[col].to_numpy().reshape(F, N)

    # Sec. V-A's rule on the current P1 (strictly above the midpoint of the run's min and max).
    foragers = classify.foragers(tr, "p1", "step").groupby(tr["step"], sort=False).sum().to_numpy()

    ob = run.objects.reset_index(drop=True)
    ob = ob.assign(_row=np.arange(len(ob))).sort_values(["step", "_row"], kind="stable")
    M = int(ob["object"].max()) + 1
    object_xy = np.full((F, M, 2), np.nan)
    on_floor = np.zeros((F, M), bool)
    object_type = np.zeros(M, np.int64)
    for j, rows in ob.groupby("object", sort=True):
        # The object's state after each frame step: its latest log row at or before that step.
        i = np.searchsorted(rows["step"].to_numpy(), steps, side="right") - 1
        seen = i >= 0
        idx = np.maximum(i, 0)
        object_xy[:, j] = np.where(seen[:, None], rows[["x", "y"]].to_numpy()[idx], np.nan)
        on_floor[:, j] = seen & (rows["kind"].to_numpy()[idx] == "placed")
        object_type[j] = int(rows["object_type"].iloc[0])

    ev = run.events[delivering(run.events)]
    delivered = np.stack([np.searchsorted(np.sort(ev.loc[ev["object_type"] == k, "step"].to_numpy()), steps, side="right")
                          for k in (1, 2)], axis=1)
    return Frames(t=tr["t"].to_numpy()[::N], robot_xy=np.stack([grid("x"), grid("y")], axis=-1),
                  carrying=grid("carrying").astype(np.int64), object_xy=object_xy, on_floor=on_floor,
                  object_type=object_type, foragers=foragers, delivered=delivered)


def _arena(ax, config: dict) -> None:
    plotting.arena(ax, config["arena"])
    ax.set_xticks([])
    ax.set_yticks([])


def plot(frames: Frames, run: Run):
    """A figure and an ``update(i)`` that draws frame ``i`` into it (for FuncAnimation).

    Returns:
        (fig, update, n_frames).
    """
    cfg = run.config
    N = frames.robot_xy.shape[1]
    fig, ax = plt.subplots(figsize=(6.0, 6.6), dpi=DPI)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.12, top=0.92)
    _arena(ax, cfg)
    r_obj, r_rob = cfg["swarm"]["object_radius"], cfg["robot"]["radius"]
    obj_colours = np.array([to_rgba(OBJECT_COLOURS[int(k)]) for k in frames.object_type])
    rob_colours = {k: np.array(to_rgba(c)) for k, c in ROBOT_COLOURS.items()}
    M = len(frames.object_type)
    objects = EllipseCollection(np.full(M, 2 * r_obj), np.full(M, 2 * r_obj), np.zeros(M), units="xy",
                                offsets=np.zeros((M, 2)), offset_transform=ax.transData, linewidths=0)
    robots = EllipseCollection(np.full(N, 2 * r_rob), np.full(N, 2 * r_rob), np.zeros(N), units="xy",
                               offsets=np.zeros((N, 2)), offset_transform=ax.transData, edgecolors="k", linewidths=0.5)
    ax.add_collection(objects)
    ax.add_collection(robots)
    title = ax.set_title("", fontsize=11)
    ax.legend(handles=[
        mpatches.Patch(color=NEST_COLOUR, label="nest"),
        mpatches.Patch(color=OBJECT_COLOURS[1], label="type-1 object"),
        mpatches.Patch(color=OBJECT_COLOURS[2], label="type-2 object"),
        mpatches.Patch(color=ROBOT_COLOURS[0], label="robot, empty"),
        mpatches.Patch(color=ROBOT_COLOURS[1], label="carrying type 1"),
        mpatches.Patch(color=ROBOT_COLOURS[2], label="carrying type 2"),
    ], loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=3, fontsize=8, frameon=False)

    def update(i: int):
        xy = np.where(frames.on_floor[i][:, None], frames.object_xy[i], 0.0)
        objects.set_offsets(xy)
        fc = obj_colours.copy()
        fc[~frames.on_floor[i], 3] = 0.0  # carried objects are drawn by their carrier's colour
        objects.set_facecolors(fc)
        robots.set_offsets(frames.robot_xy[i])
        robots.set_facecolors(np.stack([rob_colours[int(c)] for c in frames.carrying[i]]))
        d1, d2 = frames.delivered[i]
        title.set_text(f"{run.experiment}, seed {run.seed}    t = {frames.t[i]:5.0f} s    "
                       f"foragers: {frames.foragers[i]}/{N}\ndelivered: {d1} type 1, {d2} type 2")
        return objects, robots, title

    return fig, update, len(frames.t)


def frame_index(frames: Frames, at: float) -> int:
    """The frame nearest to simulated time ``at``."""
    return int(np.argmin(np.abs(frames.t - at)))


def still(frames: Frames, run: Run, at: float, out) -> Path:
    """Save the frame nearest to time ``at`` as a PNG."""
    fig, update, _ = plot(frames, run)
    update(frame_index(frames, at))
    return plotting.save(fig, out, dpi=DPI, tight=False)


def render(frames: Frames, run: Run, out, fps: int = 10) -> Path:
    """Write the animation to ``out`` (.gif with Pillow, .mp4 with ffmpeg).

    Raises:
        ValueError: an unknown suffix, or .mp4 without ffmpeg on PATH.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise ValueError(f"{out}: MP4 needs ffmpeg on PATH, and none was found; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"{out}: unknown animation format {suffix!r}; use .gif or .mp4")
    fig, update, n = plot(frames, run)
    anim = animation.FuncAnimation(fig, update, frames=n, blit=False)
    with files.atomic(out) as tmp:
        anim.save(tmp, writer=writer, dpi=DPI)
    plt.close(fig)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.animate", description="Render a stored run as an animation.")
    cli.add_store(ap, required=True)
    ap.add_argument("--experiment", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run-id", default=None, help="needed when several runs share the seed (a parameter sweep)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output .gif or .mp4 (default outputs/animation/<experiment>_seed<seed>.gif)")
    ap.add_argument("--every", type=float, default=2.0, help="simulated seconds between frames (default 2)")
    ap.add_argument("--fps", type=int, default=10)
    ap.add_argument("--still", type=Path, default=None, help="also save one frame as this PNG")
    ap.add_argument("--at", type=float, default=None, help="time of the --still frame (default: the middle)")
    args = ap.parse_args(argv)
    cli.setup_logging()
    return cli.guarded("pipelines.animate", lambda: draw(args), (MissingData, ValueError))


def draw(args) -> int:
    """The animation (and still) of ``main``'s arguments."""
    out = args.out or Path("outputs/animation") / f"{args.experiment}_seed{args.seed}.gif"
    run = load(args.store, args.experiment, args.seed, args.run_id)
    frames = summarise(run, args.every)
    path = render(frames, run, out, args.fps)
    log.info("animation: %s (%d frames, t = 0..%g s)", path, len(frames.t), frames.t[-1])
    if args.still is not None:
        at = args.at if args.at is not None else frames.t[-1] / 2
        log.info("frame at t = %g s: %s", at, still(frames, run, at, args.still))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
