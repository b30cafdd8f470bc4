"""Re-time the perception tables' cost column on an idle machine, without re-running the mIoU evaluation.

``uno-gym perception eval`` times every front-end (batch 1, one thread, interleaved on the same fog-0 test
frames) at its end; when it had to share the cores with another job, its milliseconds are those of a loaded
machine. This re-times them all, side by side in one run, and rewrites ``cost`` in ``results.json`` and the
tables (mIoU untouched); then ``uno-gym perception report DIR --readme README.md`` refreshes README:

    python benchmarks/perception_cost.py uno_gym/Drive-v0 --data data/drive --results docs/results/perception/drive
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--data", required=True, help="dataset directory with the test split")
    p.add_argument("--results", required=True, help="a perception-eval output directory (results.json)")
    p.add_argument("--weights", default=None, help="weights directory (default: the shipped ones)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    import torch

    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.evaluate import _Evaluator, front_end_costs, write_tables
    from uno_gym.perception.loader import EXPERT_INPUTS, load_loop_calibration
    from uno_gym.perception.weights import load_models, shipped_dir
    from uno_gym.uncertainty import CalibrationStats

    torch.set_num_threads(args.threads)
    weights = Path(args.weights) if args.weights else shipped_dir(args.env_id)
    models, manifest = load_models(weights)
    num_classes = len(manifest["class_names"])
    stats = CalibrationStats.load(weights / "calibration.json", experts=list(EXPERT_INPUTS), num_classes=num_classes)
    loop = load_loop_calibration(weights, num_classes, required=False)
    ev = _Evaluator(models, stats, manifest["temperatures"], num_classes, loop=loop)
    test, meta = load_split(args.data, "test")
    out = Path(args.results)
    results = json.loads((out / "results.json").read_text())
    missing = set(ev.comparison) - set(results["miou"][results["conditions"][0]])
    if missing:
        raise SystemExit(f"{out} has no mIoU for {sorted(missing)}: run `uno-gym perception eval` first")
    front_end_costs(ev, test, meta.max_depth, frames=2)  # warm-up: first calls pay one-time set-up
    results["cost"] = front_end_costs(ev, test, meta.max_depth)
    write_tables(results, out)
    for name, c in results["cost"].items():
        print(f"{name:>12}: {c['ms_per_frame']:6.2f} ms/frame, {c['params'] / 1000:.1f} k parameters")


if __name__ == "__main__":
    main()
