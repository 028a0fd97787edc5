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

from ..base import files, paths, plotting, text
from . import summary
from .figures import VERDICTS_FIGURE, caption, verdict_figure
from .verdicts import LABELS, THRESHOLDS, VERDICT_ORDER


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
                ("dispersion index D (1 if binomial)", _v(f["dispersion_index"])), ("dispersion p", _v(f["dispersion_pvalue"])),
                *([(f"D, {f['equivalence']['level']:.0%} interval (equivalence test, margin [1/{f['equivalence']['margin']:g}, "
                    f"{f['equivalence']['margin']:g}])", f"[{_v(f['equivalence']['low'])}, {_v(f['equivalence']['high'])}]"),
                   ("equivalence (TOST) p / difference p",
                    f"{_v(f['equivalence']['pvalue_equivalence'])} / {_v(f['equivalence']['pvalue_difference'])}"),
                   ("smallest margin shown equivalent", _v(f["equivalence"]["smallest_margin"])),
                   ("equivalence decision", f["equivalence"]["decision"])] if "equivalence" in f else []),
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
    return (f"Holm: each claim's deciding p-value (the test of its favourable verdict: the dip test, the equivalence "
            f"test of the dispersion index, kappa's permutation test) adjusted by Holm's step-down method over the "
            f"family of {m['family_size']} claims of this report, the claim judged again with it; an adjusted verdict is "
            f"never more favourable than the unadjusted one (order: {' > '.join(VERDICT_ORDER)}).")


def _power_note(summaries) -> str:
    v = next(iter(summaries.values()))["verdicts"][0]["power"]
    return (f"Power at the runs each claim has ({v['runs']} per experiment), by simulation through the claim's own "
            f"verdict rule on data drawn like the store's: the smallest effect reproduced with {v['target_power']:.0%} "
            f"probability (two peaks: h, the share of the robots at each bound; preferences: w, the share that follows "
            f"its capabilities); for the binomial claims the probability that binomial counts (D = 1) are shown "
            f"equivalent within the margin m = {THRESHOLDS['equivalence_margin']:g}, and the smallest D refuted with 80 % "
            f"probability. Runs needed: where a p-value leaves a verdict inconclusive (docs/analysis.md, \"Power\").")


def _verdict_rows(summaries):
    return [v for s in summaries.values() for v in s["verdicts"]]


def _statistic(v: dict, s: dict) -> str:
    """The claim's deciding statistic with its interval, as the verdict table shows it."""
    q = s[v["summary_key"]]
    if v["kind"] == "two_peaks":
        return (f"dip p {_v(q['dip_pvalue'])}; BC {_v(q['bimodality_coefficient'])}; at p_min / p_max "
                f"{q['at_min']} / {q['at_max']} of {q['n']}; span {_v(q['span'])}")
    if v["kind"] == "binomial":
        e = q["equivalence"]
        if e["decision"] == "undefined":
            return "D undefined (every run 0 or N foragers)"
        return (f"D = {_v(e['dispersion'])}, {e['level']:.0%} interval [{_v(e['low'])}, {_v(e['high'])}]; equivalent at "
                f"any margin above {_v(e['smallest_margin'])}; GoF p {_v(q['gof_pvalue'])}")
    r, ci = q["recall"], q.get("kappa_ci")
    k = f"kappa {_v(q['kappa'])}" + (f" [{_v(ci['low'])}, {_v(ci['high'])}]" if ci else "")
    return f"{k}; recall loafer / type1 / type2 {' / '.join(_v(r[c]) for c in ('loafer', 'type1', 'type2'))}"


def _power(v: dict) -> str:
    pw = v.get("power") or {}
    det = pw.get("detectable")
    if v["kind"] == "binomial":
        shown = "n/a" if pw.get("power") is None else f"{pw['power']:.0%}"
        return f"D = 1 shown equivalent with {shown}; D >= {text.number(det, 2)} refuted with 80 %"
    what = "h" if v["kind"] == "two_peaks" else "w"
    if det is None:
        return f"80 % not reached ({what} up to {0.5 if what == 'h' else 1})"
    seen = pw.get("observed")
    seen = (f" (observed {text.number(seen['at_min'], 2)} / {text.number(seen['at_max'], 2)})"
            if isinstance(seen, dict) else "")
    return f"80 % at {what} >= {text.number(det, 2)}{seen}"


