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
from pathlib import Path

import numpy as np

from uno_gym import catalog
from uno_gym.options import add_env, add_out, add_weights
from uno_gym.provenance import command_line

LINK = "consistency"
"""The link type whose statistic this job fits (``catalog.LINK_TYPES``; the statistic itself: ``uno_gym.links``)."""


def frame_disagreement(weights: Path, rgb: np.ndarray, depth: np.ndarray, batch: int = 50) -> np.ndarray:
    """Per frame, the link's statistic: the share of pixels where the RGB and depth experts' top classes differ
    (``expert_disagreement``): one ``expert_pass``."""
    import torch

    from uno_gym.links import link_maths
    from uno_gym.perception.expert_pass import expert_pass
    from uno_gym.perception.weights import load_models

    statistic = link_maths(LINK).statistic
    models, manifest = load_models(weights)
    return expert_pass(models, manifest, rgb, depth,
                       lambda b: {LINK: statistic(torch.stack(list(b.logits.values()))).numpy()}, batch)[LINK]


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
    from uno_gym.perception import loop_calibration

    return loop_calibration.update(weights, {catalog.link_type(LINK).statistics.key: stats.to_dict(),
                                             "consistency_source": source},
                                   command=source.get("command"), key="consistency")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate consistency``."""
    add_env(p)
    add_weights(p, "input weights directory, with the calibration_loop.json of uno-gym calibrate loop (default: the "
                "shipped weights of the environment; never written)")
    add_out(p, "new weights folder: a copy of --weights whose calibration_loop.json gets the statistics", required=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate consistency``."""
    from uno_gym.agents.calibrate.loop import collect_loop_frames
    from uno_gym.options import new_weights_folder
    from uno_gym.perception import loop_calibration

    entry = catalog.env_entry(args.env_id)
    weights = new_weights_folder(args.weights, args.out, entry.id)
    path = loop_calibration.path_of(weights)
    if not path.is_file():
        raise ValueError(f"{path} is missing: run `uno-gym calibrate loop` first (its plan is replayed here)")
    recorded = loop_calibration.read(weights)
    plan = recorded["source"]
    seeds = list(range(plan["seeds"][0], plan["seeds"][1] + 1))
    block = catalog.seed_block("policy_validation")
    if any(s not in block for s in seeds):
        raise ValueError(f"the recorded seeds {plan['seeds']} leave the policy-validation block")
    rgb, depth, episodes = collect_loop_frames(entry.id, seeds, tuple(plan["front_ends"]), int(plan["stride"]))
    values = frame_disagreement(weights, rgb, depth)
    stats = fit_consistency(values, recorded["num_classes"])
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
