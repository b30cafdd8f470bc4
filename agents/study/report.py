"""Regenerate a study's tables and figures from its results.json, and the README section made from them.

``uno-gym study report RESULTS_DIR`` reads ``RESULTS_DIR/results.json`` (written by ``uno-gym evaluate``) and
writes, next to it: ``results.json`` with ``comparisons`` (paired UNO++-vs-X statistics, see
``uno_gym.agents.study.stats``), ``pooled`` and ``best_learned`` added; ``results.csv`` (one row per
(condition, front-end)); ``comparisons.csv``; ``results.md``; ``success_heatmap.png`` (condition x
front-end, values in the cells) and ``forest.png`` (paired differences with 95% intervals). With
``--readme README.md`` it also rewrites the README block between ``<!-- study:<Env-vN>:start -->`` and
``<!-- study:<Env-vN>:end -->``, so the README's study tables are never typed by hand.

Every step is guarded: a failing table or plot logs a warning and the others are still written.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.catalog import TRAIN_FOGS
from uno_gym.provenance import write_json_atomic
from uno_gym.readme import markers, replace_block

from . import stats

log = logging.getLogger(__name__)

__all__ = ["add_arguments", "build_report", "pair_rows", "readme_markers", "render_markdown", "run", "summary_lines",
           "update_readme", "write_report"]

REUSED_MARK = "†"
PAIRING_NOTE = "episodes are paired across front-ends and conditions by their episode seed (the scene)"


# ---------------------------------------------------------------------- the numbers
def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def pair_rows(results: dict) -> list[dict[str, Any]]:
    """One row per (condition, front-end): episodes, successes, success rate + Wilson 95%, collision, return, reuse."""
    rows = []
    for (cond, fe), pair in stats.study_grid(results)[2].items():
        eps = stats.pair_episodes(pair)
        if eps:
            n = len(eps)
            k = sum(bool(e["success"]) for e in eps)
            rate, coll = k / n, _mean([float(bool(e.get("collision", False))) for e in eps])
            ret = _mean([float(e["return"]) for e in eps if "return" in e])
        else:  # a summary without per-episode records
            n = int(pair["episodes"]) if isinstance(pair.get("episodes"), (int, float)) else 0
            rate = float(pair.get("success_rate", math.nan))
            k = round(rate * n) if n and math.isfinite(rate) else 0
            coll, ret = float(pair.get("collision_rate", math.nan)), float(pair.get("mean_return", math.nan))
        lo, hi = stats.wilson_interval(k, n)
        rows.append({"condition": cond, "front_end": fe, "kind": stats.condition_kind(cond), "episodes": n,
                     "successes": k, "success_rate": rate if n else math.nan, "success_ci95": [lo, hi],
                     "collision_rate": coll, "mean_return": ret, "reused": stats.is_reused(pair),
                     "reused_from": pair.get("reused_from")})
    return rows


def build_report(results: dict, a: str = catalog.HEADLINE, n_boot: int = stats.N_BOOT, seed: int = 0) -> dict[str, Any]:
    """A shallow copy of ``results`` with ``rows``, ``pooled``, ``best_learned`` and ``comparisons`` added (each
    left out, with a warning, if it cannot be computed: results without per-episode seeds cannot be paired)."""
    out = dict(results)
    out.pop("pairing", None)  # older reports named a pairing mode; there is only pairing by seed
    out["rows"] = _guard("per-pair rows", lambda: pair_rows(results), [])
    conds, fes, _ = stats.study_grid(results)
    scopes = stats.scope_conditions(conds)

    def pooled() -> dict:
        return {scope: {fe: s for fe in fes if (s := stats.pooled_success(results, fe, cs)) is not None}
                for scope, cs in scopes.items() if cs}

    out["pooled"] = _guard("pooled success", pooled, {})
    out["best_learned"] = _guard("best learned fusion", lambda: stats.best_learned(results), None)
    if a in fes:
        out["comparisons"] = _guard("paired comparisons",
                                    lambda: stats.comparisons(results, a=a, n_boot=n_boot, seed=seed), [])
    else:
        log.warning("no %r front-end in the results (have %s): no paired comparisons", a, fes)
        out["comparisons"] = []
    out["comparisons_a"] = a
    out["bootstrap"] = {"resamples": int(n_boot), "seed": int(seed)}
    return out


def _guard(what: str, fn: Callable[[], Any], default: Any = None) -> Any:
    try:
        return fn()
    except Exception:  # reporting must never fail a finished run
        log.warning("report: %s failed; continuing without it", what, exc_info=True)
        return default


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None  # strict JSON: inf/NaN become null
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


# ---------------------------------------------------------------------- formatting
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


def _env_name(results: dict) -> str:
    env_id = (results.get("config") or {}).get("env_id") or "study"
    return str(env_id).split("/")[-1]


def _order(report: dict) -> tuple[list[str], list[str]]:
    conds, fes, _ = stats.study_grid(report)
    rank = {"clean": 0, "in_distribution": 1, "ood": 2, "unknown": 3}
    conds = sorted(conds, key=lambda c: (rank[stats.condition_kind(c)], conds.index(c)))
    return conds, fes


def _row_map(report: dict) -> dict[tuple[str, str], dict]:
    return {(r["condition"], r["front_end"]): r for r in report.get("rows") or []}


def degraded_sensor(name: str) -> str | None:
    """The one sensor an OOD condition or schedule degrades (``"rgb"`` / ``"depth"``), else None.

    In-simulation fog beyond the training levels degrades RGB only (depth is geometric); a corruption degrades
    its modality; training stages (fog 0 / 50) degrade nothing."""
    hit: set[str] = set()
    for _, c in cond_lib.stages(name):
        if c.fog not in TRAIN_FOGS:
            hit.add("rgb")
        if c.corruption is not None:
            hit.add(c.modality)
    return hit.pop() if len(hit) == 1 else None


DEGRADATION_SHARE = 0.9
"""Graceful degradation: success at least this fraction of the better single expert's under a one-sensor failure."""


