"""Local statistics of the region front-ends: each expert's uncertainty per patch position, on the in-loop frames.

The region front-ends (``uno_gym.region_front_ends``) compare each patch of an expert's entropy and TempNet maps
with the same patch's in-distribution statistics (``uno_gym.local_uncertainty``). They are fitted on the frames the
loop calibration was fitted on (the shipped policy's episodes under the training conditions; seeds, stride and
driving front-ends read from ``calibration_loop.json``'s record), so the region front-ends and the switches they are
compared with (``delta-switch``, ``max-confidence``: the in-loop statistics) rest on the same frames. The patch size
is chosen on the perception validation split under the validation grid (``catalog.VALIDATION_GRIDS``), never a
study condition: the best mean mIoU of ``uno++-region`` over that grid among the sizes whose in-distribution mIoU
(fog 0, fog 50) is within 1 point of the best; within 0.1 point, the larger patch (fewer statistics) wins. Then, at
that patch size, the relative link power k of ``uno++-region-link`` by the same rule on the same table (within the
tie the smaller k wins). Written as the keys ``local`` and ``local_link_power`` of ``calibration_loop.json``.

``uno-gym calibrate local uno_gym/Drive-v0 --data DATA --out results/weights/drive``
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.local_uncertainty import FITTED_METRICS, PATCH_CANDIDATES, LocalStats
from uno_gym.options import add_env, add_out, add_weights, comma_list, new_weights_folder
from uno_gym.perception.loader import EXPERT_INPUTS
from uno_gym.provenance import command_line
from uno_gym.region import RegionFusion

KEY = catalog.CALIBRATIONS["local"].reads.key
IN_DISTRIBUTION_SLACK = 1.0
"""In-distribution mIoU (points) a patch size may lose against the best one and stay eligible."""
TIE_POINTS = 0.1
"""Validation-grid mIoU (points) within which two patch sizes tie; the larger patch then wins."""
LINK_CALIBRATION = "local-ic-link"
"""The calibration whose relative link k is chosen here, after the patch size."""
LINK_KEY = catalog.CALIBRATIONS[LINK_CALIBRATION].local_link.key
LINK_CANDIDATES: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)
"""The link powers k to choose from (0: no link, the ``-ic`` front-end's Noisy-Or)."""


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


def validation_miou(weights: Path, data: Path, build: Callable[[dict], dict[str, RegionFusion]], seed: int = 0,
                    progress: bool = True, desc: str = "choosing") -> tuple[dict[str, dict[str, float]], list[str],
                                                                            list[str]]:
    """mIoU of each module ``build(models)`` gives (name -> ``RegionFusion``, all on the same networks) on the
    perception validation split under the training conditions and the validation grid: (table name -> condition ->
    mIoU, the in-distribution conditions, the grid)."""
    import torch

    from uno_gym import conditions as cond_lib
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.frames import condition_frames
    from uno_gym.perception.metrics import confusion, mean_iou
    from uno_gym.perception.weights import load_models
    from uno_gym.preprocess import to_tensors

    models, manifest = load_models(weights)
    val, meta = load_split(data, "val")
    c = len(manifest["class_names"])
    modules = build(models)
    ind = [cd.name for cd in cond_lib.TRAIN_CONDITIONS]
    grid = list(catalog.protocol_grid("v1", validation=True))
    table: dict[str, dict[str, float]] = {n: {} for n in modules}
    for cname in tqdm([*ind, *grid], desc=desc, disable=not progress):
        rgb, depth, seg = condition_frames(val, cond_lib.resolve(cname), meta.max_depth, seed)
        confs = dict.fromkeys(modules, 0)
        with torch.no_grad():
            for i in range(0, len(seg), 50):
                r, d = to_tensors(rgb[i : i + 50], depth[i : i + 50], meta.max_depth)
                s = torch.from_numpy(seg[i : i + 50])
                outputs = next(iter(modules.values())).run_networks(r, d)  # once; each candidate only re-fuses
                for n, module in modules.items():
                    confs[n] = confs[n] + confusion(module.finish_graph(outputs)[0].argmax(1), s, c)
        for n, conf in confs.items():
            table[n][cname] = float(mean_iou(conf))
    return table, ind, grid


def pick(table: dict[str, dict[str, float]], ind: list[str], grid: list[str], order: list[str]) -> tuple[str, dict]:
    """The module's rule on a validation table: among the candidates whose in-distribution mIoU is within
    ``IN_DISTRIBUTION_SLACK`` of the best, the best validation-grid mIoU; within ``TIE_POINTS`` of it the first in
    ``order`` (the simpler one) wins."""
    def score(n: str, conds: list[str]) -> float:
        return float(np.mean([table[n][cn] for cn in conds]))

    best_ind = max(score(n, ind) for n in order)
    ok = [n for n in order if score(n, ind) >= best_ind - IN_DISTRIBUTION_SLACK]
    best = max(score(n, grid) for n in ok)
    chosen = next(n for n in order if n in ok and score(n, grid) >= best - TIE_POINTS)
    return chosen, {n: {"in_distribution": score(n, ind), "validation_grid": score(n, grid)} for n in order}


def choose_patch(weights: Path, data: Path, candidates: dict[int, LocalStats], seed: int = 0,
                 progress: bool = True) -> tuple[int, dict]:
    """The patch size by the module's rule, and the mIoU table it was chosen from."""
    def build(models: dict) -> dict[str, RegionFusion]:
        return {str(p): RegionFusion({e: models[e] for e in EXPERT_INPUTS}, EXPERT_INPUTS,
                                     {e: models[f"tempnet_{e}"] for e in EXPERT_INPUTS}, stats,
                                     leak=models["ssma"]).eval() for p, stats in candidates.items()}

    table, ind, grid = validation_miou(weights, data, build, seed, progress, "patch size")
    chosen, summary = pick(table, ind, grid, [str(p) for p in sorted(candidates, reverse=True)])  # larger first
    rule = __doc__.split("\n\n")[0].replace("\n", " ")
    return int(chosen), {"rule": rule, "front_end": "uno++-region", "grid": "v1 (validation)", "summary": summary,
                         "miou": table, "candidates": sorted(candidates), "chosen": int(chosen)}


def choose_link(weights: Path, data: Path, stats: LocalStats, powers: tuple[float, ...] = LINK_CANDIDATES,
                seed: int = 0, progress: bool = True) -> tuple[float, dict]:
    """The relative link's k of ``uno++-region-link`` (the ``local-ic-link`` calibration, at the chosen patch size)
    by the same rule on the same validation table; within the tie the smaller k (0: no link) wins."""
    metrics = catalog.CALIBRATIONS[LINK_CALIBRATION].local_metrics

    def build(models: dict) -> dict[str, RegionFusion]:
        return {f"{k:g}": RegionFusion({e: models[e] for e in EXPERT_INPUTS}, EXPERT_INPUTS,
                                       {e: models[f"tempnet_{e}"] for e in EXPERT_INPUTS}, stats, leak=models["ssma"],
                                       metrics=metrics, link_power=k).eval() for k in sorted(powers)}

    table, ind, grid = validation_miou(weights, data, build, seed, progress, "link power")
    chosen, summary = pick(table, ind, grid, [f"{k:g}" for k in sorted(powers)])
    return float(chosen), {"rule": "the patch size's rule on the same validation table; within the tie the smaller k",
                           "front_end": "uno++-region-link", "grid": "v1 (validation)", "summary": summary,
                           "miou": table, "candidates": sorted(powers), "chosen": float(chosen)}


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
    power, link_selection = choose_link(out, Path(args.data), candidates[chosen])
    value = {"patch": chosen, "candidates": {str(p): s.to_dict() for p, s in candidates.items()},
             "selection": selection, "link_selection": link_selection,
             "source": {"command": command_line(), "env_id": entry.id, "frames": int(len(rgb)),
                        "seeds": [seeds[0], seeds[-1]], "stride": int(source["stride"]), "front_ends": list(fes),
                        "episodes": len(episodes)}}
    loop_calibration.update(out, {KEY: value, LINK_KEY: power}, command=command_line(), key="local_calibration")
    print(f"wrote {KEY!r} and {LINK_KEY!r} into {out / catalog.LOOP_FILE}: {len(rgb)} in-loop frames, patch {chosen} "
          f"px, link power {power:g}")
    for p, row in selection["summary"].items():
        print(f"  patch {p}: in distribution {row['in_distribution']:.2f}, validation grid {row['validation_grid']:.2f}")
    for k, row in link_selection["summary"].items():
        print(f"  link k {k}: in distribution {row['in_distribution']:.2f}, validation grid "
              f"{row['validation_grid']:.2f}")
    return 0
