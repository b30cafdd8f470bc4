"""Shared plotting: grouped bar charts (one group per condition, one bar per method)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def grouped_bars(categories: Sequence[str], series: Mapping[str, Sequence[float]], path: str | Path, ylabel: str,
                 title: str, intervals: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
                 ylim: tuple[float, float] | None = None) -> None:
    """Bars of ``series[name][i]`` for each category ``i``; optional (low, high) ``intervals`` per series."""
    x = np.arange(len(categories))
    w = 0.8 / max(1, len(series))
    fig, ax = plt.subplots(figsize=(max(8, 1.0 * len(categories)), 4))
    for j, (name, values) in enumerate(series.items()):
        v = np.asarray(values, float)
        yerr = None
        if intervals and name in intervals:
            lo, hi = (np.asarray(a, float) for a in intervals[name])
            yerr = [v - lo, hi - v]
        ax.bar(x - 0.4 + w * (j + 0.5), v, w, label=name, yerr=yerr, capsize=1.5, error_kw={"elinewidth": 0.6})
    ax.set_xticks(x, categories, rotation=30, ha="right", fontsize=8)
    if ylim:
        ax.set_ylim(*ylim)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(ncol=len(series), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
