"""Deviation-ratio statistics from the deployment distribution: the frames the shipped policy sees in the loop.

UNO's δ compares each image's uncertainty with its in-distribution mean and spread. Fitted on the perception
validation split (frames of a noisy autopilot), they do not describe the frames a policy meets when it drives
(``uno-gym diagnose``: a healthy depth sensor got δ 0.81 in clean episodes). This job rolls out the shipped
policy on the policy-validation seed block (never a study seed) under the training conditions only (fog 0
and 50), each episode driven by the next front-end of a mix (so the states are those any of them visits),
and fits the same statistics on those frames: ``calibration_loop.json`` beside the weights, used by the
``-cl`` front-ends.

``uno-gym calibrate-loop uno_gym/Drive-v0 --seeds 500-547 --out uno_gym/weights/drive``
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.cli import comma_list

FILE = "calibration_loop.json"
DEFAULT_MIX = ("oracle", "uno++", "uno", "ssma", "fusenet", "softmult", "noisyor", "rgb", "depth")
"""Front-ends that drive the calibration episodes, in rotation."""


def collect_loop_frames(env_id: str, seeds: list[int], front_ends: tuple[str, ...], stride: int,
                        progress: bool = True) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """RGB and depth frames every ``stride`` steps of the shipped policy's episodes; episode k runs seed k under
    the training condition k mod 2 (fog 0, fog 50), driven by front-end k mod len(front_ends)."""
    from uno_gym import conditions as cond_lib
    from uno_gym.agents.policy.load import load_policy

    from .diagnose import recorded_env
    from .run import policy_path

    policy = load_policy(policy_path(env_id))
    train = [c.name for c in cond_lib.TRAIN_CONDITIONS]
    envs: dict[str, object] = {}
    rgb, depth, episodes = [], [], []
    for k, seed in enumerate(tqdm(seeds, desc="calibrate-loop", unit="episode", disable=not progress)):
        fe, cond = front_ends[k % len(front_ends)], train[k % len(train)]
        env = envs.setdefault(fe, recorded_env(env_id, fe))
        obs, _ = env.reset(seed=seed, options={"condition": cond})
        step = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, term, trunc, _ = env.step(action)
            step += 1
            if step % stride == 0:
                rgb.append(env.env.last["rgb"].copy())
                depth.append(env.env.last["depth"].copy())
            if term or trunc:
                break
        episodes.append({"seed": seed, "front_end": fe, "condition": cond, "steps": step})
    for env in envs.values():
        env.close()
    return np.stack(rgb), np.stack(depth), episodes


def fit_loop_calibration(env_id: str, rgb: np.ndarray, depth: np.ndarray):
    """``CalibrationStats`` of every metric UNO uses, per expert, on in-loop frames."""
    import torch

    from uno_gym.perception.weights import load_models, shipped_dir
    from uno_gym.preprocess import to_tensors
    from uno_gym.uncertainty import CalibrationStats
    from uno_gym.uno import per_image_metrics

    models, manifest = load_models(shipped_dir(env_id))
    max_depth = float(manifest["max_depth"])

    def batches():
        with torch.no_grad():
            for i in range(0, len(rgb), 50):
                r, d = to_tensors(rgb[i : i + 50], depth[i : i + 50].astype(np.float32), max_depth)
                yield {e: per_image_metrics(models[e], models[f"tempnet_{e}"], x, ("entropy", "temperature"))
                       for e, x in (("rgb", r), ("depth", d))}

    return CalibrationStats.fit(batches(), num_classes=len(manifest["class_names"]))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate-loop``."""
    block = catalog.seed_block("policy_validation")
    p.add_argument("env_id", help="environment id")
    p.add_argument("--seeds", default=f"{block.start}-{block.start + 47}",
                   help=f"episode seeds A-B, inside the policy-validation block {block.start}..{block.stop - 1}")
    p.add_argument("--front-ends", default=",".join(DEFAULT_MIX), help="front-ends driving the episodes, in rotation")
    p.add_argument("--stride", type=int, default=4, help="keep every N-th frame")
    p.add_argument("--out", required=True, help=f"weights directory to write {FILE} into")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate-loop``."""
    entry = catalog.env_entry(args.env_id)
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    block = catalog.seed_block("policy_validation")
    if any(s not in block for s in seeds):
        raise ValueError(f"calibration seeds must lie in the policy-validation block {block.start}..{block.stop - 1}")
    if args.stride < 1:
        raise ValueError(f"--stride must be positive, got {args.stride}")
    fes = tuple(catalog.front_end(f).name for f in comma_list(args.front_ends, DEFAULT_MIX))
    rgb, depth, episodes = collect_loop_frames(entry.id, seeds, fes, args.stride)
    stats = fit_loop_calibration(entry.id, rgb, depth)
    out = Path(args.out)
    data = stats.to_dict()
    data["source"] = {"command": "uno-gym " + shlex.join(sys.argv[1:]) if sys.argv[1:] else "calibrate_loop",
                      "env_id": entry.id, "seeds": [seeds[0], seeds[-1]], "stride": args.stride,
                      "front_ends": list(fes), "frames": int(len(rgb)), "episodes": episodes}
    (out / FILE).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    manifest_path = out / "manifest.json"
    if manifest_path.is_file():  # the weights' manifest records its hash, as for every shipped file
        from uno_gym.provenance import sha256_file

        manifest = json.loads(manifest_path.read_text())
        manifest.setdefault("sha256", {})[FILE] = sha256_file(out / FILE)
        manifest["loop_calibration"] = data["source"]["command"]
        manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"wrote {out / FILE}: {len(rgb)} frames from {len(episodes)} episodes")
    for e in stats.experts:
        print(e, {m: f"{stats.mean[e][m]:.4f} ± {stats.std[e][m]:.4f}" for m in stats.metrics(e)})
    return 0
