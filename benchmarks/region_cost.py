"""What fusing by region costs per frame: the region front-ends against UNO++ on the fast path, side by side.

Batch 1, one torch thread, rendered-size random RGB-D; each repetition times every front-end once, interleaved, so
load from other processes hits all alike. Reports median ms/frame and the median per-repetition ratio to UNO++
(issue 34's target: <= 1.5x). Needs weights with the local statistics (``uno-gym calibrate local``).

    python benchmarks/region_cost.py uno_gym/Drive-v0 --weights runs/dev/weights/drive
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

NAMES = ("uno++", "uno-region", "uno++-region", "region-switch", "uno++-region-ic", "region-switch-ic",
         "uno++-region-link")


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--weights", default=None, help="weights directory with the local statistics")
    p.add_argument("--reps", type=int, default=200)
    p.add_argument("--out", default=None, help="also write the figures as JSON here")
    args = p.parse_args(argv)
    if args.reps < 1:
        raise ValueError(f"--reps must be positive, got {args.reps}")

    import torch

    import uno_gym.region_front_ends  # noqa: F401  (registers the region front-ends)
    from uno_gym.perception.loader import load_front_end
    from uno_gym.provenance import environment, write_json_atomic

    torch.set_num_threads(1)
    fes = {n: load_front_end(n, args.env_id, weights=args.weights) for n in NAMES}
    h, w = next(iter(fes.values())).frame_size or (64, 64)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 40.0, (1, h, w, 1)).astype(np.float32)
    for fe in fes.values():  # warm-up: sessions, caches
        for _ in range(5):
            fe.predict(rgb, depth)
    times: dict[str, list[float]] = {n: [] for n in NAMES}
    for _ in range(args.reps):
        for n, fe in fes.items():
            t = time.perf_counter()
            fe.predict(rgb, depth)
            times[n].append(1000 * (time.perf_counter() - t))
    base = times["uno++"]
    result = {"env_id": args.env_id, "reps": args.reps, "backend": {n: fe.backend for n, fe in fes.items()},
              "ms_per_frame": {n: statistics.median(v) for n, v in times.items()},
              "ratio_to_uno++": {n: statistics.median(a / b for a, b in zip(v, base)) for n, v in times.items()},
              "environment": environment(threads=1)}
    print("| front-end | backend | ms/frame | x UNO++ |\n|---|---|---|---|")
    for n in NAMES:
        print(f"| {n} | {result['backend'][n]} | {result['ms_per_frame'][n]:.2f} | {result['ratio_to_uno++'][n]:.2f} |")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out, result)
    return result


if __name__ == "__main__":
    main()
