"""Deviation-ratio statistics from the deployment distribution: the frames the shipped policy sees in the loop.

UNO's δ compares each image's uncertainty with its in-distribution mean and spread. Fitted on the perception
validation split (frames of a noisy autopilot), they need not describe the frames a policy meets when it drives:
a healthy sensor's δ can fall below 1 in clean episodes (``uno-gym inspect diagnose`` measures it). This job
rolls out the shipped policy on the policy-validation seed block (never a study seed) under the training conditions
only (fog 0 and 50), each episode driven by the next front-end of a mix (so the states are those any of them visits),
and fits the same statistics on those frames: ``calibration_loop.json`` beside the weights, used by the
``-cl`` front-ends.

``uno-gym calibrate loop uno_gym/Drive-v0 --seeds 500-547 --data DATA --out results/weights/drive``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.options import add_env, add_out, add_seeds, add_weights, comma_list, new_weights_folder
from uno_gym.provenance import command_line

FILE = catalog.LOOP_FILE
DEFAULT_MIX: tuple[str, ...] = tuple(n for n in catalog.study_front_ends() if not catalog.loop_calibrated(n))
"""Front-ends that drive the calibration episodes, in rotation: the default study's, less the ones this fits."""


def collect_loop_frames(env_id: str, seeds: list[int], front_ends: tuple[str, ...], stride: int,
                        progress: bool = True) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """RGB and depth frames every ``stride`` steps of the shipped policy's episodes; episode k runs seed k under
    the training condition k mod 2 (fog 0, fog 50), driven by front-end k mod len(front_ends)."""
    from uno_gym import conditions as cond_lib
    from uno_gym.agents.engine.rollout import rollout_frames
    from uno_gym.agents.policy.load import load_policy

    train = [c.name for c in cond_lib.TRAIN_CONDITIONS]
    plan = [(seed, front_ends[k % len(front_ends)], train[k % len(train)]) for k, seed in enumerate(seeds)]
    rgb, depth, steps = rollout_frames(env_id, load_policy(catalog.env_entry(env_id).policy_file), plan, stride,
                                       progress=progress)
    episodes = [{"seed": s, "front_end": fe, "condition": c, "steps": n} for (s, fe, c), n in zip(plan, steps)]
    return rgb, depth, episodes


def fit_loop_calibration(weights: Path, rgb: np.ndarray, depth: np.ndarray, batch: int = 50):
    """``CalibrationStats`` of the metrics UNO uses (entropy, temperature), per expert, on in-loop frames."""
    import torch

    from uno_gym.perception.expert_pass import expert_metrics
    from uno_gym.perception.weights import load_models
    from uno_gym.uncertainty import CalibrationStats

    values = expert_metrics(weights, rgb, depth, batch)
    n = len(rgb)
    batches = ({e: {m: torch.from_numpy(v[i : i + batch]) for m, v in per_m.items()} for e, per_m in values.items()}
               for i in range(0, n, batch))  # the same running accumulation as batch by batch
    _, manifest = load_models(weights)
    return CalibrationStats.fit(batches, num_classes=len(manifest["class_names"]))