def degradation_rows(report: dict, subject: str, reference: str = catalog.HEADLINE) -> list[dict]:
    """Per OOD condition that degrades one sensor: success of each single expert, ``reference`` and ``subject``,
    and whether ``subject`` reaches ``DEGRADATION_SHARE`` of the better single expert and ``reference``.
    Empty unless the study has ``rgb``, ``depth``, ``subject`` and ``reference``."""
    conds, fes = _order(report)
    if not {"rgb", "depth", subject, reference} <= set(fes) or subject == reference:
        return []
    rows = _row_map(report)
    out = []
    for cond in conds:
        sensor = degraded_sensor(cond) if stats.condition_kind(cond) == "ood" else None
        rate = {fe: rows[(cond, fe)]["success_rate"] for fe in ("rgb", "depth", subject, reference)
                if (cond, fe) in rows}
        if sensor is None or len(rate) < 4:
            continue
        best = max(rate["rgb"], rate["depth"])
        out.append({"condition": cond, "sensor": sensor, "rgb": rate["rgb"], "depth": rate["depth"],
                    "reference": rate[reference], "subject": rate[subject],
                    "share_of_best_single": rate[subject] / best if best > 0 else math.nan,
                    "meets_share": rate[subject] >= DEGRADATION_SHARE * best - 1e-12,
                    "meets_reference": rate[subject] >= rate[reference] - 1e-12})
    return out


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
               f"pools, the seeds being the unit. best_learned = {report.get('best_learned')} (the better of SSMA "
               f"and FuseNet on pooled OOD success).\n",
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


def environment_lines(env: dict) -> list[str]:
    """A recorded ``provenance.environment()`` as Markdown bullets: versions, CPU and its vector flags, the
    resolved perception backend, threads (what another machine must match to reproduce the episodes)."""
    versions = ", ".join(f"{k} {v}" for k, v in (env.get("versions") or {}).items())
    cpu = env.get("cpu") or {}
    return [f"- versions: {versions}",
            f"- CPU: {cpu.get('model')} ({cpu.get('machine')}); vector flags: {' '.join(cpu.get('vector_flags') or [])}; "
            f"torch kernels: {cpu.get('torch_capability')}; oneDNN: {cpu.get('onednn')}",
            f"- perception backend: {env.get('perception_backend')}; threads: {env.get('threads')}"]


