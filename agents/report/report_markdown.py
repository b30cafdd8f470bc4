"""A study's report as text: ``results.md``, the README block, the environment bullets and the short summary
``uno-gym evaluate`` prints.

Part of ``uno_gym.agents.report.report``, which re-exports the public names.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from uno_gym import catalog
from uno_gym.agents.report import stats
from uno_gym.agents.report.report_build import DEGRADATION_SHARE, _env_name, _order, _row_map, degradation_rows
from uno_gym.provenance import environment_lines  # noqa: F401  (re-exported)
from uno_gym.readme import markers

__all__ = ["PAIRING_NOTE", "REUSED_MARK", "SUMMARY_LINES", "comparison_table", "counting_notes", "degradation_table",
           "environment_lines", "readme_markers", "readme_section", "render_markdown", "success_table", "summary_lines"]

REUSED_MARK = "†"
PAIRING_NOTE = "episodes are paired across front-ends and conditions by their episode seed (the scene)"


def _f(x: Any, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}"


def _ci(ci: Any, digits: int = 2) -> str:
    return f"[{_f(ci[0], digits)}, {_f(ci[1], digits)}]" if ci else "-"


def _p(p: float | None) -> str:
    if p is None:
        return "-"
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def degradation_table(report: dict, subject: str, reference: str = catalog.HEADLINE) -> list[str]:
    """Markdown of ``degradation_rows`` with a count of the conditions met (empty list if there are none)."""
    rows = degradation_rows(report, subject, reference)
    if not rows:
        return []
    share = f"{DEGRADATION_SHARE:g}"
    md = [f"| condition | degrades | rgb alone | depth alone | {reference} | {subject} | {subject} / better single "
          f"| >= {share}x better single | >= {reference} |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['condition']} | {r['sensor']} | {_f(r['rgb'])} | {_f(r['depth'])} | {_f(r['reference'])} | "
                  f"**{_f(r['subject'])}** | {_f(r['share_of_best_single'])} | {'met' if r['meets_share'] else 'missed'} "
                  f"| {'met' if r['meets_reference'] else 'missed'} |")
    n = len(rows)
    md += ["", f"{subject} reaches {share}x the better single expert under {sum(r['meets_share'] for r in rows)} of "
           f"{n} one-sensor conditions and {reference}'s success under {sum(r['meets_reference'] for r in rows)} of {n}."]
    return md


def success_table(report: dict) -> list[str]:
    """Markdown rows: success [Wilson 95%] per condition x front-end, then the pooled OOD/clean rows."""
    conds, fes = _order(report)
    rows = _row_map(report)
    md = ["| condition | kind | " + " | ".join(fes) + " |", "|---|---|" + "---|" * len(fes)]
    for c in conds:
        cells = []
        for fe in fes:
            r = rows.get((c, fe))
            mark = REUSED_MARK if r and r["reused"] else ""
            cells.append(f"{_f(r['success_rate'])} {_ci(r['success_ci95'])}{mark}" if r else "-")
        md.append(f"| {c} | {stats.condition_kind(c)} | " + " | ".join(cells) + " |")
    pooled = (report.get("pooled") or {}).get("ood")
    if pooled:
        cells = [f"**{_f(pooled[fe]['success_rate'])}** {_ci(pooled[fe]['success_ci95'])} "
                 f"(n_eff={pooled[fe]['n_eff']:.0f})" if fe in pooled else "-" for fe in fes]
        n_conds = max(len(v["conditions"]) for v in pooled.values())
        md.append(f"| **pooled OOD** | {n_conds} conditions | " + " | ".join(cells) + " |")
    return md


def comparison_table(report: dict, scopes: tuple[str, ...] | None = None) -> list[str]:
    """Markdown rows of the paired comparisons (all scopes, or only ``scopes``)."""
    comps = [c for c in report.get("comparisons") or [] if scopes is None or c["scope"] in scopes]
    md = ["| a | b | scope | seeds x conditions | diff a-b [95% CI] | ratio a/b [95% CI] | p | test |",
          "|---|---|---|---|---|---|---|---|"]
    for c in comps:
        b = c["b"]
        if b == stats.BEST_LEARNED and report.get("best_learned"):
            b = f"best_learned ({report['best_learned']})"
        md.append(f"| {c['a']} | {b} | {c['scope']} | {c['n']} x {c['n_conditions']} | {_f(c['diff'])} "
                  f"{_ci(c['diff_ci95'])} | {_f(c['ratio'])} {_ci(c['ratio_ci95'])} | {_p(c['p'])} | {c['test']} |")
    return md


def _episodes_line(report: dict) -> str:
    cfg = report.get("config") or {}
    counts = sorted({r["episodes"] for r in report.get("rows") or []})
    n = str(counts[0]) if len(counts) == 1 else (f"{counts[0]}-{counts[-1]}" if counts else "0")
    parts = [f"{n} episodes per pair"]
    if "seed" in cfg:
        parts.append(f"base seed {cfg['seed']}")
    if report.get("policy"):
        parts.append(f"policy `{Path(str(report['policy'])).name}`")
    if report.get("seconds"):
        parts.append(f"{float(report['seconds']):.0f} s")
    return ", ".join(parts)


def _reuse_note(report: dict) -> str:
    return (f"{REUSED_MARK} reused: the front-end's input does not depend on this condition, so the pair repeats "
            "another condition's episodes (same seeds); it is one measurement, never an extra sample: see "
            "\"What is counted\".")


def _pooled_note() -> str:
    return ("Pooled rows: mean over (condition, seed) cells, conditions weighted equally. The interval is a Wilson "
            "interval at the seed-clustered effective sample size n_eff = p(1-p) / V, V the cluster-robust variance "
            "of the pooled mean over seeds (outcomes of one scene under different conditions are not independent), "
            "clipped to [seeds, Kish n of the distinct measurements]; a reused arm's copies add weight to their one "
            "measurement, so a front-end measured once per seed (the oracle) has n_eff = seeds; n_eff = Kish n "
            "when p is 0 or 1.")


def _scope_reuse(report: dict, conds: list[str]) -> list[str]:
    """'fe: k distinct measurements per seed (source repeated in j of the conditions)' for each reused arm."""
    pooled_rows = _row_map(report)
    _, fes = _order(report)
    out = []
    for fe in fes:
        reused = [c for c in conds if (r := pooled_rows.get((c, fe))) and r["reused"]]
        if not reused:
            continue
        sources = sorted({str(pooled_rows[(c, fe)]["reused_from"] or "?") for c in reused})
        measured = [c for c in conds if (c, fe) in pooled_rows and c not in reused]
        distinct = len(set(sources) | set(measured))
        out.append(f"{fe}: {distinct} distinct measurement{'s' if distinct != 1 else ''} per seed "
                   f"({', '.join(sources)} repeated in {len(reused)} of the {len(reused) + len(measured)} conditions)")
    return out


def counting_notes(report: dict) -> list[str]:
    """Markdown bullets saying, per comparison scope, the unit, the number of seeds and how reused arms enter."""
    comps = report.get("comparisons") or []
    if not comps:
        return []
    boot = report.get("bootstrap") or {}
    resamples = boot.get("resamples", stats.N_BOOT)
    conds, _ = _order(report)
    scopes = stats.scope_conditions(conds)
    single = [c for c in comps if c["n_conditions"] == 1]
    seeds = sorted({c["n"] for c in single})
    n_txt = (str(seeds[0]) if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}") if seeds else "-"
    lines = ["**What is counted.** The unit is the episode seed (the scene): every front-end runs the same seeds "
             "under every condition, so each comparison pairs the two front-ends seed by seed.", "",
             f"- *One condition* (per-condition rows, and a pooled scope holding one condition): n = {n_txt} seeds, "
             f"each one paired episode per front-end; p = exact McNemar on the seeds where exactly one front-end "
             f"succeeded (`binomtest(b, b + c)`); interval: paired bootstrap over seeds ({resamples} resamples). A "
             f"reused pair ({REUSED_MARK}) is its source condition's episode for the same seed."]
    for scope, scs in scopes.items():
        sc = [c for c in comps if c["scope"] == scope]
        if not sc or len(scs) < 2:
            continue
        n = max(c["n"] for c in sc)
        tests = sorted({c["test"] for c in sc})
        reuse = _scope_reuse(report, scs)
        lines.append(
            f"- *pooled {scope.upper() if scope == 'ood' else scope}* ({len(scs)} conditions: {', '.join(scs)}): "
            f"n = {n} seeds, not {n} x {len(scs)} cells (cells of one scene are not independent, so no McNemar over "
            f"cells). p = {' / '.join(tests)} test of the {n} per-seed mean differences (per seed, the mean over "
            f"the {len(scs)} conditions of success(a) - success(b); every sign pattern equally likely under H0); "
            f"interval: paired bootstrap resampling seeds (each with all its conditions) and, independently, "
            f"conditions ({resamples} resamples). A reused arm's one outcome per seed stands in every condition it "
            f"covers, inside that seed's mean, and adds no seeds" + (": " + "; ".join(reuse) if reuse else "") + ".")
    if len(lines) > 3:  # some pooled scope holds several conditions
        lines.append("- p treats the scope's conditions as fixed (a difference on these conditions?); the pooled interval "
                     "also resamples conditions (would it carry to conditions like them?), so it is wider, and a small "
                     "p can sit beside an interval containing 0 when the difference comes from a few conditions.")
    return lines


def render_markdown(report: dict) -> str:
    """The full ``results.md`` of a study."""
    a = report.get("comparisons_a", catalog.HEADLINE)
    boot = report.get("bootstrap") or {}
    md = [f"# Robustness study: {(report.get('config') or {}).get('env_id', _env_name(report))}\n",
          _episodes_line(report) + ". Generated by `uno-gym study report` from `results.json`; do not edit by hand.\n",
          f"Pairing: {PAIRING_NOTE}.\n",
          "## Success rate (95% Wilson interval)\n",
          _pooled_note() + "\n", *success_table(report), "", _reuse_note(report) + "\n"]
    if report.get("comparisons"):
        md += [f"## Paired comparisons: {a} vs each front-end, pooled\n",
               f"Over shared episode seeds: success difference and ratio with paired-bootstrap 95% intervals "
               f"(seed {boot.get('seed', 0)}), p and the test that gave it; seeds x conditions = what each row "
               f"pools, the seeds being the unit. best_learned = {report.get('best_learned')} (the learned fusion "
               f"with the highest pooled OOD success; a tie goes to the first in catalogue order).\n",
               *comparison_table(report, ("ood", "clean")), "", *counting_notes(report), "",
               "## Paired comparisons per condition\n", *comparison_table(report, tuple(_order(report)[0])), ""]
    if deg := degradation_table(report, a):
        md += [f"## Graceful degradation: {a} when one sensor fails\n", *deg, ""]
    md += ["## Collision rate and mean return\n", "| condition | front-end | episodes | collision | return | reused |",
           "|---|---|---|---|---|---|"]
    conds, fes = _order(report)
    rows = _row_map(report)
    for c in conds:
        for fe in fes:
            if r := rows.get((c, fe)):
                reused = (f"{REUSED_MARK} {r['reused_from']}" if r["reused_from"] else REUSED_MARK) if r["reused"] else ""
                md.append(f"| {c} | {fe} | {r['episodes']} | {_f(r['collision_rate'])} | {_f(r['mean_return'])} | "
                          f"{reused} |")
    if report.get("environment"):
        md += ["", "## Environment\n", *environment_lines(report["environment"])]
    return "\n".join(md) + "\n"


SUMMARY_LINES = 40
"""Most lines ``uno-gym evaluate`` prints: the success table and where the full report is."""


def summary_lines(report: dict, out_dir: str | Path, max_lines: int = SUMMARY_LINES) -> list[str]:
    """What ``uno-gym evaluate`` prints when it is done, at most ``max_lines`` lines: one line on the run, success
    per condition x front-end as an aligned text table (conditions past the line budget are left to the report)
    with the pooled OOD row, and where the full report and the other files are."""
    out = Path(out_dir)
    conds, fes = _order(report)
    rows = _row_map(report)
    head = [f"{(report.get('config') or {}).get('env_id', _env_name(report))}: {_episodes_line(report)}.",
            "Success rate per condition and front-end (95% Wilson intervals and paired comparisons in the report):"]
    files = [n for n in ("results.json", "results.csv", "comparisons.csv", "success_heatmap.png", "forest.png",
                         "episode.gif") if (out / n).exists()]
    tail = [f"{REUSED_MARK} reused: the front-end's input does not depend on that condition (one measurement).",
            f"Full report: {out / 'results.md'}" + (f" (also there: {', '.join(files)})" if files else "")]
    pooled = (report.get("pooled") or {}).get("ood") or {}
    table = [["condition", "kind", *fes]]
    budget = max_lines - len(head) - len(tail) - 2 - (1 if pooled else 0)  # 2: the table's header and rule
    shown = conds if len(conds) <= budget else conds[:max(budget - 1, 0)]
    for c in shown:
        cells = [f"{_f(r['success_rate'])}{REUSED_MARK if r['reused'] else ''}" if (r := rows.get((c, fe))) else "-"
                 for fe in fes]
        table.append([c, stats.condition_kind(c), *cells])
    if pooled:
        table.append(["pooled OOD", f"{max(len(v['conditions']) for v in pooled.values())} conditions",
                      *(_f(pooled[fe]["success_rate"]) if fe in pooled else "-" for fe in fes)])
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    text = ["  ".join(cell.ljust(w) if i < 2 else cell.rjust(w) for i, (cell, w) in enumerate(zip(r, widths))).rstrip()
            for r in table]
    text.insert(1, "  ".join("-" * w for w in widths))
    if len(shown) < len(conds):
        text.insert(1 + len(shown) + 1, f"... {len(conds) - len(shown)} more conditions: see the report")
    return head + text + tail


def readme_markers(env_name: str, block: str | None = None) -> tuple[str, str]:
    """The start/end comment lines that fence a study's generated README block (``study:<env>`` by default)."""
    return markers(block or f"study:{env_name}")


