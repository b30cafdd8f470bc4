"""The pooling tie tolerance by its declared rule, on validation data only (``uno_gym.perception.tie_rule``).

For each candidate tolerance and environment: the worst-pair argmax agreement over ``SPANNING_PATHS`` of every
network (front-ends rgb, depth, fusenet, ssma, uno++) on frames rendered on the ``perception_val`` seed block (fog
0, 50, 100), and the validation-split mIoU of the two experts. Then the rule's pick. Resumable: each finished
(candidate, environment) cell is written at once and skipped on a rerun.

    python benchmarks/tie_tolerance_sweep.py --data data --out docs/results/determinism/tie_tolerance_sweep.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ENVS = ("uno_gym/Drive-v0", "uno_gym/Navigate-v0")
FRAME_SEED_OFFSET = 50_000_000
"""Rendered frames start this far into the perception_val block, away from the collected validation scenes."""


def expert_miou(name: str, env_id: str, weights: str | None, val: dict, n_classes: int) -> float:
    """Validation-split mIoU (points) of one expert on the eager path, 50 frames a call."""
    from uno_gym.perception.loader import load_front_end
    from uno_gym.perception.metrics import confusion, mean_iou

    fe = load_front_end(name, env_id, weights=weights, backend="eager")
    rgb, depth, seg = val["rgb"], val["depth"], val["segmentation"]
    pred = np.concatenate([fe.predict(rgb[i:i + 50], depth[i:i + 50])[0].argmax(1) for i in range(0, len(rgb), 50)])
    return float(mean_iou(confusion(pred, seg, n_classes)))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="folder holding drive/ and navigate/ datasets with a val split "
                   "(`uno-gym perception collect ENV --split val --frames 480 --out DATA/drive`)")
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--frames", type=int, default=70, help="rendered frames per fog level (fog 0, 50, 100)")
    p.add_argument("--weights-root", default=None,
                   help="folder holding drive/ and navigate/ weights directories (default: the shipped ones)")
    p.add_argument("--out", required=True, help="JSON file to write (and resume from)")
    args = p.parse_args(argv)
    if args.frames < 1:
        raise ValueError(f"--frames must be positive, got {args.frames}")

    from uno_gym import catalog
    from uno_gym.models import switches
    from uno_gym.perception.agreement import SPANNING_PATHS, compare_paths, parse_paths, path_outputs, rendered_frames
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.loader import load_front_end
    from uno_gym.perception.tie_rule import (
        SWEEP_EXPERTS,
        SWEEP_NETWORKS,
        TIE_CANDIDATES,
        candidate_tolerance,
        choose_tie_tolerance,
    )
    from uno_gym.provenance import environment, write_json_atomic

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.exists() else {}
    result.update({"rule": "docs/protocols/declarations.md, retraining rule 1", "paths": SPANNING_PATHS,
                   "frames_per_fog": args.frames, "frame_seed": catalog.seed_block("perception_val").start
                   + FRAME_SEED_OFFSET, "tie_band": switches.TIE_BAND, "environment": environment()})
    cells = result.setdefault("cells", {})
    paths = parse_paths(SPANNING_PATHS)
    start = time.perf_counter()
    for env_id in envs:
        family = catalog.env_family(env_id)
        weights = str(Path(args.weights_root) / family.lower()) if args.weights_root else None
        val, meta = load_split(Path(args.data) / family.lower(), "val")
        rgb, depth, _ = rendered_frames(env_id, args.frames, seed=result["frame_seed"])
        for rel in tqdm(TIE_CANDIDATES, desc=f"{family} tolerances"):
            key = f"{rel:g}"
            if family in cells.get(key, {}):
                continue
            with switches.tolerance_override(candidate_tolerance(rel)):
                agreement = {}
                for name in SWEEP_NETWORKS:
                    def load(backend: str, n: str = name, f: str = family, w: str | None = weights):
                        return load_front_end(n, f, weights=w, backend=backend)

                    outputs = path_outputs(load, rgb, depth, paths)
                    agreement[name] = compare_paths(outputs)["argmax_agree_worst"]
                miou = {e: expert_miou(e, env_id, weights, val, len(meta.class_names)) for e in SWEEP_EXPERTS}
            cells.setdefault(key, {})[family] = {"agreement": agreement, "miou": miou}
            tqdm.write(f"{family} rel {key}: worst agreement {100 * min(agreement.values()):.4f} %, "
                       f"expert mIoU {', '.join(f'{k} {v:.2f}' for k, v in miou.items())}")
            result["seconds"] = round(result.get("seconds", 0) + time.perf_counter() - start, 1)
            start = time.perf_counter()
            out.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(out, result)
    families = sorted(catalog.env_family(e) for e in envs)
    done = {float(k): v for k, v in cells.items() if sorted(v) == families}
    if len(done) == len(TIE_CANDIDATES):
        result["choice"] = choose_tie_tolerance(done, families)
        print(f"pick: {result['choice']['pick']:g} ({result['choice']['reason']})")
    write_json_atomic(out, result)
    return result


if __name__ == "__main__":
    main()
