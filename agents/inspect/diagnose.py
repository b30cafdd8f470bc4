"""Why a fused front-end fails in the loop: per-step deviation ratios, the fused map against ground truth, and
the classes the policy misreads; and how in-loop uncertainty compares with the calibration frames.

``uno-gym inspect diagnose uno_gym/Drive-v0 --conditions blackout,fog_100 --front-ends uno++,uno,depth --seeds 1000-1009``
writes ``diagnosis.json``, ``diagnosis.md`` (tables) and ``failing_episode.png`` (the first failing episode of
the first front-end: δ per expert per step, and snapshots of the input, ground truth and fused map) to ``--out``.
Seeds default to the development block (1000+), never the confirmatory one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.agents.engine.rollout import recorded_env, rollout_frames
from uno_gym.options import add_env, add_out, add_seeds, comma_list
from uno_gym.perception.metrics import confusion as confusion_counts
from uno_gym.perception.metrics import iou_per_class
from uno_gym.provenance import write_json_atomic

SNAPSHOTS = 4
"""Snapshot columns in the figure."""


def _mode_downsample(seg: np.ndarray, size: int, num_classes: int) -> np.ndarray:
    """Ground-truth ids (H, W) -> (size, size) by the wrapper's rule: area-average the one-hot map, argmax."""
    onehot = np.eye(num_classes, dtype=np.float32)[seg].transpose(2, 0, 1)[None]
    from uno_gym.wrappers import area_downsample

    return area_downsample(onehot, (size, size))[0].argmax(0)


def run_diagnosed_episode(env: Any, policy: Any, condition: str, seed: int, keep_frames: bool = False) -> dict:
    """One episode of a ``recorded_env`` (ground truth rendered): per-step δ, confusion, outcome, raw frames."""
    obs, info = env.reset(seed=seed, options={"condition": condition})
    base = env.unwrapped
    c = len(base.class_names)
    size = obs["semantic"].shape[-1]
    confusion = np.zeros((c, c), np.int64)
    deltas: list[dict[str, float]] = []
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    steps = 0
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        steps += 1
        gt = _mode_downsample(info["segmentation"], size, c)
        pred = obs["semantic"].argmax(0)
        confusion += confusion_counts(pred, gt, c)
        deltas.append(dict(info.get("deviation", {})))
        if keep_frames:
            raw = env.env.last
            frames.append((raw["rgb"].copy(), raw["depth"].copy(), gt, pred))
        if term or trunc:
            break
    return {"condition": condition, "seed": seed, "steps": steps, "success": bool(info.get("is_success")),
            "collision": bool(info.get("collision")), "offroad": bool(info.get("offroad", False)),
            "deltas": deltas, "confusion": confusion, "frames": frames}


def misreads(confusion: np.ndarray, class_names: tuple[str, ...], top: int = 3) -> list[tuple[str, str, float]]:
    """The largest off-diagonal shares: (true class, read as, share of that class's pixels)."""
    rows = confusion.sum(1, keepdims=True).clip(min=1)
    share = confusion / rows
    np.fill_diagonal(share, 0.0)
    order = np.argsort(share, axis=None)[::-1][:top]
    return [(class_names[i], class_names[j], float(share[i, j])) for i, j in zip(*np.unravel_index(order, share.shape))]


def calibration_table(env_id: str, in_loop: dict[str, dict[str, np.ndarray]],
                      split: dict[str, dict[str, np.ndarray]]) -> list[dict]:
    """Per expert and metric: the calibration μ ± σ, and the mean and share beyond the in-distribution band of
    the in-loop frames and of the validation split's fog-0 frames."""
    from uno_gym.perception.weights import shipped_dir

    cal = json.loads((shipped_dir(env_id) / "calibration.json").read_text())["experts"]
    rows = []
    for expert, metric in sorted((e, m) for e in in_loop for m in in_loop[e]):
        mu, sd = cal[expert][metric]["mean"], cal[expert][metric]["std"]

        def beyond(v, mu=mu, sd=sd, metric=metric):  # δ < 1 starts beyond μ + σ (μ - σ for the temperature)
            return float(np.mean(v < mu - sd)) if metric == "temperature" else float(np.mean(v > mu + sd))

        rows.append({"expert": expert, "metric": metric, "calibration_mean": mu, "calibration_std": sd,
                     "in_loop_mean": float(in_loop[expert][metric].mean()),
                     "in_loop_beyond": beyond(in_loop[expert][metric]),
                     "split_mean": float(split[expert][metric].mean()), "split_beyond": beyond(split[expert][metric])})
    return rows


