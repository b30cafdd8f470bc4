"""In-loop statistics of cross-modal consistency: how often the RGB and depth experts contradict each other.

The ``-gdc`` front-end (``uno++-gdc``; not in the paper) sharpens its relative link where the two experts
disagree far beyond what they do in distribution. That needs the in-distribution mean and spread of the
disagreement, fitted like every other deviation-ratio statistic on the deployment distribution: the
shipped policy's episodes under the training conditions (fog 0 / 50) on policy-validation seeds, replaying the
plan that ``uno-gym calibrate loop`` recorded in ``calibration_loop.json`` (same seeds, front-end mix and
stride). No study condition, seed or result enters. Writes ``consistency`` into that file.

``uno-gym calibrate consistency uno_gym/Drive-v0 --weights results/weights/drive --out results/weights/drive``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from uno_gym import catalog
from uno_gym.options import add_env, add_out, add_weights
from uno_gym.provenance import command_line, write_json_atomic

LINK = "consistency"
"""The link type whose statistic this job fits (``catalog.LINK_TYPES``; the statistic itself: ``uno_gym.links``)."""


def frame_disagreement(weights: Path, rgb: np.ndarray, depth: np.ndarray, batch: int = 50) -> np.ndarray:
    """Per frame, the link's statistic: the share of pixels where the RGB and depth experts' top classes differ
    (``expert_disagreement``)."""
    import torch

    from uno_gym.links import link_maths
    from uno_gym.perception.loader import EXPERT_INPUTS
    from uno_gym.perception.weights import load_models
    from uno_gym.preprocess import to_tensors

    statistic = link_maths(LINK).statistic

    models, manifest = load_models(weights)
    out: list[np.ndarray] = []
    with torch.no_grad():
        for i in range(0, len(rgb), batch):
            r, d = to_tensors(rgb[i : i + batch], depth[i : i + batch].astype(np.float32), float(manifest["max_depth"]))
            inputs = {"rgb": r, "depth": d}
            logits = torch.stack([models[n](inputs[m]) for n, m in EXPERT_INPUTS.items()])
            out.append(statistic(logits).numpy())
    return np.concatenate(out)


def fit_consistency(values: np.ndarray, num_classes: int):
    """``CalibrationStats`` of the link's statistic (``expert_disagreement``, stored under the key and metric its maths
    names: ``CONSISTENCY_KEY``, ``CONSISTENCY_METRIC``) from per-frame values."""
    import torch

    from uno_gym.links import link_maths
    from uno_gym.uncertainty import CalibrationStats

    maths = link_maths(LINK)
    return CalibrationStats.fit([{maths.key: {maths.metric: torch.from_numpy(np.asarray(values))}}],
                                num_classes=num_classes)


def write_consistency(weights: Path, stats, source: dict) -> Path:
    """Add ``consistency`` (and its source) to ``calibration_loop.json``; record the file's new sha256."""
    from uno_gym.agents.calibrate.loop import FILE, update_manifest_hash

    path = weights / FILE
    data = json.loads(path.read_text())
    data[catalog.link_type(LINK).statistics.key] = stats.to_dict()
    data["consistency_source"] = source
    write_json_atomic(path, data, sort_keys=True, newline=True)
    update_manifest_hash(weights, path, command=source.get("command"), key="consistency")
    return path


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate consistency``."""
    add_env(p)
    add_weights(p, "input weights directory, with the calibration_loop.json of uno-gym calibrate loop (default: the "
                "shipped weights of the environment; never written)")
    add_out(p, "new weights folder: a copy of --weights whose calibration_loop.json gets the statistics", required=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate consistency``."""
    from uno_gym.agents.calibrate.loop import FILE, collect_loop_frames
    from uno_gym.options import new_weights_folder

    entry = catalog.env_entry(args.env_id)
    weights = new_weights_folder(args.weights, args.out, entry.id)
    path = weights / FILE
    if not path.is_file():
        raise ValueError(f"{path} is missing: run `uno-gym calibrate loop` first (its plan is replayed here)")
    plan = json.loads(path.read_text())["source"]
    seeds = list(range(plan["seeds"][0], plan["seeds"][1] + 1))
    block = catalog.seed_block("policy_validation")
    if any(s not in block for s in seeds):
        raise ValueError(f"the recorded seeds {plan['seeds']} leave the policy-validation block")
    rgb, depth, episodes = collect_loop_frames(entry.id, seeds, tuple(plan["front_ends"]), int(plan["stride"]))
    values = frame_disagreement(weights, rgb, depth)
    stats = fit_consistency(values, json.loads(path.read_text())["num_classes"])
    source = {"command": command_line(),
              "env_id": entry.id, "seeds": plan["seeds"], "stride": plan["stride"], "front_ends": plan["front_ends"],
              "frames": int(len(rgb)), "episodes": len(episodes)}
    write_consistency(weights, stats, source)
    print(f"wrote consistency into {path}: {len(rgb)} frames from {len(episodes)} episodes")
    from uno_gym.links import link_maths

    maths = link_maths(LINK)
    mu, sd = stats.get(maths.key, maths.metric)
    print(f"  RGB vs depth expert disagreement: {mu:.4f} ± {sd:.4f}")
    return 0
