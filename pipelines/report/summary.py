"""The numbers of one experiment: built from the pipelines, written as JSON, CSV and Markdown.

``build(exp, seed)`` runs every summarise step on a loaded experiment and returns one nested,
JSON-able dict (the keys of ``paths.REQUIRED_KEYS`` and more). Each step draws from its own
stream, ``SeedSequence([seed, i])``, so adding a step never changes another's numbers.
``write(summary, out)`` writes ``summary.json`` and, from the summary alone, the tables.
``adjust(out, experiments)`` widens the Holm family of the verdicts to every claim of the
experiments analysed together and rewrites their summaries and tables.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..analyses import allocation, dynamics, environment, foragers, independent, intervals, preference, streaks
from ..base import files, paths, text
from ..base.files import jsonable
from ..base.load import Experiment
from ..stats import bimodality
from . import power, verdicts

STREAMS = {"p1": 1, "pobj1": 2, "pobj2": 3, "foragers": 4, "preference": 5, "foragers_fixed": 6,
           "ci_p1": 7, "ci_pobj1": 8, "ci_pobj2": 9, "ci_kappa": 10,
           "null_p1": 11, "null_pobj1": 12, "null_pobj2": 13,
           "power_task_allocation": 14, "power_subtask_type1": 15, "power_subtask_type2": 16,
           "power_binomial_foragers": 17, "power_preferences": 18}


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, STREAMS[name]]))


def build(exp: Experiment, seed: int = 0, with_environment: bool = False) -> dict:
    """Every statistic of the experiment, the thresholds, the methods and the verdicts."""
    s = {
        "experiment": exp.name, "algorithm": exp.algorithm, "n_runs": exp.n_runs, "n_robots": exp.n_robots,
        "seeds": exp.seeds, "run_ids": list(exp.runs["run_id"]), "config": exp.config, "analysis_seed": seed,
        "provenance": {
            "git_revisions": sorted(set(exp.runs["git_revision"].dropna())),
            "git_dirty": bool(exp.runs["git_dirty"].fillna(False).any()),
            "forage_versions": sorted(set(exp.runs["forage_version"].dropna())),
            "created": [str(exp.runs["created_at"].min()), str(exp.runs["created_at"].max())],
        },
        "thresholds": verdicts.THRESHOLDS,
        "methods": {
            "forager": "final P1 strictly above the midpoint (min + max) / 2 of the run's final P1 (paper Sec. V-A)",
            "preference": "loafer if final P_obj-1 and P_obj-2 are both below their run's midpoints; otherwise type1 if "
                          "P_obj-1 > P_obj-2, else type2; expected: loafer if both capabilities < 0.5, otherwise type1 if "
                          "capability_1 > capability_2, else type2 (paper Sec. V-B)",
            "bimodality_coefficient": "Sarle: (g^2 + 1) / (k + 3 (n-1)^2 / ((n-2)(n-3))), bias-corrected skewness g and "
                                      "excess kurtosis k; > 5/9 suggests bimodality",
            "dip": f"Hartigan's dip (diptest package, tabulated p-values); dip_pvalue is the median over "
                   f"{allocation.N_JITTER} seeded jitters U(-delta/2, +delta/2) of the rule's delta, dip_pvalue_raw the "
                   f"unjittered value",
            "near_bound": f"a final value within {allocation.NEAR_FRACTION:g} x (p_max - p_min) of a bound",
            "foragers_gof": foragers.GOF_METHOD.format(n=foragers.N_BOOT_BINOMIAL),
            "foragers_poisson_binomial": foragers.PB_METHOD.format(n=foragers.N_BOOT_PB),
            "dispersion_index": "sample variance (ddof 1) of the counts / (N p_hat (1 - p_hat)); p-value two-sided from "
                                "the same parametric bootstrap",
            "kappa_pvalue": f"permutation test, observed classes shuffled within runs, {preference.N_PERM} permutations",
            "rank_correlation": "Spearman, pooled over all robots of all runs, ties averaged",
            "span": f"mean over runs of (max - min) / (p_max - p_min) of the final values; below {bimodality.MIN_SPAN:g} the "
                    f"values are not two peaks (range guard, shared with pipelines.sensitivity)",
            "forager_fixed_threshold": foragers.FIXED_METHOD.format(n=foragers.N_BOOT_BINOMIAL),
            "bootstrap_ci": intervals.METHOD,
            "independent_null": independent.METHOD.format(n=independent.REPLICATES),
            "multiplicity": "Holm step-down over the claims of the experiments analysed together; per claim the p-value "
                            "that decides its favourable verdict, named by its `test`; holm_verdict is the claim judged "
                            "again with the adjusted p, never more favourable than the unadjusted verdict",
            "foragers_equivalence": foragers.EQUIVALENCE_METHOD.format(m=verdicts.MARGIN, n=foragers.equivalence.N_BOOT),
            "power": power.__doc__.split("\n\n", 1)[1].replace("\n", " "),
        },
    }
    for q in allocation.quantities(exp):
        f = allocation.summarise(exp, q, _rng(seed, q))
        r = allocation.rule_parameters(exp, q)
        f["span"] = bimodality.relative_span(exp.robots[f"{q}_final"], exp.robots["run_id"], r["p_min"], r["p_max"])
        f["span_ok"] = bool(bimodality.wide_enough(f["span"]))
        f["bound_fraction_ci"] = intervals.bound_fractions(exp, q, _rng(seed, f"ci_{q}"))
        f["independent_null"] = independent.summarise(exp, q, f, _rng(seed, f"null_{q}"), verdicts.ALPHA)
        s[f"{q}_final"] = f
    s["foragers"] = foragers.summarise(exp, _rng(seed, "foragers"), verdicts.ALPHA)
    s["foragers"]["fixed_threshold"] = foragers.summarise_fixed(exp, _rng(seed, "foragers_fixed"))
    s["capability_p1"] = preference.capability_p1(exp)
    if exp.modified:
        s["preference"] = preference.summarise(exp, _rng(seed, "preference"))
        s["preference"]["kappa_ci"] = intervals.kappa(exp, _rng(seed, "ci_kappa"))
    s["beyond"] = {
        "p1_time": dynamics.summarise_p1(exp), "foragers_time": dynamics.summarise_foragers(exp),
        "deliveries": dynamics.summarise_deliveries(exp), "streaks": streaks.summarise(exp),
    }
    if with_environment:
        s["environment"] = environment.summarise(exp)
    s["verdicts"] = verdicts.claims(exp.name, s)
    for v in s["verdicts"]:
        v["power"] = power.of_claim(exp, s, v, _rng(seed, f"power_{v['id']}"))
    verdicts.adjust({exp.name: s})
    return jsonable(s)


def adjust(out, experiments: list[str]) -> list[Path]:
    """Holm-adjust the verdicts over every claim of ``experiments`` (their summary.json under
    ``out``) and rewrite each summary and its tables. Idempotent."""
    summaries = {e: json.loads(paths.summary_path(out, e).read_text()) for e in experiments}
    verdicts.adjust(summaries)
    return [write(jsonable(s), out) for s in summaries.values()]


# ---------------------------------------------------------------------------------------------
# Tables, from the summary alone


def tables(s: dict) -> dict[str, pd.DataFrame]:
    """The summary as named tables (each also written as CSV)."""
    out = {}
    qs = [q for q in ("p1", "pobj1", "pobj2") if f"{q}_final" in s]
    cols = ["n", "mean", "sd", "min", "max", "bimodality_coefficient", "dip", "dip_pvalue", "dip_pvalue_raw",
            "at_min", "near_min", "at_max", "near_max"]
    out["bimodality"] = pd.DataFrame([{"quantity": f"{q}_final", **{c: s[f"{q}_final"][c] for c in cols}} for q in qs])
    f = s["foragers"]
    out["foragers_per_run"] = pd.DataFrame({"seed": f["seeds"], "run_id": s["run_ids"], "foragers": f["counts"],
                                            "foragers_fixed_threshold": f["fixed_threshold"]["counts"]})
    out["forager_distribution"] = pd.DataFrame({
        "foragers": range(f["n_robots"] + 1), "observed_runs": f["observed"],
        "binomial_expected": f["binomial_expected"], "poisson_binomial_expected": f["poisson_binomial"]["expected"]})
    pb = f["poisson_binomial"]
    out["forager_tests"] = pd.DataFrame([
        {"test": "binomial GoF (Monte-Carlo)", "statistic": f["gof_statistic"], "pvalue": f["gof_pvalue"]},
        {"test": f"binomial chi-square (pooled, {f['chi2_pooled']['dof']} dof)", "statistic": f["chi2_pooled"]["statistic"],
         "pvalue": f["chi2_pooled"]["pvalue"]},
        {"test": "dispersion index", "statistic": f["dispersion_index"], "pvalue": f["dispersion_pvalue"]},
        {"test": "binomial GoF, fixed threshold P1 > p_initial (Monte-Carlo)", "statistic": f["fixed_threshold"]["gof_statistic"],
         "pvalue": f["fixed_threshold"]["gof_pvalue"]},
        {"test": "Poisson-binomial GoF (Monte-Carlo)", "statistic": pb["gof_statistic"], "pvalue": pb["gof_pvalue"]},
        {"test": "capability effect on forager status (LR)", "statistic": pb["capability_lr_statistic"],
         "pvalue": pb["capability_lr_pvalue"]},
    ])
    out["capability_p1"] = pd.DataFrame([{"capability": k, **v} for k, v in s["capability_p1"].items()])
    if "preference" in s:
        p = s["preference"]
        out["confusion"] = pd.DataFrame([{"expected": e, **p["confusion"][e]} for e in p["classes"]])
        out["preference"] = pd.DataFrame([{"accuracy": p["accuracy"], "kappa": p["kappa"], "kappa_pvalue": p["kappa_pvalue"],
                                           **{f"recall_{c}": p["recall"][c] for c in p["classes"]}, "ties": p["ties"]}])
    st = s["beyond"]["streaks"]
    out["streaks"] = pd.DataFrame([{
        "quantity": q, "needed_success_streak": v["needed_success_streak"], "needed_failure_streak": v["needed_failure_streak"],
        "outcomes_mean": v["outcomes_per_robot"]["mean"], "longest_success_max": v["longest_success"]["max"],
        "longest_failure_max": v["longest_failure"]["max"],
        "fraction_success_streak_reaching_max": v["fraction_success_streak_reaching_max"],
        "fraction_failure_streak_reaching_min": v["fraction_failure_streak_reaching_min"],
        "fraction_at_max": v["fraction_at_max"], "fraction_at_min": v["fraction_at_min"],
        "replay_max_abs_error": v["replay_max_abs_error"]} for q, v in st.items()])
    pt, ft = s["beyond"]["p1_time"], s["beyond"]["foragers_time"]
    out["time_course"] = pd.DataFrame({"t": pt["times"], "p1_sd_across_robots": pt["sd_across_robots"],
                                       "p1_range_across_robots": pt["range_across_robots"], "foragers_mean": ft["mean"],
                                       "foragers_q10": ft["q10"], "foragers_q90": ft["q90"]})
    d = s["beyond"]["deliveries"]
    out["deliveries"] = pd.DataFrame([{"type": k, "mean_per_run": d[f"type{k}"]["mean"],
                                       "rate_per_min_first_half": d[f"type{k}"]["rate_per_min_first_half"],
                                       "rate_per_min_second_half": d[f"type{k}"]["rate_per_min_second_half"],
                                       "matches_runs_table": d[f"type{k}"]["matches_runs_table"]} for k in (1, 2)])
    out["verdicts"] = pd.DataFrame([{**{k: v.get(k) for k in ("claim", "verdict", "test", "pvalue", "holm_pvalue", "holm_verdict")},
                                     **{f"power_{k}": (v.get("power") or {}).get(k) for k in ("detectable", "power", "runs_needed")},
                                     **{k: v.get(k) for k in ("because", "figure")}} for v in s["verdicts"]])
    eqs = [("midpoint rule (verdict)", f.get("equivalence")), ("fixed threshold P1 > p_initial", f["fixed_threshold"].get("equivalence"))]
    out["forager_equivalence"] = pd.DataFrame([{"counts": name, **{k: e[k] for k in (
        "dispersion", "low", "high", "level", "smallest_margin", "pvalue_equivalence", "pvalue_difference", "decision", "margin")}}
        for name, e in eqs if e])
    out["intervals"] = pd.DataFrame(
        [{"statistic": f"{q}_final fraction {b}", **{k: s[f"{q}_final"]["bound_fraction_ci"][b][k]
                                                       for k in ("estimate", "low", "high", "level")}}
         for q in qs for b in ("at_min", "at_max")]
        + ([{"statistic": "preference kappa", **{k: s["preference"]["kappa_ci"][k] for k in ("estimate", "low", "high", "level")}}]
           if "preference" in s else []))
    out["independent_null"] = pd.DataFrame([{"quantity": f"{q}_final", "span": s[f"{q}_final"]["span"],
                                             **{k: s[f"{q}_final"]["independent_null"][k] for k in
                                                ("dip_empirical_pvalue", "bc_empirical_pvalue", "null_pass_fraction",
                                                 "exceeds_independent")}} for q in qs])
    return out


def markdown_table(df: pd.DataFrame) -> str:
    """A GitHub Markdown table; floats to 4 significant digits."""
    def cell(v):
        if v is None or isinstance(v, float):
            return text.number(v, 4)
        return str(v).replace("|", "\\|")
    return "\n".join(text.markdown_table(df.columns, [[cell(v) for v in r] for r in df.astype(object).itertuples(index=False)]))


def write(s: dict, out) -> Path:
    """Write summary.json, one CSV per table and tables.md under analysis/<experiment>/."""
    d = paths.analysis_dir(out, s["experiment"])
    path = files.write_json(paths.summary_path(out, s["experiment"]), s)
    md = [f"# Tables of experiment {s['experiment']} ({s['algorithm']} algorithm, {s['n_runs']} runs x {s['n_robots']} robots)",
          "", "Generated from summary.json by `python -m pipelines`; methods are in summary.json under `methods`.", ""]
    for name, df in tables(s).items():
        files.write_csv(df, d / f"{name}.csv", quoting=csv.QUOTE_MINIMAL)
        md += [f"## {name}", "", markdown_table(df), ""]
    files.write_text(d / "tables.md", "\n".join(md))
    return path
