"""The report: every figure, its caption, its numbers and the verdicts, as HTML and Markdown.

Every number in the report is read from the ``summary.json`` files on disk (``read_summaries``),
never from the objects that produced them, so the report shows exactly what the summaries say.
Figures are linked relative to ``report/`` (``../figures/<name>.png``). ``write`` first widens
the Holm family of the verdicts to every experiment reported (``summary.adjust``, which rewrites
the summaries), so the adjusted verdicts it shows are those of the summaries on disk.
"""
from __future__ import annotations

import html
import json
import re
from pathlib import Path
from typing import Optional

from ..base import files, paths, text
from . import summary
from .figures import caption
from .verdicts import LABELS, THRESHOLDS


def read_summaries(out, experiments: list[str]) -> dict[str, dict]:
    """experiment -> its summary.json, read from disk."""
    return {e: json.loads(paths.summary_path(out, e).read_text()) for e in experiments}


def _v(x) -> str:
    """A value of a summary as the report shows it: numbers by ``text.number`` (4 digits), yes / no,
    lists joined."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, list):
        return ", ".join(_v(v) for v in x)
    if x is None or isinstance(x, float):
        return text.number(x, 4)
    return str(x)


def _ci(c: dict) -> str:
    return f"{_v(c['estimate'])} [{_v(c['low'])}, {_v(c['high'])}]"


def _ci_level(c: dict) -> str:
    return f"{c['level']:.0%}"


def _null_rows(n: dict) -> list[tuple[str, str]]:
    return [(f"independent robots ({n['replicates']} replicates): dip statistic / BC empirical p",
             f"{_v(n['dip_empirical_pvalue'])} / {_v(n['bc_empirical_pvalue'])}"),
            ("independent robots: null dip statistic, BC (5 %, 50 %, 95 %)",
             f"{_v(n['null_dip_q05_q50_q95'])}; {_v(n['null_bc_q05_q50_q95'])}"),
            ("independent robots: replicates passing the two-peaks test", _v(n["null_pass_fraction"])),
            ("observed bimodality exceeds independent robots'", _v(n["exceeds_independent"]))]


def numbers(kind: str, s: dict) -> list[tuple[str, str]]:
    """The statistics shown beside a figure, (label, value) pairs from the summary ``s``."""
    if kind in ("p1", "pobj1", "pobj2"):
        q = s[f"{kind}_final"]
        return [("robots", _v(q["n"])), ("bimodality coefficient (> 5/9 suggests two peaks)", _v(q["bimodality_coefficient"])),
                ("dip statistic", _v(q["dip"])), (f"dip p-value (median of {q['dip_jitters']} jitters)", _v(q["dip_pvalue"])),
                ("dip p-value, raw", _v(q["dip_pvalue_raw"])), ("at / near p_min", f"{q['at_min']} / {q['near_min']}"),
                ("at / near p_max", f"{q['at_max']} / {q['near_max']}"), ("mean, sd", f"{_v(q['mean'])}, {_v(q['sd'])}"),
                ("mean per-run span / (p_max - p_min) (two peaks need >= "
                 f"{THRESHOLDS['min_span']})", _v(q["span"]))] + \
               [(f"fraction at p_{b[3:]} ({_ci_level(q['bound_fraction_ci'][b])} run-bootstrap CI)",
                 _ci(q["bound_fraction_ci"][b])) for b in ("at_min", "at_max")] + _null_rows(q["independent_null"])
    if kind == "foragers":
        f = s["foragers"]
        pb = f["poisson_binomial"]
        return [("foragers per run (by seed)", _v(f["counts"])), ("p_hat", _v(f["p_hat"])),
                ("binomial GoF p (Monte-Carlo)", _v(f["gof_pvalue"])),
                (f"binomial chi-square p (pooled, {f['chi2_pooled']['dof']} dof)", _v(f["chi2_pooled"]["pvalue"])),
                ("dispersion index (1 if binomial)", _v(f["dispersion_index"])), ("dispersion p", _v(f["dispersion_pvalue"])),
                ("Poisson-binomial GoF p", _v(pb["gof_pvalue"])), ("capability effect LR p", _v(pb["capability_lr_pvalue"])),
                ("null(s) not rejected", f["fits"]), ("preferred by AIC", f["preferred_by_aic"]),
                ("fixed threshold P1 > p_initial: foragers per run", _v(f["fixed_threshold"]["counts"])),
                ("fixed threshold: binomial GoF p (verdict uses the paper's midpoint rule)",
                 _v(f["fixed_threshold"]["gof_pvalue"]))]
    if kind == "preference":
        p = s["preference"]
        conf = "; ".join(f"{e}: " + ", ".join(f"{o} {p['confusion'][e][o]}" for o in p["classes"]) for e in p["classes"])
        return [("confusion (expected: observed counts)", conf), ("accuracy", _v(p["accuracy"])), ("Cohen's kappa", _v(p["kappa"])),
                ("kappa permutation p", _v(p["kappa_pvalue"])),
                (f"kappa, {_ci_level(p['kappa_ci'])} run-bootstrap CI", _ci(p["kappa_ci"])),
                ("recall loafer / type1 / type2", " / ".join(_v(p["recall"][c]) for c in p["classes"])),
                ("ties (P_obj-1 = P_obj-2, classed type2)", _v(p["ties"])),
                ("Spearman P_obj-1 vs capability 1", _v(p["pobj1_vs_capability_1"]["rho"])),
                ("Spearman P_obj-2 vs capability 2", _v(p["pobj2_vs_capability_2"]["rho"]))]
    b = s["beyond"]
    if kind == "p1_time":
        t = b["p1_time"]
        c = s["capability_p1"]
        return [("run shown (seed)", _v(t["seed_shown"])), ("times (s)", _v(t["times"])),
                ("sd of P1 across robots, mean over runs", _v(t["sd_across_robots"])),
                ("Spearman P1 vs mean capability", f"{_v(c['capability_mean']['rho'])} (p = {_v(c['capability_mean']['pvalue'])})"),
                ("Spearman P1 vs max capability", f"{_v(c['capability_max']['rho'])} (p = {_v(c['capability_max']['pvalue'])})")]
    if kind == "foragers_time":
        t = b["foragers_time"]
        return [("times (s)", _v(t["times"])), ("mean foragers per run", _v(t["mean"])),
                ("status at half time = final status", _v(t["status_agreement_half_vs_end"]))]
    if kind == "deliveries":
        d = b["deliveries"]
        return [(f"type {k}: mean per run; per minute in 1st / 2nd half",
                 f"{_v(d[f'type{k}']['mean'])}; {_v(d[f'type{k}']['rate_per_min_first_half'])} / "
                 f"{_v(d[f'type{k}']['rate_per_min_second_half'])}") for k in (1, 2)] + \
               [("event log agrees with runs table", _v(d["type1"]["matches_runs_table"] and d["type2"]["matches_runs_table"]))]
    if kind == "streaks":
        rows = []
        for q, v in b["streaks"].items():
            rows += [(f"{q}: streak needed up / down", f"{v['needed_success_streak']} / {v['needed_failure_streak']}"),
                     (f"{q}: outcomes per robot (mean, max)", f"{_v(v['outcomes_per_robot']['mean'])}, {v['outcomes_per_robot']['max']}"),
                     (f"{q}: longest success / failure streak (max)", f"{v['longest_success']['max']} / {v['longest_failure']['max']}"),
                     (f"{q}: robots whose streaks could reach p_max / p_min",
                      f"{_v(v['fraction_success_streak_reaching_max'])} / {_v(v['fraction_failure_streak_reaching_min'])}"),
                     (f"{q}: replay of the event log vs stored final (max error)", _v(v["replay_max_abs_error"]))]
        return rows
    if kind == "environment":
        e = s["environment"]
        return [("run (seed), time", f"{e['seed']}, t = {_v(e['t'])} s"),
                ("robots carrying type 1 / type 2 / empty", f"{e['robots_carrying'][0]} / {e['robots_carrying'][1]} / {e['robots_empty']}"),
                ("objects on the floor, type 1 / type 2", f"{e['objects_on_floor'][0]} / {e['objects_on_floor'][1]}"),
                ("on floor + carried = total per type", _v(e["objects_conserved"]))]
    raise KeyError(kind)


def _blocks(summaries: dict[str, dict]):
    """(heading, [(kind, experiment, figure stem, caption, numbers)]) in report order."""
    out = []
    env = [e for e, s in summaries.items() if "environment" in s]
    if env:
        s = summaries[env[0]]
        out.append(("Figure 1", [("environment", env[0], paths.ENVIRONMENT, caption("environment", env[0]), numbers("environment", s))]))
    for e, s in summaries.items():
        kinds = paths.figure_kinds(s["algorithm"] == "modified")
        out.append((f"{LABELS.get(e, e)} ({e}: {s['algorithm']} algorithm, {s['n_runs']} runs x {s['n_robots']} robots)",
                    [(k, e, paths.figure_name(k, e), caption(k, e), numbers(k, s)) for k in kinds]))
    return out


def _sources(summaries) -> list[str]:
    out = []
    for e, s in summaries.items():
        p = s["provenance"]
        out.append(f"{e}: {s['n_runs']} runs (seeds {min(s['seeds'])}-{max(s['seeds'])}), forage "
                   f"{', '.join(p['forage_versions'])}, git {', '.join(r[:10] for r in p['git_revisions'])}"
                   f"{' (dirty tree)' if p['git_dirty'] else ''}, written {p['created'][0]} to {p['created'][1]}")
    return out


def _holm_note(summaries) -> str:
    m = next(iter(summaries.values()))["multiplicity"]
    return (f"Holm-adjusted verdicts: each claim's p-value (column 'test') adjusted by Holm's step-down method over the "
            f"family of {m['family_size']} claims of this report, the claim then judged again with the adjusted p; "
            f"for the binomial claims 'reproduced' means 'not rejected', which the adjustment can only make easier.")


def _verdict_rows(summaries):
    return [v for s in summaries.values() for v in s["verdicts"]]


NO_REGIME = ("## Where the paper's claims hold\n\nNot computed for this report: `make regime` runs the regime study "
             "and adds this section (`make reproduce` adds the convergence at the defaults).\n")


NO_ADAPTATION = ("## When adaptation pays\n\nNot computed for this report: `make adaptation` runs the study "
                 "of the VDR against the best fixed P1 over group size and object supply and adds this section.\n")


def adaptation_section(out) -> str:
    """The section written by ``python -m pipelines.adaptation analyse`` (``adaptation/section.md``), or a note that it is absent."""
    path = paths.adaptation_dir(out) / "section.md"
    return path.read_text() if path.is_file() else NO_ADAPTATION


def regime_section(out) -> str:
    """The section written by ``python -m pipelines.regime analyse`` (``regime/section.md``), or a note that it is absent."""
    path = paths.regime_dir(out) / "section.md"
    return path.read_text() if path.is_file() else NO_REGIME


def _md_to_html(md: str) -> str:
    """The Markdown of a regime section as HTML: headings, bullets, tables, images and paragraphs."""
    esc, parts, table = html.escape, [], []
    inline = lambda t: re.sub(r"`([^`]+)`", r"<code>\1</code>", esc(t))
    for line in md.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if not all(set(c) <= set("-") for c in cells):
                table.append("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in cells) + "</tr>")
            continue
        if table:
            parts.append("<table>" + "".join(table) + "</table>")
            table = []
        if m := re.match(r"(#+) (.*)", line):
            level = len(m.group(1))
            parts.append(f"<h{level}>{inline(m.group(2))}</h{level}>")
        elif m := re.match(r"!\[(.*)\]\((.*)\)", line):
            parts.append(f"<figure><img src='{esc(m.group(2))}' alt='{esc(m.group(1))}' style='max-width:100%'></figure>")
        elif line.startswith("- "):
            parts.append(f"<ul><li>{inline(line[2:])}</li></ul>")
        elif line.strip():
            parts.append(f"<p>{inline(line)}</p>")
    return "\n".join(parts)


def markdown(summaries: dict[str, dict], regime: Optional[str] = None) -> str:
    lines = ["# forage: reproduction report", "",
             "Numbers are read from `analysis/<experiment>/summary.json`; verdicts are computed from them with the "
             f"thresholds alpha = {THRESHOLDS['alpha']}, bimodality coefficient 5/9, recall {THRESHOLDS['recall']} "
             "(docs/analysis.md).", "", "## Verdicts", "", _holm_note(summaries), "",
             *text.markdown_table(("claim", "verdict", "test: p", "Holm p", "Holm verdict", "because"), [
                 (v["claim"], f"**{v['verdict']}**", f"{v['test']}: {_v(v['pvalue'])}", _v(v["holm_pvalue"]),
                  f"**{v['holm_verdict']}**", v["because"]) for v in _verdict_rows(summaries)])]
    lines += ["", "Runs analysed:", ""] + [f"- {line}" for line in _sources(summaries)]
    lines += ["", (regime or NO_REGIME).rstrip("\n")]
    for heading, items in _blocks(summaries):
        lines += ["", f"## {heading}"]
        for kind, e, stem, cap, nums in items:
            lines += ["", f"### {cap}", "", f"![{cap}](../figures/{stem}.png)", ""]
            lines += [f"- {k}: {v}" for k, v in nums]
    return "\n".join(lines) + "\n"


_CSS = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #ccc;padding:3px 6px;vertical-align:top}"
        ".fig{display:flex;gap:1.5em;align-items:flex-start;margin:1.5em 0;border-top:1px solid #eee;padding-top:1em}"
        ".fig img{max-width:720px;width:60%}.reproduced{color:#1a7f37}.not{color:#b42318}.mid{color:#9a6700}")


def _cls(verdict: str) -> str:
    return {"reproduced": "reproduced", "not reproduced": "not"}.get(verdict, "mid")


def html_page(summaries: dict[str, dict], regime: Optional[str] = None) -> str:
    esc = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>forage: reproduction report</title>",
             f"<style>{_CSS}</style></head><body><h1>forage: reproduction report</h1>",
             "<p>Numbers are read from <code>analysis/&lt;experiment&gt;/summary.json</code>; verdicts are computed from "
             f"them with alpha = {THRESHOLDS['alpha']}, bimodality coefficient 5/9, recall {THRESHOLDS['recall']} "
             f"(docs/analysis.md).</p><h2>Verdicts</h2><p>{esc(_holm_note(summaries))}</p>"
             "<table><tr><th>claim</th><th>verdict</th><th>test: p</th><th>Holm p</th><th>Holm verdict</th>"
             "<th>because</th></tr>"]
    for v in _verdict_rows(summaries):
        parts.append(f"<tr><td>{esc(v['claim'])}</td><td class='{_cls(v['verdict'])}'><b>{esc(v['verdict'])}</b></td>"
                     f"<td>{esc(v['test'])}: {esc(_v(v['pvalue']))}</td><td>{esc(_v(v['holm_pvalue']))}</td>"
                     f"<td class='{_cls(v['holm_verdict'])}'><b>{esc(v['holm_verdict'])}</b></td>"
                     f"<td>{esc(v['because'])}</td></tr>")
    parts.append("</table><p>Runs analysed:</p><ul>" + "".join(f"<li>{esc(x)}</li>" for x in _sources(summaries)) + "</ul>")
    parts.append(_md_to_html(regime or NO_REGIME))
    for heading, items in _blocks(summaries):
        parts.append(f"<h2>{esc(heading)}</h2>")
        for kind, e, stem, cap, nums in items:
            rows = "".join(f"<tr><td>{esc(k)}</td><td>{esc(v)}</td></tr>" for k, v in nums)
            parts.append(f"<div class='fig'><figure><img src='../figures/{esc(stem)}.png' alt='{esc(cap)}'>"
                         f"<figcaption>{esc(cap)}</figcaption></figure><table>{rows}</table></div>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write(out, experiments: list[str]) -> list[Path]:
    """Write report/index.md and report/index.html from the summaries on disk."""
    summary.adjust(out, experiments)
    summaries = read_summaries(out, experiments)
    d = paths.report_dir(out)
    section = regime_section(out).rstrip("\n") + "\n\n" + adaptation_section(out)
    return [files.write_text(d / "index.md", markdown(summaries, section)),
            files.write_text(d / "index.html", html_page(summaries, section))]
