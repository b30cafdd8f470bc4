"""How much UNO costs on top of the two experts' forward pass (SegNet RGB + SegNet depth).

Measures, at the default ``ModelConfig`` in eval mode under ``torch.no_grad``:

* experts: the RGB and depth SegNets' forward passes (the cost any late fusion pays);
* (a) UNO's own work given the experts' logits and TempNet maps: per-pixel entropy, per-image means,
  deviation ratios, their min, ``softmax(logits · δ)`` and Noisy-Or (target: <= 5 % of experts), both
  in distribution (δ = 1: the entropy's softmax is reused) and degraded (δ < 1: a second softmax);
* (b) the whole UNO forward, TempNet passes included (metrics min(Ave.Temp, Ave.En), the paper's pick);
* (c) for reference, UNO with the MC-dropout metrics (predictive entropy + mutual information).

Timings are interleaved per repetition (so load from other processes hits all alike), after warm-up;
the table reports medians. On a shared machine, other processes' load makes multi-threaded torch ops
stall; ``--threads 1`` gives steadier numbers. Run: ``python benchmarks/fusion_speed.py [--threads 1]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch

from uno_gym.models import ModelConfig, build, count_parameters
from uno_gym.uncertainty import CalibrationStats, image_mean, mean_entropy_with_probs
from uno_gym.uno import UNOFusion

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
    """Median milliseconds of each stage for one batch size."""
    cfg = ModelConfig()
    torch.manual_seed(0)
    experts = {"rgb": build("rgb", cfg, num_classes).eval(), "depth": build("depth", cfg, num_classes).eval()}
    tempnets = {"rgb": build("tempnet_rgb", cfg).eval(), "depth": build("tempnet_depth", cfg).eval()}
    metrics = ("temperature", "entropy")
    uno_id = UNOFusion(experts, INPUTS, tempnets, _stats(num_classes, True), metrics=metrics)
    uno_ood = UNOFusion(experts, INPUTS, tempnets, _stats(num_classes, False), metrics=metrics)
    uno_mc = UNOFusion(
        experts,
        INPUTS,
        tempnets,
        _stats(num_classes, True),
        metrics=("predictive_entropy", "mutual_information"),
        mc_samples=mc,
    )
    rgb, depth = torch.rand(batch, 3, size, size), torch.rand(batch, 1, size, size)
    with torch.no_grad():
        logits = {"rgb": experts["rgb"](rgb), "depth": experts["depth"](depth)}
        tmaps = {"rgb": tempnets["rgb"](rgb), "depth": tempnets["depth"](depth)}
        deltas = uno_ood(rgb, depth)[1]
        assert all(bool((d < 1).all()) for d in deltas.values()), "OOD stats should give delta < 1"
        assert all(bool((d == 1).all()) for d in uno_id(rgb, depth)[1].values())

    def own_work(uno: UNOFusion):
        """What UNO adds to the experts and TempNets: metrics, δ, scaling, Noisy-Or."""
        values, probs = {}, {}
        for n, z in logits.items():
            h, probs[n] = mean_entropy_with_probs(z)
            values[n] = {"entropy": h, "temperature": image_mean(tmaps[n])}
        return uno.fuse_logits(logits, values, probs=probs)

    stages = {
        "experts": lambda: (experts["rgb"](rgb), experts["depth"](depth)),
        "own_id": lambda: own_work(uno_id),
        "own_ood": lambda: own_work(uno_ood),
        "total": lambda: uno_ood(rgb, depth),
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
    # ratios per repetition (same moment, same load), then their median: robust to load drifting
    for k, v in times.items():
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
    header = (
        f"{'batch':>5} | {'experts':>8} | {'(a) own, d=1':>13} {'ratio':>6} | {'(a) own, d<1':>13} {'ratio':>6} | "
        f"{'(b) total':>10} {'ratio':>6} | {'(c) MC T=' + str(args.mc):>11} {'ratio':>6}"
    )
    print(header)
    print("-" * len(header))
    for b in args.batches:
        reps = args.reps or (200 if b == 1 else 30)
        r = bench(b, args.size, args.classes, reps, warmup=max(5, reps // 10), mc=args.mc)
        e = r["experts"]
        print(
            f"{b:>5} | {e:>8.2f} | {r['own_id']:>13.3f} {r['own_id_ratio']:>6.1%} | "
            f"{r['own_ood']:>13.3f} {r['own_ood_ratio']:>6.1%} | "
            f"{r['total']:>10.2f} {r['total_ratio']:>5.2f}x | {r['mc_total']:>11.2f} {r['mc_total_ratio']:>5.2f}x"
        )
    print(
        "ms, medians. experts: SegNet rgb + depth forward. (a) UNO's own work given the logits and TempNet "
        "maps (entropy, means, deviation ratios, min, softmax(logits*delta), Noisy-Or), in distribution "
        "(delta = 1, softmax reused) and degraded (delta < 1); ratio = median over repetitions of its time / "
        "the experts' time in the same repetition. (b) whole "
        "UNO forward (experts + TempNets + (a), delta < 1) relative to the experts alone. (c) UNO with "
        "predictive entropy + mutual information from MC dropout instead of TempNet + entropy."
    )


if __name__ == "__main__":
    main()
