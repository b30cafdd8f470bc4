"""Shared plotting (matplotlib, Agg): grouped bars, an annotated heatmap and a forest plot of paired differences."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def error_bars(values: Sequence[float], low: Sequence[float], high: Sequence[float]) -> np.ndarray:
    """(2, n) non-negative error-bar lengths for ``values`` with interval ``[low, high]`` (clipped at 0; NaN -> 0).

    Intervals that miss their value by rounding (a Wilson bound of 0.9999999999999999 for 4/4) would give
    matplotlib a negative ``yerr``, which it refuses.
    """
    v, lo, hi = (np.asarray(a, float) for a in (values, low, high))
    err = np.stack([v - lo, hi - v])
    return np.clip(np.nan_to_num(err, nan=0.0), 0.0, None)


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
            yerr = error_bars(v, *intervals[name])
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


def heatmap(rows: Sequence[str], cols: Sequence[str], values: np.ndarray, path: str | Path, title: str,
            labels: Sequence[Sequence[str]] | None = None, separators: Sequence[int] = (), colorbar: str = "success rate",
            vmin: float = 0.0, vmax: float = 1.0, footnote: str | None = None) -> None:
    """Rows x columns of ``values`` (NaN: blank) coloured red -> green, each cell's ``labels[i][j]`` written in it.

    ``separators``: row indices above which a thick line is drawn (e.g. before a pooled row).
    """
    v = np.asarray(values, float)
    if v.shape != (len(rows), len(cols)):
        raise ValueError(f"values must be {len(rows)} x {len(cols)}, got {v.shape}")
    if labels is None:
        labels = [["" if np.isnan(x) else f"{x:.2f}" for x in row] for row in v]
    fig, ax = plt.subplots(figsize=(1.5 + 0.95 * len(cols), 1.2 + 0.42 * len(rows)))
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="#eeeeee")
    im = ax.imshow(np.ma.masked_invalid(v), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(cols)):
            if labels[i][j]:
                x = v[i, j]
                dark = not np.isnan(x) and (x - vmin) / max(vmax - vmin, 1e-12) < 0.2
                ax.text(j, i, labels[i][j], ha="center", va="center", fontsize=7.5,
                        color="white" if dark else "black")
    for s in separators:
        ax.axhline(s - 0.5, color="black", linewidth=2)
    ax.set_xticks(np.arange(len(cols)), cols, rotation=30, ha="right", fontsize=9)
    ax.set_yticks(np.arange(len(rows)), rows, fontsize=9)
    ax.tick_params(length=0)
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label=colorbar)
    if footnote:
        fig.text(0.01, 0.005, footnote, fontsize=7, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.03 if footnote else 0, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def forest(panels: Mapping[str, Sequence[tuple[str, float, float, float]]], path: str | Path, title: str,
           xlabel: str = "difference", ncols: int = 4, bold_rows: Sequence[str] = ("ood", "clean")) -> None:
    """Forest plot: one panel per key of ``panels``, one row per (label, estimate, low, high), a line at 0.

    A row whose interval excludes 0 is drawn filled (blue above 0, red below); others hollow grey.
    Rows named in ``bold_rows`` get bold labels. Panels share the x axis and the row order of the first.
    """
    names = list(panels)
    if not names:
        raise ValueError("forest needs at least one panel")
    row_labels = list(dict.fromkeys(r[0] for p in names for r in panels[p]))
    ncols = max(1, min(ncols, len(names)))
    nrows = -(-len(names) // ncols)
    fig, axes = plt.subplots(nrows, ncols, sharex=True, squeeze=False,
                             figsize=(2.6 * ncols + 1.3, 0.8 + 0.24 * len(row_labels) * nrows))
    lows = [r[2] for p in names for r in panels[p] if np.isfinite(r[2])]
    highs = [r[3] for p in names for r in panels[p] if np.isfinite(r[3])]
    lim = max([1e-3, *np.abs(lows), *np.abs(highs)]) * 1.08
    y_of = {lab: i for i, lab in enumerate(row_labels)}
    for k, ax in enumerate(axes.flat):
        if k >= len(names):
            ax.axis("off")
            continue
        ax.axvline(0.0, color="black", linewidth=0.8)
        pooled = [y_of[lab] for lab in bold_rows if lab in y_of]
        if pooled and max(pooled) < len(row_labels) - 1:
            ax.axhline(max(pooled) + 0.5, color="black", linewidth=0.6, linestyle=":")
        for lab, est, lo, hi in panels[names[k]]:
            y = y_of[lab]
            sig = lo > 0 or hi < 0
            color = ("tab:blue" if est > 0 else "tab:red") if sig else "grey"
            ax.plot([lo, hi], [y, y], color=color, linewidth=1.6 if lab in bold_rows else 1.0)
            ax.plot([est], [y], "o", color=color, markersize=4.5 if lab in bold_rows else 3.5,
                    markerfacecolor=color if sig else "white")
        ax.set_ylim(len(row_labels) - 0.5, -0.5)
        ax.set_xlim(-lim, lim)
        ax.set_title(names[k], fontsize=9)
        ax.grid(axis="x", alpha=0.3)
        if k % ncols == 0:
            ax.set_yticks(np.arange(len(row_labels)), row_labels, fontsize=8)
            for t in ax.get_yticklabels():
                if t.get_text() in bold_rows:
                    t.set_fontweight("bold")
        else:
            ax.set_yticks(np.arange(len(row_labels)), [""] * len(row_labels))
        if k // ncols == nrows - 1 or k + ncols >= len(names):
            ax.set_xlabel(xlabel, fontsize=8)
            ax.tick_params(axis="x", labelbottom=True, labelsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
