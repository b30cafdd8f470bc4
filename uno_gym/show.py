"""Write a picture of an environment: clean vs degraded RGB, depth and ground-truth segmentation.

Example: ``uno-gym inspect show uno_gym/Drive-v0 --condition snow --severity 3 --out snow.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from uno_gym.options import add_env, add_frames, add_out


def colorize(seg: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Class-id map (H, W) -> RGB image using the environment's class colour table."""
    return colors[np.clip(seg, 0, len(colors) - 1)]


def render_grid(env_id: str, condition: str, severity: int, seed: int = 0, steps: int = 20,
                width: int = 128, height: int = 128) -> tuple[list[np.ndarray], list[np.ndarray], object]:
    """Run the autopilot ``steps`` steps in a clean and a degraded copy of the same scene and return
    the rows [rgb, depth, segmentation] for each, plus the unwrapped env (for class names)."""
    import gymnasium as gym

    import uno_gym  # noqa: F401  (registers the environments)

    rows = []
    env = None
    for cond in ("fog_0", condition):
        env = gym.make(env_id, condition=cond, severity=severity, width=width, height=height)
        obs, info = env.reset(seed=seed)
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(env.unwrapped.autopilot())
            if term or trunc:
                break
        rows.append([obs["rgb"], obs["depth"][..., 0], colorize(info["segmentation"], env.unwrapped.class_colors)])
        env.close()
    return rows[0], rows[1], env.unwrapped


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_env(p)
    p.add_argument("--condition", default="fog_100", help="condition name (paper grid or any corruption)")
    p.add_argument("--severity", type=int, default=3, help="corruption severity 1..5")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    add_frames(p, 128)
    add_out(p, "output folder for ENV_CONDITION_sSEVERITY.png", default="results/show")


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    clean, degraded, env = render_grid(args.env_id, args.condition, args.severity, args.seed, width=args.width,
                                         height=args.height)
    fig, axes = plt.subplots(2, 3, figsize=(9, 6.4))
    for r, (label, row) in enumerate((("clean (fog_0)", clean), (args.condition, degraded))):
        for c, (title, img) in enumerate(zip(("RGB", "depth (m)", "segmentation"), row)):
            ax = axes[r, c]
            im = ax.imshow(img, cmap="viridis_r" if c == 1 else None, vmin=0 if c == 1 else None,
                           vmax=env.max_depth if c == 1 else None)
            if c == 1:
                fig.colorbar(im, ax=ax, fraction=0.046)
            ax.set_title(f"{title} — {label}", fontsize=9)
            ax.axis("off")
    handles = [Patch(color=np.asarray(col) / 255, label=n) for n, col in zip(env.class_names, env.class_colors)]
    fig.legend(handles=handles, loc="lower center", ncol=min(5, len(handles)), fontsize=8)
    fig.suptitle(f"{args.env_id}: clean vs {args.condition} (severity {args.severity})")
    fig.tight_layout(rect=(0, 0.08, 1, 0.96))
    out = Path(args.out) / f"{args.env_id.split('/')[-1]}_{args.condition}_s{args.severity}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0
