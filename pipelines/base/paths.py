"""Where the outputs go and what must be there: figure names, summary keys, report files.

Under ``out``::

    figures/<name>.png                       one per figure below
    analysis/<experiment>/summary.json       the numbers (every key of REQUIRED_KEYS)
    analysis/<experiment>/tables.md, *.csv   the same numbers as readable tables
    report/index.html, report/index.md       every figure, its caption, its numbers, the verdicts
    regime/cells.parquet, regime.json,       the regime study (pipelines.regime): cells, figures and the
    regime/section.md, regime/*.png          report section "Where the paper's claims hold"
    adaptation/efficiency.parquet, gain.parquet, the adaptation study (pipelines.adaptation): per-run
    adaptation/section.md, adaptation/*.png  efficiency, gains, figures, section "When adaptation pays"

Figures of the paper keep its numbering for ``set1`` and ``set2``; any other experiment gets
the same figures named ``<kind>_<experiment>.png``. The figures beyond the paper are named
``beyond_<kind>_<experiment>.png``.
"""
from __future__ import annotations

from pathlib import Path

ENVIRONMENT = "fig1_environment"
PAPER_NAMES = {
    ("p1", "set1"): "fig2_p1_set1", ("foragers", "set1"): "fig3_foragers_set1",
    ("p1", "set2"): "fig4_p1_set2", ("pobj1", "set2"): "fig5_pobj1_set2", ("pobj2", "set2"): "fig6_pobj2_set2",
    ("foragers", "set2"): "fig7_foragers_set2", ("preference", "set2"): "fig8_preference_set2",
}
BEYOND = ("p1_time", "foragers_time", "deliveries", "streaks")

REQUIRED_KEYS = ("n_runs", "n_robots", "p1_final.bimodality_coefficient", "p1_final.dip_pvalue", "foragers.counts",
                 "foragers.p_hat", "foragers.gof_pvalue", "foragers.dispersion_index", "verdicts")
REQUIRED_KEYS_MODIFIED = ("pobj1_final.dip_pvalue", "pobj2_final.dip_pvalue", "preference.accuracy", "preference.kappa",
                          "preference.confusion")
CLASSES = ("loafer", "type1", "type2")
# The regime study's experiments (``studies.regime``) -> the paper's set each studies; the output
# check requires the convergence of each.
REGIME_EXPERIMENTS = {"regime_set1": "set1", "regime_set2": "set2"}


def figure_name(kind: str, experiment: str) -> str:
    """File stem of a figure: the paper's name where it has one."""
    if kind in BEYOND:
        return f"beyond_{kind}_{experiment}"
    return PAPER_NAMES.get((kind, experiment), f"{kind}_{experiment}")


def figure_kinds(modified: bool) -> list[str]:
    """The per-experiment figures of an algorithm, in report order."""
    paper = ["p1", "pobj1", "pobj2", "foragers", "preference"] if modified else ["p1", "foragers"]
    return paper + list(BEYOND)


def figures_dir(out) -> Path:
    return Path(out) / "figures"


def figure_path(out, stem: str) -> Path:
    return figures_dir(out) / f"{stem}.png"


def analysis_dir(out, experiment: str) -> Path:
    return Path(out) / "analysis" / experiment


def summary_path(out, experiment: str) -> Path:
    return analysis_dir(out, experiment) / "summary.json"


def regime_dir(out) -> Path:
    return Path(out) / "regime"


def adaptation_dir(out) -> Path:
    return Path(out) / "adaptation"


def changing_dir(out) -> Path:
    return Path(out) / "changing"


def report_dir(out) -> Path:
    return Path(out) / "report"


def required_keys(modified: bool) -> tuple[str, ...]:
    return REQUIRED_KEYS + (REQUIRED_KEYS_MODIFIED if modified else ())


def environment_source(experiments: list[str]) -> str:
    """The experiment Figure 1 is drawn from: set2 (both object types matter) if present, else the first."""
    return "set2" if "set2" in experiments else experiments[0]