# ---------------------------------------------------------------------- files
def write_csvs(report: dict, out: Path) -> None:
    """``results.csv`` (one row per pair) and ``comparisons.csv``."""
    fields = ["condition", "front_end", "kind", "episodes", "successes", "success_rate", "success_ci95_low",
              "success_ci95_high", "collision_rate", "mean_return", "reused", "reused_from"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for r in report.get("rows") or []:
            w.writerow([r["condition"], r["front_end"], r["kind"], r["episodes"], r["successes"], r["success_rate"],
                        r["success_ci95"][0], r["success_ci95"][1], r["collision_rate"], r["mean_return"],
                        int(r["reused"]), r["reused_from"] or ""])
    with open(out / "comparisons.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["a", "b", "scope", "n_seeds", "n_conditions", "diff", "diff_ci95_low", "diff_ci95_high", "ratio",
                    "ratio_ci95_low", "ratio_ci95_high", "p", "test"])
        for c in report.get("comparisons") or []:
            w.writerow([c["a"], c["b"], c["scope"], c["n"], c["n_conditions"], c["diff"], *c["diff_ci95"], c["ratio"],
                        *c["ratio_ci95"], c["p"], c["test"]])


def plot_heatmap(report: dict, path: Path) -> None:
    """Success as a condition x front-end heatmap, Wilson interval under each value, pooled OOD as the last row."""
    from uno_gym.plots import heatmap

    conds, fes = _order(report)
    rows = _row_map(report)
    names, values, labels = [], [], []
    for c in conds:
        names.append(c)
        values.append([rows[(c, fe)]["success_rate"] if (c, fe) in rows else np.nan for fe in fes])
        labels.append([f"{_f(r['success_rate'])}{REUSED_MARK if r['reused'] else ''}\n"
                       f"{_f(r['success_ci95'][0])}-{_f(r['success_ci95'][1])}" if (r := rows.get((c, fe))) else ""
                       for fe in fes])
    separators = []
    pooled = (report.get("pooled") or {}).get("ood")
    if pooled:
        separators.append(len(names))
        names.append("pooled OOD")
        values.append([pooled[fe]["success_rate"] if fe in pooled else np.nan for fe in fes])
        labels.append([f"{_f(pooled[fe]['success_rate'])}\n{_f(pooled[fe]['success_ci95'][0])}-"
                       f"{_f(pooled[fe]['success_ci95'][1])}" if fe in pooled else "" for fe in fes])
    note = f"cells: success rate, Wilson 95% interval below; {REUSED_MARK} reused (condition-independent) measurement"
    heatmap(names, fes, np.array(values, float), path, f"{_env_name(report)}: task success per condition and "
            f"front-end ({_episodes_line(report).split(',')[0]})", labels=labels, separators=separators, footnote=note)


def plot_forest(report: dict, path: Path) -> None:
    """Paired differences a - X with bootstrap 95% intervals: one panel per X, rows pooled OOD, clean, conditions."""
    from uno_gym.plots import forest

    comps = report.get("comparisons") or []
    if not comps:
        raise ValueError("no comparisons to plot")
    conds, _ = _order(report)
    scope_rank = {s: i for i, s in enumerate(["ood", "clean", *conds])}
    panels: dict[str, list[tuple[str, float, float, float]]] = {}
    for c in sorted(comps, key=lambda c: scope_rank.get(c["scope"], len(scope_rank))):
        title = c["b"] if c["b"] != stats.BEST_LEARNED else f"best_learned ({report.get('best_learned')})"
        panels.setdefault(title, []).append((c["scope"], c["diff"], *c["diff_ci95"]))
    panels = dict(sorted(panels.items(), key=lambda kv: not kv[0].startswith(stats.BEST_LEARNED)))  # headline first
    a = report.get("comparisons_a", catalog.HEADLINE)
    forest(panels, path, f"{_env_name(report)}: paired success difference {a} - X (bootstrap 95% CI; filled: "
           "excludes 0)", xlabel=f"success({a}) - success(X)")


def write_report(results: dict, out_dir: Path, a: str = catalog.HEADLINE, n_boot: int = stats.N_BOOT, seed: int = 0) -> None:
    """Write results.json (+ comparisons), results.csv, comparisons.csv, results.md and the plots to ``out_dir``.

    Never raises for a reporting failure: each step logs a warning and the others still run (``results`` is
    not modified).
    """
    _write(results, Path(out_dir), a, n_boot, seed)


