"""How much UNO costs on top of the two experts' forward pass (SegNet RGB + SegNet depth).

Measures, at the default ``ModelConfig`` in eval mode under ``torch.no_grad``, interleaved per repetition
(so load from other processes hits all stages alike), medians of per-repetition ratios:

* experts: the RGB and depth SegNets' forward passes (the cost any late fusion pays);
* (a) UNO's fusion math, ``uno_fuse``, given the experts' logits and the TempNets' image means: entropy
  from one log-softmax, δ from cached float32 statistics, ``softmax(logits · δ)``, Noisy-Or with the leak
  (target <= 5 % of the experts); "before" is the previous dict-based path (float64 ratios, checks);
* (b) all UNO-only work: (a) plus both TempNets (full resolution, as in the paper);
* (c) for reference, UNO with the MC-dropout metrics (predictive entropy + mutual information).

This is the eager torch path. The fast inference path (folded networks, ONNX Runtime, fusion inside the
graph) and its UNO-own-work share are measured by ``benchmarks/perception_speed.py``.

Run: ``python benchmarks/fusion_speed.py --threads 1``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch

from uno_gym.fusion import calibrated_probs, noisy_or
from uno_gym.models import ModelConfig, build, count_parameters
from uno_gym.uncertainty import CalibrationStats, DeltaCalibrator, image_mean, mean_entropy_with_probs
from uno_gym.uno import UNOFusion, uno_fuse

INPUTS = {"rgb": "rgb", "depth": "depth"}


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def _stats(num_classes: int, in_distribution: bool) -> CalibrationStats:
    """Statistics that put every image in distribution (δ = 1) or far out of it (δ < 1).

    The values decide only which path UNO takes: δ = 1 reuses the entropy's softmax, δ < 1 needs
    ``softmax(logits · δ)`` afresh (the worst case for cost).
    """
    per = {"temperature": 1e-3, "entropy": 1e-3, "predictive_entropy": 1e-3, "mutual_information": 1e-4}
    spread = 1e6 if in_distribution else 1e-4
    mean = {e: dict(per) for e in INPUTS}
    std = {e: {m: spread for m in per} for e in INPUTS}
    return CalibrationStats(num_classes=num_classes, mean=mean, std=std)


def bench(batch: int, size: int, num_classes: int, reps: int, warmup: int, mc: int) -> dict[str, float]:
    """Median milliseconds of each stage for one batch size, and median ratios to the experts."""
    cfg = ModelConfig()
    torch.manual_seed(0)
    experts = {"rgb": build("rgb", cfg, num_classes).eval(), "depth": build("depth", cfg, num_classes).eval()}
    tempnets = {"rgb": build("tempnet_rgb", cfg).eval(), "depth": build("tempnet_depth", cfg).eval()}
    metrics = ("temperature", "entropy")
    stats = _stats(num_classes, False)
    uno_mc = UNOFusion(experts, INPUTS, tempnets, _stats(num_classes, True),
                       metrics=("predictive_entropy", "mutual_information"), mc_samples=mc)
    cal = DeltaCalibrator(stats, list(INPUTS), metrics)
    rgb, depth = torch.rand(batch, 3, size, size), torch.rand(batch, 1, size, size)
    x = {"rgb": rgb, "depth": depth}
    with torch.no_grad():
        logits = {"rgb": experts["rgb"](rgb), "depth": experts["depth"](depth)}
        leak = logits["rgb"].clone()  # a leak expert's logits: same cost as SSMA's output for the fusion math
        stacked = torch.stack(list(logits.values()))
        tmaps = {n: tempnets[n](x[n]) for n in INPUTS}
        tmean = torch.stack([image_mean(tmaps[n]) for n in INPUTS])
        assert bool((uno_fuse(stacked, {"temperature": tmean}, cal, leak)[1] < 1).all()), "stats should give delta < 1"

    def before():
        """The previous path: dict of per-expert metrics, float64 ratios, per-expert softmax, checked rule."""
        values, probs = {}, {}
        for n, z in logits.items():
            h, probs[n] = mean_entropy_with_probs(z)
            values[n] = {"entropy": h, "temperature": image_mean(tmaps[n])}
        deltas = stats.delta_min(values, metrics)
        deltas["leak"] = torch.stack(list(deltas.values())).amin(0)
        cal_p = {n: calibrated_probs(z, deltas[n]) for n, z in logits.items()}
        return noisy_or(cal_p, leak=calibrated_probs(leak, deltas["leak"]), validate=False)

    def math_a():
        return uno_fuse(torch.stack([logits["rgb"], logits["depth"]]), {"temperature": tmean}, cal, leak)

    def all_b():
        t = torch.stack([image_mean(tempnets[n](x[n])) for n in INPUTS])
        return uno_fuse(torch.stack([logits["rgb"], logits["depth"]]), {"temperature": t}, cal, leak)

    stages = {
        "experts": lambda: (experts["rgb"](rgb), experts["depth"](depth)),
        "before": before,
        "a": math_a,
        "b_full": all_b,
        "mc_total": lambda: uno_mc(rgb, depth),
    }
    times: dict[str, list[float]] = {k: [] for k in stages}
    with torch.no_grad():
        for i in range(warmup + reps):
            for name, fn in stages.items():
                if name == "mc_total" and i >= warmup + max(3, reps // 4):
                    continue  # expensive and only for reference: fewer repetitions
                t = _timed(fn)
                if i >= warmup:
                    times[name].append(t)
    out = {k: statistics.median(v) for k, v in times.items()}
    for k, v in times.items():  # ratios per repetition (same moment, same load), then their median
        out[k + "_ratio"] = statistics.median(a / b for a, b in zip(v, times["experts"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64, help="square input size (pixels)")
    ap.add_argument("--classes", type=int, default=10, help="number of classes (Drive-v0 has 10)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--reps", type=int, default=0, help="repetitions per batch size (0: 200 for b1, 30 else)")
    ap.add_argument("--mc", type=int, default=8, help="MC-dropout samples for the reference row")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    cfg = ModelConfig()
    seg = count_parameters(build("rgb", cfg, args.classes)) + count_parameters(build("depth", cfg, args.classes))
    tn = count_parameters(build("tempnet_rgb", cfg)) + count_parameters(build("tempnet_depth", cfg))
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, "
        f"load avg {os.getloadavg()[0]:.2f}; input {args.size}x{args.size}, {args.classes} classes; "
        f"experts {seg / 1e3:.0f} k params, TempNets {tn / 1e3:.1f} k"
    )
    header = (f"{'batch':>5} | {'experts ms':>10} | {'before (a)':>10} | {'(a) math':>9} | {'(b) +TempNets':>13} | "
              f"{'(c) MC T=' + str(args.mc):>11}")
    print(header)
    print("-" * len(header))
    for b in args.batches:
        reps = args.reps or (200 if b == 1 else 30)
        r = bench(b, args.size, args.classes, reps, warmup=max(5, reps // 10), mc=args.mc)
        print(f"{b:>5} | {r['experts']:>10.2f} | {r['before_ratio']:>10.1%} | {r['a_ratio']:>9.1%} | "
              f"{r['b_full_ratio']:>13.1%} | {r['mc_total_ratio']:>10.2f}x")
    print("Shares of the experts' forward time (median of per-repetition ratios). before (a): the previous dict-based "
          "fusion path; (a) uno_fuse: entropy, delta, scaled softmax, Noisy-Or with leak; (b) (a) plus both TempNets; "
          "(c) whole UNO with MC-dropout metrics / experts. Eager torch; benchmarks/perception_speed.py: the fast path.")


if __name__ == "__main__":
    main()