def _runs(v: dict) -> str:
    pw = v.get("power") or {}
    return str(pw["runs_needed"]) if pw.get("runs_needed") else "-"


VERDICT_COLUMNS = ("claim", "verdict", "Holm verdict", "decided by: p (Holm p)", "statistic [interval]",
                   "power at these runs", "runs for a conclusive answer")


def _verdict_cells(v: dict, s: dict) -> list[str]:
    return [v["claim"], v["verdict"], v["holm_verdict"], f"{v['test']}: {_v(v['pvalue'])} ({_v(v['holm_pvalue'])})",
            _statistic(v, s), _power(v), _runs(v)]


def _verdicts_md(summaries) -> list[str]:
    rows = [(v, summaries[v["experiment"]]) for v in _verdict_rows(summaries)]
    cells = [_verdict_cells(v, s) for v, s in rows]
    for c in cells:
        c[1], c[2] = f"**{c[1]}**", f"**{c[2]}**"
    reasons = [f"- {v['claim']}: {v['because']}" for v, _ in rows]
    notes = [f"- {v['claim']}: {v['power']['runs_needed_note']}" for v, _ in rows if v.get("power")]
    return ["## Verdicts", "", *text.markdown_table(VERDICT_COLUMNS, cells), "",
            f"![the verdicts at a glance](../figures/{VERDICTS_FIGURE}.png)", "", _holm_note(summaries), "",
            _power_note(summaries), "", *text.fold("Why each verdict: the reasons in full", reasons),
            "", *text.fold("Runs needed: how each was found, or why there is none", notes)]


NO_REGIME = ("## Where the paper's claims hold\n\nNot computed for this report: `make regime` runs the regime study "
             "and adds this section (`make reproduce` adds the convergence at the defaults).\n")


NO_ADAPTATION = ("## When adaptation pays\n\nNot computed for this report: `make adaptation` runs the study "
                 "of the VDR against the best fixed P1 over group size and object supply and adds this section.\n")


NO_CHANGING = ("## When the environment changes\n\nNot computed for this report: `make changing` runs the study of the "
               "allocations against the per-phase oracle in environments that change during a run and adds this section.\n")


def adaptation_section(out) -> str:
    """The section written by ``python -m pipelines.adaptation analyse`` (``adaptation/section.md``), or a note
    that it is absent, followed by the generalist and specialist comparisons of ``python -m pipelines.changing
    analyse`` (``changing/adaptation_extension.md``) where they exist."""
    path = paths.adaptation_dir(out) / "section.md"
    body = path.read_text() if path.is_file() else NO_ADAPTATION
    extension = paths.changing_dir(out) / "adaptation_extension.md"
    if extension.is_file():
        body = body.rstrip("\n") + "\n\n" + extension.read_text()
    return body


def changing_section(out) -> str:
    """The section written by ``python -m pipelines.changing analyse`` (``changing/section.md``), or a note that it is absent."""
    path = paths.changing_dir(out) / "section.md"
    return path.read_text() if path.is_file() else NO_CHANGING


def regime_section(out) -> str:
    """The section written by ``python -m pipelines.regime analyse`` (``regime/section.md``), or a note that it is absent."""
    path = paths.regime_dir(out) / "section.md"
    return path.read_text() if path.is_file() else NO_REGIME


