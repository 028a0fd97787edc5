"""Verify that an output folder holds every figure, every required summary key and the report.

``problems(out, experiments)`` lists what is missing or malformed (empty list: all there).
It checks presence and form only, never whether a claim of the paper holds.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..base import paths, text
from ..base.nested import get as lookup
from .figures import VERDICTS_FIGURE

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Keys of the sturdier statistics (issue 11), beside paths.REQUIRED_KEYS; {q} per learned probability.
STURDY_KEYS = ("{q}_final.span", "{q}_final.span_ok", "{q}_final.bound_fraction_ci.at_min", "{q}_final.bound_fraction_ci.at_max",
               "{q}_final.independent_null.dip_empirical_pvalue", "{q}_final.independent_null.bc_empirical_pvalue",
               "{q}_final.independent_null.exceeds_independent")
STURDY_KEYS_ALWAYS = ("foragers.fixed_threshold.counts", "foragers.fixed_threshold.gof_pvalue", "multiplicity.family",
                      "foragers.equivalence.pvalue_equivalence", "foragers.equivalence.pvalue_difference",
                      "foragers.equivalence.low", "foragers.equivalence.high", "foragers.equivalence.smallest_margin",
                      "foragers.equivalence.decision")
STURDY_KEYS_MODIFIED = ("preference.kappa_ci",)
VERDICT_KEYS = ("test", "pvalue", "holm_pvalue", "holm_verdict", "power")


def sturdy_keys(modified: bool) -> tuple[str, ...]:
    """The dotted keys of the sturdier statistics an experiment's summary must hold."""
    qs = ("p1", "pobj1", "pobj2") if modified else ("p1",)
    return (tuple(k.format(q=q) for q in qs for k in STURDY_KEYS) + STURDY_KEYS_ALWAYS
            + (STURDY_KEYS_MODIFIED if modified else ()))


def _png_problem(path: Path):
    if not path.is_file():
        return f"missing figure {path}"
    with open(path, "rb") as fh:
        if fh.read(8) != PNG_SIGNATURE:
            return f"not a PNG file: {path}"
    return None


def summary_problems(s: dict, experiment: str) -> list[str]:
    out = []
    modified = s.get("algorithm") == "modified"
    for key in paths.required_keys(modified) + sturdy_keys(modified):
        try:
            lookup(s, key)
        except KeyError:
            out.append(f"{experiment}: summary.json lacks {key}")
    for v in s.get("verdicts", []) if isinstance(s.get("verdicts"), list) else []:
        for key in VERDICT_KEYS:
            if key not in v:
                out.append(f"{experiment}: verdict {v.get('id')} lacks {key}")
    try:
        counts, n_runs = lookup(s, "foragers.counts"), lookup(s, "n_runs")
        if len(counts) != n_runs:
            out.append(f"{experiment}: foragers.counts has {len(counts)} values for {n_runs} runs")
    except KeyError:
        pass
    if modified:
        try:
            conf = lookup(s, "preference.confusion")
            for e in paths.CLASSES:
                for o in paths.CLASSES:
                    if not isinstance(conf.get(e, {}).get(o), int):
                        out.append(f"{experiment}: preference.confusion lacks the count {e} -> {o}")
        except KeyError:
            pass
    return out


REGIME_FILES = ("cells.parquet", "regime.json", "section.md")


def regime_problems(out) -> list[str]:
    """What the regime study (at least its default cell: the convergence) must have left in ``out``."""
    d = paths.regime_dir(out)
    found = [f"missing regime output {d / f}" for f in REGIME_FILES if not (d / f).is_file()]
    if (d / "regime.json").is_file():
        s = json.loads((d / "regime.json").read_text())
        for e in paths.REGIME_EXPERIMENTS:
            factors = sorted(c["factor"] for c in s.get("convergence", []) if c.get("experiment") == e)
            if factors != sorted(s.get("factors", [])) or not factors:
                found.append(f"regime.json: convergence of {e} at factors {factors}, expected {s.get('factors')}")
        for name in s.get("figures", {}).values():
            if p := _png_problem(d / name):
                found.append(p)
    report = paths.report_dir(out) / "index.md"
    # the report moves the section's folds to its appendix: the rest must be there as written
    if report.is_file() and (d / "section.md").is_file() and text.unfold((d / "section.md").read_text())[0] not in report.read_text():
        found.append(f"{report} does not hold the section {d / 'section.md'} (rerun the pipelines after the regime analysis)")
    return found


def problems(out, experiments: list[str], regime: bool = False) -> list[str]:
    """Everything missing under ``out`` for ``experiments`` (and the regime study's outputs if ``regime``)."""
    found = regime_problems(out) if regime else []
    for e in experiments:
        path = paths.summary_path(out, e)
        if not path.is_file():
            found.append(f"{e}: missing {path}")
            continue
        try:
            s = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            found.append(f"{e}: {path} is not valid JSON ({err})")
            continue
        found += summary_problems(s, e)
        for kind in paths.figure_kinds(s.get("algorithm") == "modified"):
            p = _png_problem(paths.figure_path(out, paths.figure_name(kind, e)))
            if p:
                found.append(f"{e}: {p}")
        for table in ("tables.md", "bimodality.csv", "foragers_per_run.csv", "verdicts.csv"):
            if not (paths.analysis_dir(out, e) / table).is_file():
                found.append(f"{e}: missing table {paths.analysis_dir(out, e) / table}")
    if experiments:
        for name in (paths.ENVIRONMENT, VERDICTS_FIGURE):
            p = _png_problem(paths.figure_path(out, name))
            if p:
                found.append(p)
    for name in ("index.html", "index.md"):
        path = paths.report_dir(out) / name
        if not path.is_file():
            found.append(f"missing report {path}")
    return found
