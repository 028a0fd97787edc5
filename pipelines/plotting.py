"""Shared figure style and saving. Matplotlib runs headless (Agg); seaborn sets the theme.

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

OBJECT_COLOURS = {1: "tab:green", 2: "tab:red"}
ROBOT_COLOURS = {0: "tab:purple", 1: "tab:orange", 2: "tab:blue"}
CLASS_COLOURS = {"loafer": "gold", "type1": "tab:green", "type2": "tab:purple"}
START, END = "tab:gray", "tab:blue"
DPI = 120


def figure(nrows: int = 1, ncols: int = 1, size=(6.4, 4.0), **kw):
    """A new figure in the house theme: (fig, axes)."""
    sns.set_theme(context="notebook", style="whitegrid")
    return plt.subplots(nrows, ncols, figsize=size, **kw)


def save(fig, path) -> Path:
    """Write ``fig`` as PNG to ``path`` (parents created) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def fmt(x, digits: int = 3) -> str:
    """A number for a caption: 3 significant digits, 'n/a' for missing."""
    if x is None or (isinstance(x, float) and x != x):
        return "n/a"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}g}"