def _md_to_html(md: str) -> str:
    """The Markdown of a section as HTML: headings, bullets, tables, images, paragraphs, and each
    fold (``text.fold``) as a collapsible <details>; everything else is escaped."""
    esc, parts, table = html.escape, [], []
    inline = lambda t: re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", re.sub(r"`([^`]+)`", r"<code>\1</code>", esc(t)))
    for line in md.splitlines() + [""]:
        if (title := text.fold_title(line)) is not None or line.strip() == text.FOLD_CLOSE:
            if table:
                parts.append("<table>" + "".join(table) + "</table>")
                table = []
            parts.append(f"<details><summary>{inline(title)}</summary>" if title is not None else "</details>")
            continue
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


def _document(summaries: dict[str, dict], regime: Optional[str]) -> str:
    """The whole report as Markdown with its folds in place."""
    lines = ["# forage: reproduction report", "",
             "Numbers are read from `analysis/<experiment>/summary.json`; verdicts are computed from them with the "
             f"thresholds alpha = {THRESHOLDS['alpha']}, bimodality coefficient 5/9, recall {THRESHOLDS['recall']}, "
             f"equivalence margin m = {THRESHOLDS['equivalence_margin']:g} for the dispersion index (docs/analysis.md).", "",
             *_verdicts_md(summaries)]
    lines += ["", "Runs analysed:", ""] + [f"- {line}" for line in _sources(summaries)]
    lines += ["", (regime or NO_REGIME).rstrip("\n")]
    for heading, items in _blocks(summaries):
        lines += ["", f"## {heading}"]
        for kind, e, stem, cap, nums in items:
            lines += ["", f"### {cap}", "", f"![{cap}](../figures/{stem}.png)", ""]
            lines += [f"- {k}: {v}" for k, v in nums]
    return "\n".join(lines) + "\n"


def markdown(summaries: dict[str, dict], regime: Optional[str] = None) -> str:
    """The report in Markdown: every fold (``text.fold``) moved to an appendix at the end."""
    main, folds = text.unfold(_document(summaries, regime))
    if not folds:
        return main
    out = [main.rstrip("\n"), "", "## Appendix"]
    for i, (title, body) in enumerate(folds, 1):
        out += ["", f"### A{i}. {title}", "", body]
    return "\n".join(out) + "\n"


_CSS = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #ccc;padding:3px 6px;vertical-align:top}"
        ".fig{display:flex;gap:1.5em;align-items:flex-start;margin:1.5em 0;border-top:1px solid #eee;padding-top:1em}"
        ".fig img{max-width:720px;width:60%}.reproduced{color:#1a7f37}.not{color:#b42318}.mid{color:#9a6700}"
        "details{margin:0.8em 0}summary{cursor:pointer;font-weight:bold}")


def _cls(verdict: str) -> str:
    return {"reproduced": "reproduced", "not reproduced": "not"}.get(verdict, "mid")


def html_page(summaries: dict[str, dict], regime: Optional[str] = None) -> str:
    esc = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>forage: reproduction report</title>",
             f"<style>{_CSS}</style></head><body><h1>forage: reproduction report</h1>",
             "<p>Numbers are read from <code>analysis/&lt;experiment&gt;/summary.json</code>; verdicts are computed from "
             f"them with alpha = {THRESHOLDS['alpha']}, bimodality coefficient 5/9, recall {THRESHOLDS['recall']}, "
             f"equivalence margin m = {THRESHOLDS['equivalence_margin']:g} (docs/analysis.md).</p><h2>Verdicts</h2>",
             "<table><tr>" + "".join(f"<th>{esc(c)}</th>" for c in VERDICT_COLUMNS) + "</tr>"]
    for v in _verdict_rows(summaries):
        c = _verdict_cells(v, summaries[v["experiment"]])
        parts.append("<tr>" + "".join(
            f"<td class='{_cls(x)}'><b>{esc(x)}</b></td>" if i in (1, 2) else f"<td>{esc(x)}</td>" for i, x in enumerate(c))
            + "</tr>")
    parts.append("</table>")
    md = _verdicts_md(summaries)
    parts.append(_md_to_html("\n".join(md[md.index(_holm_note(summaries)) - 2:])))
    parts.append("<p>Runs analysed:</p><ul>" + "".join(f"<li>{esc(x)}</li>" for x in _sources(summaries)) + "</ul>")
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
    plotting.save(verdict_figure(summaries), paths.figure_path(out, VERDICTS_FIGURE))
    d = paths.report_dir(out)
    section = (regime_section(out).rstrip("\n") + "\n\n" + adaptation_section(out).rstrip("\n") + "\n\n"
               + changing_section(out))
    return [files.write_text(d / "index.md", markdown(summaries, section)),
            files.write_text(d / "index.html", html_page(summaries, section))]
