"""What does the arena look like? A snapshot of one stored run (paper Sec. III-B, Figure 1).

Robots come from the ``trajectories`` samples, objects from the ``objects`` log: an object is
on the floor from its latest ``placed`` row up to its next ``picked`` row, so the floor can be
drawn at any sampled time. The snapshot is taken in the first run (lowest seed) at the first
sampled time with the most robots carrying an object, so every colour of the paper shows.
The summary checks the conservation the paper states (Sec. III-A): objects on the floor plus
objects carried equal the number of each type.
"""
from __future__ import annotations

import matplotlib.patches as mpatches
import pandas as pd

from ..base import plotting
from ..base.load import Experiment


def floor_at(objects: pd.DataFrame, step: int) -> pd.DataFrame:
    """Objects on the floor after ``step``: one row per object (object, object_type, x, y).

    Args:
        objects: the object log of one run, rows in log order.
    """
    upto = objects[objects["step"] <= step]
    last = upto.groupby("object", sort=False).tail(1).sort_values("object", kind="stable")
    return last[last["kind"] == "placed"][["object", "object_type", "x", "y"]].reset_index(drop=True)


def snapshot_step(traj: pd.DataFrame) -> int:
    """The first sampled step with the most robots carrying an object (one run's samples)."""
    carrying = (traj["carrying"] > 0).groupby(traj["step"]).sum()
    return int(carrying.idxmax())


def summarise(exp: Experiment) -> dict:
    """Which run and time the snapshot shows, and what is on the floor then."""
    seed = exp.seeds[0]
    rid = exp.runs["run_id"].iloc[0]
    traj = exp.trajectories[exp.trajectories["run_id"] == rid]
    step = snapshot_step(traj)
    robots = traj[traj["step"] == step]
    floor = floor_at(exp.objects[exp.objects["run_id"] == rid], step)
    totals = [int(n) for n in exp.config["swarm"]["objects"]]
    carrying = [int((robots["carrying"] == k).sum()) for k in (1, 2)]
    on_floor = [int((floor["object_type"] == k).sum()) for k in (1, 2)]
    return {
        "experiment": exp.name, "seed": int(seed), "run_id": rid, "step": step,
        "t": float(robots["t"].iloc[0]),
        "robots_carrying": carrying, "robots_empty": int((robots["carrying"] == 0).sum()),
        "objects_on_floor": on_floor, "objects_total": totals,
        "objects_conserved": all(f + c == t for f, c, t in zip(on_floor, carrying, totals)),
    }


def plot(exp: Experiment, summary: dict, caption: str):
    """Arena, nest, objects (green type 1, red type 2) and robots (purple, orange, blue)."""
    rid = summary["run_id"]
    traj = exp.trajectories
    robots = traj[(traj["run_id"] == rid) & (traj["step"] == summary["step"])]
    floor = floor_at(exp.objects[exp.objects["run_id"] == rid], summary["step"])
    ar, sw, rb = exp.config["arena"], exp.config["swarm"], exp.config["robot"]
    fig, ax = plotting.figure(size=(6.5, 6.5))
    ax.grid(False)
    plotting.arena(ax, ar)
    for _, o in floor.iterrows():
        ax.add_patch(mpatches.Circle((o["x"], o["y"]), sw["object_radius"], color=plotting.OBJECT_COLOURS[int(o["object_type"])]))
    for _, r in robots.iterrows():
        ax.add_patch(mpatches.Circle((r["x"], r["y"]), rb["radius"], color=plotting.ROBOT_COLOURS[int(r["carrying"])],
                                     ec="k", lw=0.4))
    handles = [
        mpatches.Patch(color=plotting.NEST_COLOUR, label="nest"),
        mpatches.Patch(color=plotting.OBJECT_COLOURS[1], label=f"type-1 object ({summary['objects_on_floor'][0]})"),
        mpatches.Patch(color=plotting.OBJECT_COLOURS[2], label=f"type-2 object ({summary['objects_on_floor'][1]})"),
        mpatches.Patch(color=plotting.ROBOT_COLOURS[0], label=f"robot, empty ({summary['robots_empty']})"),
        mpatches.Patch(color=plotting.ROBOT_COLOURS[1], label=f"robot carrying type 1 ({summary['robots_carrying'][0]})"),
        mpatches.Patch(color=plotting.ROBOT_COLOURS[2], label=f"robot carrying type 2 ({summary['robots_carrying'][1]})"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{caption}\n{exp.name}, seed {summary['seed']}, t = {summary['t']:g} s", fontsize=11)
    return fig