def readme_section(report: dict, results_dir: Path, readme: Path, block: str | None = None) -> str:
    """The generated README block for one study: pooled comparisons, the success table, links to the files.
    Its first line is the command that regenerates it (``--block`` where the block is not the default one)."""
    rel = Path(os.path.relpath(Path(results_dir).resolve(), Path(readme).resolve().parent)).as_posix()
    a = report.get("comparisons_a", catalog.HEADLINE)
    key = f" --block {block}" if block and block != f"study:{_env_name(report)}" else ""
    key += f" --a {a}" if a != catalog.HEADLINE else ""
    lines = [f"<!-- generated by `uno-gym study report {rel} --readme {Path(readme).name}{key}`; do not edit by hand -->",
             f"**{_env_name(report)}**: {_episodes_line(report)}; {PAIRING_NOTE}. "
             f"Full report: [{rel}/results.md]({rel}/results.md).", ""]
    if report.get("comparisons"):
        lines += [f"Paired comparisons of {a} (seed = unit; 95% paired-bootstrap intervals):", "",
                  *comparison_table(report, ("ood", "clean")), "", *counting_notes(report), ""]
    if deg := degradation_table(report, a):
        lines += [f"Graceful degradation of {a} when one sensor fails (success rates):", "", *deg, ""]
    lines += ["Success rate (95% Wilson interval):", "", *success_table(report), "", _reuse_note(report), "",
              _pooled_note(), ""]
    for name, alt in (("success_heatmap.png", "success per condition and front-end"),
                      ("forest.png", f"paired differences {a} - X")):
        if (Path(results_dir) / name).exists():
            lines += [f"![{alt}]({rel}/{name})", ""]
    return "\n".join(lines).rstrip() + "\n"
