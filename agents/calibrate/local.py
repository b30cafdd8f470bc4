"""Local statistics of the region front-ends: each expert's uncertainty per patch position, on the in-loop frames.

The region front-ends (``uno_gym.region_front_ends``) compare each patch of an expert's entropy and TempNet maps
with the same patch's in-distribution statistics (``uno_gym.local_uncertainty``). They are fitted on the frames the
loop calibration was fitted on (the shipped policy's episodes under the training conditions; seeds, stride and
driving front-ends read from ``calibration_loop.json``'s record), so the region front-ends and the switches they are
compared with (``delta-switch``, ``max-confidence``: the in-loop statistics) rest on the same frames. The patch size
is chosen on the perception validation split under the validation grid (``catalog.VALIDATION_GRIDS``), never a
study condition: the best mean mIoU of ``uno++-region`` over that grid among the sizes whose in-distribution mIoU
(fog 0, fog 50) is within 1 point of the best; within 0.1 point, the larger patch (fewer statistics) wins.
Written as the key ``local`` of ``calibration_loop.json``.

``uno-gym calibrate local uno_gym/Drive-v0 --data DATA --out results/weights/drive``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.local_uncertainty import FITTED_METRICS, PATCH_CANDIDATES, LocalStats
from uno_gym.options import add_env, add_out, add_weights, comma_list, new_weights_folder
from uno_gym.provenance import command_line

KEY = catalog.CALIBRATIONS["local"].reads.key
IN_DISTRIBUTION_SLACK = 1.0
"""In-distribution mIoU (points) a patch size may lose against the best one and stay eligible."""
TIE_POINTS = 0.1
"""Validation-grid mIoU (points) within which two patch sizes tie; the larger patch then wins."""


def local_maps(weights: Path, rgb: np.ndarray, depth: np.ndarray, batch: int = 50) -> dict[str, dict[str, np.ndarray]]:
    """Expert -> metric -> per-pixel maps ``(N, H, W)``: the entropy of its softmax, its TempNet's temperature and
    its input's contrast (``FITTED_METRICS``)."""
    from uno_gym.local_uncertainty import entropy_map, input_contrast_map
    from uno_gym.perception.expert_pass import ExpertBatch, expert_pass
    from uno_gym.perception.weights import load_models

    models, manifest = load_models(weights)

    def measure(b: ExpertBatch) -> dict[tuple[str, str], np.ndarray]:
        out = {}
        for expert, x in b.inputs.items():
            out[(expert, "temperature")] = models[f"tempnet_{expert}"](x)[:, 0].numpy()
            out[(expert, "entropy")] = entropy_map(b.logits[expert]).numpy()
            out[(expert, "input_contrast")] = input_contrast_map(x).numpy()
        return out

    maps: dict[str, dict[str, np.ndarray]] = {}
    for (expert, metric), v in expert_pass(models, manifest, rgb, depth, measure, batch).items():
        maps.setdefault(expert, {})[metric] = v
    return maps


