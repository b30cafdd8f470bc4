"""A study's figures: the success heatmap and the forest plot of paired differences.

Part of ``uno_gym.agents.report.report``, which re-exports the public names.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uno_gym import catalog
from uno_gym.agents.report import stats
from uno_gym.agents.report.report_build import _env_name, _order, _row_map
from uno_gym.agents.report.report_markdown import REUSED_MARK, _episodes_line, _f

__all__ = ["plot_forest", "plot_heatmap"]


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
