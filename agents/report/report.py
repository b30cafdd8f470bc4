"""Regenerate a study's tables and figures from its results.json, and the README section made from them.

``uno-gym study report RESULTS_DIR`` reads ``RESULTS_DIR/results.json`` (written by ``uno-gym evaluate``) and
writes, next to it: ``results.json`` with ``comparisons`` (paired UNO++-vs-X statistics, see
``uno_gym.agents.report.stats``), ``pooled`` and ``best_learned`` added; ``results.csv`` (one row per
(condition, front-end)); ``comparisons.csv``; ``results.md``; ``success_heatmap.png`` (condition x
front-end, values in the cells) and ``forest.png`` (paired differences with 95% intervals). With
``--readme README.md`` it also rewrites the README block between ``<!-- study:<Env-vN>:start -->`` and
``<!-- study:<Env-vN>:end -->``, so the README's study tables are never typed by hand.

Every step is guarded: a failing table or plot logs a warning and the others are still written. The work is split by
job: the numbers in ``report_build``, the text in ``report_markdown``, the figures in ``report_figures``; this module
writes the files, runs the command and re-exports their public names.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.agents.report import stats
from uno_gym.agents.report.report_build import (
    DEGRADATION_SHARE,
    _env_name,
    _guard,
    _jsonable,
    build_report,
    degradation_rows,
    log,
    pair_rows,
)
from uno_gym.agents.report.report_figures import plot_forest, plot_heatmap
from uno_gym.agents.report.report_markdown import (
    PAIRING_NOTE,
    REUSED_MARK,
    SUMMARY_LINES,
    comparison_table,
    counting_notes,
    degradation_table,
    environment_lines,
    readme_markers,
    readme_section,
    render_markdown,
    success_table,
    summary_lines,
)
from uno_gym.provenance import write_json_atomic
from uno_gym.readme import replace_block

__all__ = ["DEGRADATION_SHARE", "PAIRING_NOTE", "REUSED_MARK", "SUMMARY_LINES", "add_arguments", "build_report",
           "comparison_table", "counting_notes", "degradation_rows", "degradation_table",
           "environment_lines", "log", "pair_rows", "plot_forest", "plot_heatmap", "readme_markers", "readme_section",
           "render_markdown", "run", "success_table", "summary_lines", "update_readme", "write_csvs", "write_report"]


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


def update_readme(readme: Path, env_name: str, section: str, block: str | None = None) -> None:
    """Replace the text between the markers of ``block`` (default ``study:<env_name>``) in ``readme``."""
    replace_block(readme, block or f"study:{env_name}", section)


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
    from uno_gym.agents.benchmark.endpoints import write_endpoints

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
