"""Shared figure style and saving (every figure through ``save``). Matplotlib runs headless (Agg); seaborn sets the theme.

Colours follow the paper (Sec. III-B, Sec. V-B): type-1 objects green, type-2 red; robots
purple when empty, orange carrying type 1, blue carrying type 2; Figure 8 marks loafers yellow,
type-1 preference green, type-2 preference purple, with red region lines.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import seaborn as sns  # noqa: E402

from . import files  # noqa: E402

OBJECT_COLOURS = {1: "tab:green", 2: "tab:red"}
ROBOT_COLOURS = {0: "tab:purple", 1: "tab:orange", 2: "tab:blue"}
CLASS_COLOURS = {"loafer": "gold", "type1": "tab:green", "type2": "tab:purple"}
START, END = "tab:gray", "tab:blue"
NEST_COLOUR = "lightgrey"
DPI = 120


def arena(ax, arena_config: dict) -> float:
    """Draw the arena's wall and the nest (Figure 1) on ``ax``, square axes with a small margin;
    returns the half-width of the arena."""
    import matplotlib.patches as mpatches

    if arena_config["shape"] == "square":
        h = arena_config["side"] / 2
        ax.add_patch(mpatches.Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=1.5, color="k"))
    else:
        h = arena_config["radius"]
        ax.add_patch(mpatches.Circle((0, 0), h, fill=False, lw=1.5, color="k"))
    ax.add_patch(mpatches.Circle((0, 0), arena_config["nest_radius"], color=NEST_COLOUR, alpha=0.6, lw=0))
    ax.set_xlim(-h * 1.03, h * 1.03)
    ax.set_ylim(-h * 1.03, h * 1.03)
    ax.set_aspect("equal")
    return h


def figure(nrows: int = 1, ncols: int = 1, size=(6.4, 4.0), **kw):
    """A new figure in the house theme: (fig, axes)."""
    sns.set_theme(context="notebook", style="whitegrid")
    return plt.subplots(nrows, ncols, figsize=size, **kw)


def save(fig, path, dpi: int = DPI, tight: bool = True) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (parents created) and close it: the one way
    the pipelines save a figure. ``tight``: crop to the drawn area (``bbox_inches="tight"``)."""
    with files.atomic(path) as tmp:
        fig.savefig(tmp, dpi=dpi, **({"bbox_inches": "tight"} if tight else {}))
    plt.close(fig)
    return Path(path)