def choose_link_power(weights: Path, data: Path, loop_stats, candidates: tuple[float, ...], seed: int = 0,
                      progress: bool = True, link: str = "absolute") -> tuple[float, dict]:
    """The link power k of the ``-cl`` front-ends, chosen on the perception validation split under the validation
    degradations (``catalog.VALIDATION_DEGRADATIONS``, disjoint from every study condition): the k with the best
    mean mIoU of uno-cl and uno++-cl over those degradations whose in-distribution mIoU (fog 0, fog 50) stays
    within 1 point of k = 0's; ties go to the smaller k. Returns k and the table it was chosen from.

    ``link``: the link type whose front-ends (``catalog.linked_front_ends``) share the k (``"absolute"``, the one
    type with ``chooser="loop"``; its maths: ``uno_gym.links``)."""
    import torch

    from uno_gym import conditions as cond_lib
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.frames import condition_frames
    from uno_gym.perception.loader import EXPERT_INPUTS, LoopCalibration, compose
    from uno_gym.perception.metrics import confusion, mean_iou
    from uno_gym.perception.weights import load_models
    from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor
    from uno_gym.uno import UNOFusion

    models, manifest = load_models(weights)
    val, meta = load_split(data, "val")
    c = len(manifest["class_names"])
    names = [n for n in catalog.linked_front_ends(link)]
    key = catalog.link_type(link).power.key
    collector = UNOFusion({k: models[k] for k in EXPERT_INPUTS}, EXPERT_INPUTS,
                          tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]}, metrics=()).eval()
    modules = {(k, n): compose(n, models, None, manifest["temperatures"],
                               loop=LoopCalibration(loop_stats, values={key: k}))
               for k in candidates for n in names}
    ind = [cd.name for cd in cond_lib.TRAIN_CONDITIONS]
    table: dict = {str(k): {n: {} for n in names} for k in candidates}
    for cname in tqdm([*ind, *catalog.VALIDATION_DEGRADATIONS], desc="link power", disable=not progress):
        rgb, depth, seg = condition_frames(val, cond_lib.resolve(cname), meta.max_depth, seed)
        confs = {key: 0 for key in modules}
        with torch.no_grad():
            for i in range(0, len(seg), 50):
                r, d = rgb_to_tensor(rgb[i : i + 50]), depth_to_tensor(depth[i : i + 50], meta.max_depth)
                logits, values, probs = collector.collect(r, d, metrics=("temperature", "entropy"))
                leak = models["ssma"](r, d)
                s = torch.from_numpy(seg[i : i + 50])
                for (k, n), module in modules.items():
                    p, _ = module.fuse_logits(logits, values, leak if catalog.front_end(n).leak else None, probs)
                    confs[(k, n)] = confs[(k, n)] + confusion(p.argmax(1), s, c)
        for (k, n), conf in confs.items():
            table[str(k)][n][cname] = float(mean_iou(conf))

    def score(k: float, conds) -> float:
        return float(np.mean([table[str(k)][n][cn] for n in names for cn in conds]))

    floor = score(candidates[0], ind) - 1.0
    ok = [k for k in candidates if score(k, ind) >= floor]
    chosen = max(ok, key=lambda k: (score(k, catalog.VALIDATION_DEGRADATIONS), -k))
    val_conds = catalog.VALIDATION_DEGRADATIONS
    summary = {str(k): {"in_distribution": score(k, ind), "validation_degradations": score(k, val_conds)}
               for k in candidates}
    return float(chosen), {"rule": choose_link_power.__doc__.split("\n\n")[0].replace("\n", " "), "summary": summary,
                           "miou": table, "candidates": list(candidates), "chosen": float(chosen)}


def write_loop_calibration(out: Path, stats, link_power: float, selection: dict, source: dict) -> Path:
    """Write ``calibration_loop.json`` into a weights directory and record its sha256 in the manifest there."""
    from uno_gym.perception import loop_calibration

    stem = catalog.link_type("absolute").stem  # the link type this job chooses k of (``chooser="loop"``)
    data = {**stats.to_dict(), f"{stem}_power": float(link_power), f"{stem}_selection": selection, "source": source}
    return loop_calibration.write(out, data, command=source.get("command"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate loop``."""
    block = catalog.seed_block("policy_validation")
    add_env(p)
    add_seeds(p, range(block.start, block.start + 48),
              f"episode seeds A-B, inside the policy-validation block {block.start}..{block.stop - 1}")
    p.add_argument("--front-ends", default=",".join(DEFAULT_MIX), help="front-ends driving the episodes, in rotation")
    p.add_argument("--stride", type=int, default=4, help="keep every N-th frame")
    p.add_argument("--data", required=True, help="perception dataset with the val split (choosing the link power)")
    p.add_argument("--link-candidates", default="0,0.5,1,2,3,4", help="link powers k to choose from (0: the paper)")
    add_weights(p, "input weights directory (default: the shipped weights of the environment; never written)")
    add_out(p, f"new weights folder: a copy of --weights with {FILE} written in", required=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate loop``."""
    entry = catalog.env_entry(args.env_id)
    seeds = catalog.seed_block("policy_validation").parse(args.seeds)
    if args.stride < 1:
        raise ValueError(f"--stride must be positive, got {args.stride}")
    fes = tuple(catalog.front_end(f).name for f in comma_list(args.front_ends, DEFAULT_MIX))
    rgb, depth, episodes = collect_loop_frames(entry.id, seeds, fes, args.stride)
    out = new_weights_folder(args.weights, args.out, entry.id)
    stats = fit_loop_calibration(out, rgb, depth)
    candidates = tuple(float(v) for v in comma_list(args.link_candidates, ()))
    if not candidates or candidates[0] != 0.0 or any(k < 0 for k in candidates):
        raise ValueError(f"--link-candidates must start with 0 (the paper's rule) and be >= 0, got {candidates}")
    link, selection = choose_link_power(out, Path(args.data), stats, candidates)
    source = {"command": command_line(),
              "env_id": entry.id, "seeds": [seeds[0], seeds[-1]], "stride": args.stride,
              "front_ends": list(fes), "frames": int(len(rgb)), "episodes": episodes}
    write_loop_calibration(out, stats, link, selection, source)
    print(f"wrote {out / FILE}: {len(rgb)} frames from {len(episodes)} episodes")
    for e in stats.experts:
        print(e, {m: f"{stats.mean[e][m]:.4f} ± {stats.std[e][m]:.4f}" for m in stats.metrics(e)})
    return 0