def plot_episode(ep: dict, class_colors: np.ndarray, path: Path, title: str) -> None:
    """δ per expert over the steps of one episode, and snapshots: RGB, depth, ground truth, fused map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.linspace(0, len(ep["frames"]) - 1, SNAPSHOTS).astype(int)
    fig = plt.figure(figsize=(2.2 * SNAPSHOTS, 11))
    ax = fig.add_subplot(5, 1, 1)
    for k in sorted({k for d in ep["deltas"] for k in d}):
        ax.plot([d.get(k, np.nan) for d in ep["deltas"]], label=f"δ {k}")
    for s in steps:
        ax.axvline(s, color="0.8", lw=0.8)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("step")
    ax.legend(loc="lower left", fontsize=7, ncol=3)
    ax.set_title(title, fontsize=9)
    for col, s in enumerate(steps):
        rgb, depth, gt, pred = ep["frames"][s]
        for row, (img, name) in enumerate(((rgb, "input RGB"), (depth[..., 0], "input depth"),
                                           (class_colors[gt], "ground truth"), (class_colors[pred], "fused map"))):
            a = fig.add_subplot(5, SNAPSHOTS, SNAPSHOTS * (row + 1) + col + 1)
            a.imshow(img, cmap="gray" if img.ndim == 2 else None)
            a.set_xticks([])
            a.set_yticks([])
            if col == 0:
                a.set_ylabel(name, fontsize=8)
            if row == 0:
                a.set_title(f"step {s}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym inspect diagnose``."""
    add_env(p)
    p.add_argument("--conditions", default="blackout,fog_100", help="comma-separated conditions")
    p.add_argument("--front-ends", default="uno++,uno,depth", help="comma-separated front-ends (the first is drawn)")
    add_seeds(p, range(1000, 1010), "episode seeds, A-B inclusive (development block)")
    p.add_argument("--data", required=True, help="dataset directory with the val split (uno-gym perception collect)")
    add_out(p, "output directory (default results/diagnosis/<env>)")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym inspect diagnose``."""
    import gymnasium as gym

    from uno_gym import conditions as cond_lib
    from uno_gym.agents.engine.run import policy_path
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.wrappers import PerceptionObservation

    entry = catalog.env_entry(args.env_id)
    seeds = catalog.seed_block("development_study").parse(args.seeds)
    conds = [cond_lib.check_name(c) for c in comma_list(args.conditions, ())]
    fes = [catalog.front_end(f).name for f in comma_list(args.front_ends, ())]
    out = Path(args.out or f"results/diagnosis/{entry.id.split('/')[-1]}")
    out.mkdir(parents=True, exist_ok=True)
    policy = load_policy(policy_path(entry.id))
    classes = None
    rows: list[dict[str, Any]] = []
    drawn = None
    for fe in fes:
        env = PerceptionObservation(gym.make(entry.id), fe, (32, 32))
        classes = tuple(env.unwrapped.class_names)
        for cond in conds:
            conf = np.zeros((len(classes), len(classes)), np.int64)
            eps = []
            for s in tqdm(seeds, desc=f"{fe} {cond}", unit="episode"):
                ep = run_diagnosed_episode(env, policy, cond, s)
                conf += ep["confusion"]
                eps.append(ep)
                if drawn is None and fe == fes[0] and not ep["success"]:
                    drawn = (fe, cond, s)
            dev_means = {k: float(np.mean([d.get(k, np.nan) for ep in eps for d in ep["deltas"]]))
                         for k in sorted({k for ep in eps for d in ep["deltas"] for k in d})}
            rows.append({"front_end": fe, "condition": cond, "episodes": len(eps),
                         "successes": sum(e["success"] for e in eps), "offroad": sum(e["offroad"] for e in eps),
                         "collisions": sum(e["collision"] for e in eps), "mean_deviation": dev_means,
                         "class_iou": dict(zip(classes, [None if np.isnan(v) else round(float(v), 4)
                                                         for v in iou_per_class(conf)])),
                         "misreads": misreads(conf, classes)})
        env.close()
    if drawn is not None:
        fe, cond, s = drawn
        env = recorded_env(entry.id, fe)
        ep = run_diagnosed_episode(env, policy, cond, s, keep_frames=True)
        colors = np.asarray(env.unwrapped.class_colors, np.float32)
        colors = colors / 255.0 if colors.max() > 1 else colors
        plot_episode(ep, colors[:, :3], out / "failing_episode.png",
                     f"{entry.id} {fe} under {cond}, seed {s}: {'success' if ep['success'] else 'failure'} "
                     f"after {ep['steps']} steps{' (off road)' if ep['offroad'] else ''}")
        env.close()
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.expert_pass import expert_metrics
    from uno_gym.perception.weights import shipped_dir

    weights = shipped_dir(entry.id)
    rgb, depth, _ = rollout_frames(entry.id, policy, [(s, catalog.HEADLINE, "fog_0") for s in seeds[:3]],
                                   max_frames=600)
    in_loop = expert_metrics(weights, rgb, depth)
    val, _ = load_split(args.data, "val")
    sel = np.flatnonzero(val["fog"] == 0.0)
    split = expert_metrics(weights, val["rgb"][sel], val["depth"][sel].astype(np.float32))
    report = {"env_id": entry.id, "seeds": [seeds[0], seeds[-1]], "rows": rows, "drawn": drawn,
              "calibration": calibration_table(entry.id, in_loop, split), "in_loop_frames": int(len(rgb)),
              "split_frames": int(len(sel))}
    write_json_atomic(out / "diagnosis.json", report, newline=True)
    (out / "diagnosis.md").write_text(render(report))
    print((out / "diagnosis.md").read_text())
    return 0


def render(report: dict) -> str:
    """The tables of a diagnosis, as Markdown."""
    lines = [f"# In-loop diagnosis: {report['env_id']}, seeds {report['seeds'][0]}-{report['seeds'][1]}", "",
             "| condition | front-end | success | off-road | collisions | mean δ per expert | "
             "top misreads (true → read, share) |",
             "|---|---|---|---|---|---|---|"]
    for r in report["rows"]:
        dev = ", ".join(f"{k} {v:.2f}" for k, v in r["mean_deviation"].items()) or "-"
        mis = "; ".join(f"{a} → {b} {s:.2f}" for a, b, s in r["misreads"])
        lines.append(f"| {r['condition']} | {r['front_end']} | {r['successes']}/{r['episodes']} | {r['offroad']} | "
                     f"{r['collisions']} | {dev} | {mis} |")
    if report.get("calibration"):
        lines += ["", f"Clean (fog 0) per-image uncertainty: {report['in_loop_frames']} frames the policy sees (UNO++ "
                      f"driving) against the {report['split_frames']} fog-0 frames of the validation split, and the "
                      "calibration statistics (fitted on the validation split, fog 0 and 50). 'beyond': share of "
                      "frames past μ + σ (μ - σ for the temperature), where δ < 1 begins.", "",
                  "| expert | metric | calibration μ ± σ | in loop: mean | in loop: beyond | val split: mean | "
                  "val split: beyond |", "|---|---|---|---|---|---|---|"]
        for r in report["calibration"]:
            lines.append(f"| {r['expert']} | {r['metric']} | {r['calibration_mean']:.3f} ± {r['calibration_std']:.3f} | "
                         f"{r['in_loop_mean']:.3f} | {r['in_loop_beyond']:.2f} | {r['split_mean']:.3f} | "
                         f"{r['split_beyond']:.2f} |")
    return "\n".join(lines) + "\n"