def choose_patch(weights: Path, data: Path, candidates: dict[int, LocalStats], seed: int = 0,
                 progress: bool = True) -> tuple[int, dict]:
    """The patch size by the module's rule, and the mIoU table it was chosen from."""
    import torch

    from uno_gym import conditions as cond_lib
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.frames import condition_frames
    from uno_gym.perception.loader import EXPERT_INPUTS
    from uno_gym.perception.metrics import confusion, mean_iou
    from uno_gym.perception.weights import load_models
    from uno_gym.preprocess import to_tensors
    from uno_gym.region import RegionFusion

    models, manifest = load_models(weights)
    val, meta = load_split(data, "val")
    c = len(manifest["class_names"])
    modules = {p: RegionFusion({e: models[e] for e in EXPERT_INPUTS}, EXPERT_INPUTS,
                               {e: models[f"tempnet_{e}"] for e in EXPERT_INPUTS}, stats, leak=models["ssma"]).eval()
               for p, stats in candidates.items()}
    ind = [cd.name for cd in cond_lib.TRAIN_CONDITIONS]
    grid = catalog.protocol_grid("v1", validation=True)
    table: dict[str, dict[str, float]] = {str(p): {} for p in candidates}
    for cname in tqdm([*ind, *grid], desc="patch size", disable=not progress):
        rgb, depth, seg = condition_frames(val, cond_lib.resolve(cname), meta.max_depth, seed)
        confs = dict.fromkeys(modules, 0)
        with torch.no_grad():
            for i in range(0, len(seg), 50):
                r, d = to_tensors(rgb[i : i + 50], depth[i : i + 50], meta.max_depth)
                s = torch.from_numpy(seg[i : i + 50])
                outputs = next(iter(modules.values())).run_networks(r, d)  # once; each patch size only re-fuses
                for p, module in modules.items():
                    confs[p] = confs[p] + confusion(module.finish_graph(outputs)[0].argmax(1), s, c)
        for p, conf in confs.items():
            table[str(p)][cname] = float(mean_iou(conf))

    def score(p: int, conds) -> float:
        return float(np.mean([table[str(p)][cn] for cn in conds]))

    best_ind = max(score(p, ind) for p in candidates)
    ok = [p for p in candidates if score(p, ind) >= best_ind - IN_DISTRIBUTION_SLACK]
    best = max(score(p, grid) for p in ok)
    chosen = max(p for p in ok if score(p, grid) >= best - TIE_POINTS)
    summary = {str(p): {"in_distribution": score(p, ind), "validation_grid": score(p, grid)} for p in candidates}
    rule = __doc__.split("\n\n")[0].replace("\n", " ")
    return chosen, {"rule": rule, "front_end": "uno++-region", "grid": "v1 (validation)", "summary": summary,
                    "miou": table, "candidates": sorted(candidates), "chosen": chosen}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate local``."""
    add_env(p)
    p.add_argument("--data", required=True, help="perception dataset with the val split (choosing the patch size)")
    p.add_argument("--patches", default=",".join(map(str, PATCH_CANDIDATES)),
                   help="patch sizes (pixels) to choose from; each must divide the frame")
    add_weights(p, "input weights directory with calibration_loop.json (default: the shipped weights; never written)")
    add_out(p, f"new weights folder: a copy of --weights with the key {KEY!r} of {catalog.LOOP_FILE} written",
            required=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate local``."""
    from uno_gym.perception import loop_calibration

    from .loop import collect_loop_frames

    entry = catalog.env_entry(args.env_id)
    try:
        patches = sorted({int(v) for v in comma_list(args.patches, ())})
    except ValueError:
        raise ValueError(f"--patches must be comma-separated positive integers, got {args.patches!r}") from None
    if not patches or patches[0] < 1:
        raise ValueError(f"--patches must be comma-separated positive integers, got {args.patches!r}")
    out = new_weights_folder(args.weights, args.out, entry.id)
    try:
        source = loop_calibration.read(out)["source"]
    except FileNotFoundError:
        raise ValueError(f"{out / catalog.LOOP_FILE} is missing: run `uno-gym calibrate loop` first (the local "
                         "statistics are fitted on its frames)") from None
    seeds = list(range(int(source["seeds"][0]), int(source["seeds"][1]) + 1))
    fes = tuple(source["front_ends"])
    rgb, depth, episodes = collect_loop_frames(entry.id, seeds, fes, int(source["stride"]))
    maps = local_maps(out, rgb, depth)
    candidates = {p: LocalStats.fit(maps, p, FITTED_METRICS) for p in patches}  # ValueError if p does not divide
    chosen, selection = choose_patch(out, Path(args.data), candidates)
    value = {"patch": chosen, "candidates": {str(p): s.to_dict() for p, s in candidates.items()},
             "selection": selection,
             "source": {"command": command_line(), "env_id": entry.id, "frames": int(len(rgb)),
                        "seeds": [seeds[0], seeds[-1]], "stride": int(source["stride"]), "front_ends": list(fes),
                        "episodes": len(episodes)}}
    loop_calibration.update(out, {KEY: value}, command=command_line(), key="local_calibration")
    print(f"wrote {KEY!r} into {out / catalog.LOOP_FILE}: {len(rgb)} in-loop frames, patch {chosen} px")
    for p, row in selection["summary"].items():
        print(f"  patch {p}: in distribution {row['in_distribution']:.2f}, validation grid {row['validation_grid']:.2f}")
    return 0
