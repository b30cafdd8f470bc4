"""Figures of the perception study: mIoU bars, a qualitative grid (paper Fig. 1), temperature maps (Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from uno_gym import catalog  # noqa: E402
from uno_gym import conditions as cond_lib  # noqa: E402
from uno_gym.plots import grouped_bars  # noqa: E402
from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor  # noqa: E402

QUALITATIVE_CONDITIONS = ("fog_100", "snow", "impulse_noise", "brightness", "depth_shot_noise")


def bar_chart(results: dict, path: Path) -> None:
    """Grouped bars: mIoU per condition for the main methods."""
    conds = results["conditions"]
    shown = [m for m in catalog.summary_front_ends() if m in results["miou"][conds[0]]]
    grouped_bars(conds, {m: [results["miou"][c][m] for c in conds] for m in shown}, path, "mean IoU (%)",
                 f"{results['env_id']}: segmentation under the paper grid")


def qualitative_grid(ev, test: dict, meta, path: Path, seed: int = 0, index: int = 7) -> None:
    """Rows of conditions: degraded RGB, degraded depth, ground truth, SSMA, UNO++ (like the paper's Fig. 1)."""
    from .frames import condition_frames

    colors = np.asarray(meta.class_colors, np.uint8)
    conds = [c for c in QUALITATIVE_CONDITIONS if c in cond_lib.names()]
    fig, axes = plt.subplots(len(conds), 5, figsize=(9, 1.9 * len(conds)))
    for r, name in enumerate(conds):
        rgb, depth, seg = condition_frames(test, cond_lib.resolve(name), meta.max_depth, seed)
        i = min(index, len(seg) - 1)
        t_rgb, t_depth = rgb_to_tensor(rgb[i : i + 1]), depth_to_tensor(depth[i : i + 1], meta.max_depth)
        preds, _ = ev.batch(t_rgb, t_depth)
        panels = [rgb[i], depth[i, ..., 0], colors[seg[i]], colors[preds["ssma"][0].numpy()],
                  colors[preds[catalog.HEADLINE][0].numpy()]]
        for c, (img, title) in enumerate(zip(panels, ("input RGB", "input depth", "ground truth", "SSMA", "UNO++"))):
            ax = axes[r, c]
            ax.imshow(img, cmap="viridis_r" if c == 1 else None)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=9)
            if c == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@torch.no_grad()
def temperature_maps(models: dict, test: dict, meta, path: Path, state: int | None = None) -> None:
    """One scene at fog 0 / 50 / 100: RGB and the RGB TempNet's temperature map (darker = less confident)."""
    ids = test["state_id"]
    fogs = (0.0, 50.0, 100.0)
    states = [s for s in np.unique(ids) if all(((ids == s) & (test["fog"] == f)).any() for f in fogs)]
    if not states:
        return
    s = states[min(len(states) - 1, 5)] if state is None else state
    fig, axes = plt.subplots(2, 3, figsize=(7.5, 5))
    tmaps = []
    for f in fogs:
        k = int(np.flatnonzero((ids == s) & (test["fog"] == f))[0])
        tmaps.append((test["rgb"][k], models["tempnet_rgb"](rgb_to_tensor(test["rgb"][k : k + 1]))[0, 0].numpy()))
    vmax = max(t.max() for _, t in tmaps)
    for c, (f, (rgb, t)) in enumerate(zip(fogs, tmaps)):
        axes[0, c].imshow(rgb)
        axes[0, c].set_title(f"fog {f:g}", fontsize=9)
        im = axes[1, c].imshow(t, cmap="gray", vmin=0, vmax=vmax)
        axes[1, c].set_title(f"temperature (mean {t.mean():.2f})", fontsize=9)
        for ax in axes[:, c]:
            ax.axis("off")
    fig.colorbar(im, ax=axes[1, :].tolist(), fraction=0.03)
    fig.suptitle("TempNet (RGB) under in-simulation fog")
    fig.savefig(path, dpi=110)
    plt.close(fig)