def _write(results: dict, out: Path, a: str, n_boot: int, seed: int) -> dict[str, Any]:
    """``write_report``'s work; returns the report it wrote."""
    out.mkdir(parents=True, exist_ok=True)
    report = _guard("statistics", lambda: build_report(results, a=a, n_boot=n_boot, seed=seed), dict(results))
    _guard("results.json", lambda: write_json_atomic(out / "results.json", _jsonable(report), newline=True,
                                                      allow_nan=False))
    _guard("CSV tables", lambda: write_csvs(report, out))
    _guard("results.md", lambda: (out / "results.md").write_text(render_markdown(report)))
    _guard("success heatmap", lambda: plot_heatmap(report, out / "success_heatmap.png"))
    if report.get("comparisons"):  # a study without the subject (e.g. choose-link's candidates) has none to plot
        _guard("forest plot", lambda: plot_forest(report, out / "forest.png"))
    return report


# ---------------------------------------------------------------------- README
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


def update_readme(readme: Path, env_name: str, section: str, block: str | None = None) -> None:
    """Replace the text between the markers of ``block`` (default ``study:<env_name>``) in ``readme``."""
    replace_block(readme, block or f"study:{env_name}", section)


# ---------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym study report``."""
    p.add_argument("results_dir", type=Path, help="directory holding the study's results.json")
    p.add_argument("--readme", type=Path, default=None, help="also rewrite this README's generated study block")
    p.add_argument("--block", default=None,
                   help="README block to rewrite (default study:<Env-vN>; e.g. study:Drive-v0-clean for a second run)")
    p.add_argument("--a", default=catalog.HEADLINE, help="front-end compared against every other one")
    p.add_argument("--n-boot", type=int, default=stats.N_BOOT, help="paired-bootstrap resamples")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--protocol", type=Path, default=None,
                   help="evaluate this protocol's declared endpoints (default: the protocol recorded in the results)")


def _load_study_plugins(results: dict) -> None:
    """Import the plugins the study ran with (its ``plugins`` record), so its plugin conditions resolve as they did
    then; ValueError naming the missing files if a condition needs one."""
    from uno_gym.plugins import load_recorded_plugins

    missing = load_recorded_plugins(results.get("plugins"))
    if not missing:
        return
    unknown = []
    for name in results.get("config", {}).get("conditions", ()):
        try:
            cond_lib.stages(name)
        except ValueError:
            unknown.append(name)
    if unknown:
        raise ValueError(f"conditions {unknown} come from plugins {missing} that the study ran with and that are "
                         "not found from here; run from the directory the study ran in, or pass --plugins PATH")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym study report``."""
    path = Path(args.results_dir) / "results.json"
    if not path.is_file():
        raise ValueError(f"no results.json in {args.results_dir}; give the directory `uno-gym evaluate --out` wrote")
    if args.n_boot < 1:
        raise ValueError(f"--n-boot must be positive, got {args.n_boot}")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(results, dict) or not isinstance(results.get("pairs"), dict):
        raise ValueError(f"{path} has no 'pairs' mapping: not a study's results.json")
    stats.check_seeds(results)
    _load_study_plugins(results)
    _, fes, _ = stats.study_grid(results)
    if args.a not in fes:
        raise ValueError(f"--a {args.a!r} is not in the results; valid: {fes}")
    if args.readme is not None and not Path(args.readme).is_file():
        raise ValueError(f"no README at {args.readme}")
    report = _write(results, Path(args.results_dir), args.a, args.n_boot, args.seed)
    from .endpoints import write_endpoints

    if (ev := write_endpoints(results, Path(args.results_dir), args.protocol)) is not None:
        print(f"protocol {ev['protocol']}: {sum(r['met'] for r in ev['endpoints'])} of {len(ev['endpoints'])} declared "
              f"endpoints met; wrote {args.results_dir}/endpoints.md")
    print("environment of the run:" if results.get("environment") else "environment of the run: not recorded")
    for line in environment_lines(results.get("environment") or {}) if results.get("environment") else ():
        print(" ", line)
    if args.readme is not None:
        update_readme(args.readme, _env_name(report),
                      readme_section(report, args.results_dir, args.readme, args.block), block=args.block)
        print(f"updated {args.readme}")
    print(f"wrote {args.results_dir}/results.md")
    return 0
