"""How much UNO costs on top of the two experts' forward pass (SegNet RGB + SegNet depth).

Measures, at the default ``ModelConfig`` in eval mode under ``torch.no_grad``, interleaved per repetition
(so load from other processes hits all stages alike), medians of per-repetition ratios:

* experts: the RGB and depth SegNets' forward passes (the cost any late fusion pays);
* (a) UNO's fusion math, ``uno_fuse``, given the experts' logits and the TempNets' image means: entropy
  from one log-softmax, δ from cached float32 statistics, ``softmax(logits · δ)``, Noisy-Or with the leak
  (target <= 5 % of the experts); "before" is the previous dict-based path (float64 ratios, checks);
* (b) all UNO-only work: (a) plus both TempNets, at full resolution and at half (``tempnet_stride=2``)
  (target <= 25 %);
* (c) for reference, UNO with the MC-dropout metrics (predictive entropy + mutual information).

Run: ``python benchmarks/fusion_speed.py --threads 1``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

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

    def all_b(stride: int):
        def run():
            t = torch.stack([image_mean(tempnets[n](F.avg_pool2d(x[n], stride) if stride > 1 else x[n])) for n in INPUTS])
            return uno_fuse(torch.stack([logits["rgb"], logits["depth"]]), {"temperature": t}, cal, leak)
        return run

    stages = {
        "experts": lambda: (experts["rgb"](rgb), experts["depth"](depth)),
        "before": before,
        "a": math_a,
        "b_full": all_b(1),
        "b_half": all_b(2),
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


def tempnet_agreement(env: str, frames: int) -> None:
    """δ of the shipped UNO with TempNets at full vs half resolution, per paper-grid condition (env frames)."""
    import gymnasium as gym
    import numpy as np

    import uno_gym  # noqa: F401
    from uno_gym import conditions as cond_lib
    from uno_gym.perception import load_front_end
    from uno_gym.preprocess import to_tensors

    fe = load_front_end("uno", env=env.split("/")[-1].split("-")[0])
    uno = fe.module
    print(f"{'condition':>22} | {'delta rgb full/half':>20} | {'delta depth full/half':>21} | {'max |diff|':>10} | "
          f"{'d<0.99 agree':>12}")
    worst, agree_all = 0.0, []
    for cond in cond_lib.names():
        e = gym.make(env, condition=cond)
        rgbs, depths = [], []
        for k in range(frames):
            obs, _ = e.reset(seed=k)
            rgbs.append(obs["rgb"])
            depths.append(obs["depth"])
        e.close()
        r, d = to_tensors(np.stack(rgbs), np.stack(depths), fe.max_depth)
        out = {}
        with torch.no_grad():
            for stride in (1, 2):
                uno.tempnet_stride = stride
                out[stride] = uno(r, d)[1]
        uno.tempnet_stride = 1
        diff = max(float((out[1][n] - out[2][n]).abs().max()) for n in ("rgb", "depth"))
        agree = float(np.mean([((out[1][n] < 0.99) == (out[2][n] < 0.99)).float().mean() for n in ("rgb", "depth")]))
        worst, agree_all = max(worst, diff), [*agree_all, agree]
        print(f"{cond:>22} | {float(out[1]['rgb'].mean()):>9.3f} / {float(out[2]['rgb'].mean()):<8.3f} | "
              f"{float(out[1]['depth'].mean()):>10.3f} / {float(out[2]['depth'].mean()):<8.3f} | {diff:>10.3f} | "
              f"{agree:>12.0%}")
    print(f"worst |delta_full - delta_half| {worst:.3f}; mean agreement of the 'degraded' call (delta < 0.99) "
          f"{np.mean(agree_all):.0%}; {frames} frames per condition (episode starts, seeds 0..{frames - 1}).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64, help="square input size (pixels)")
    ap.add_argument("--classes", type=int, default=10, help="number of classes (Drive-v0 has 10)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--reps", type=int, default=0, help="repetitions per batch size (0: 200 for b1, 30 else)")
    ap.add_argument("--mc", type=int, default=8, help="MC-dropout samples for the reference row")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    ap.add_argument("--tempnet-agreement", type=int, default=0, metavar="FRAMES",
                    help="instead: delta at full vs half TempNet resolution on the shipped weights, FRAMES per condition")
    ap.add_argument("--env", default="uno_gym/Drive-v0", help="environment for --tempnet-agreement")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.tempnet_agreement:
        tempnet_agreement(args.env, args.tempnet_agreement)
        return

    cfg = ModelConfig()
    seg = count_parameters(build("rgb", cfg, args.classes)) + count_parameters(build("depth", cfg, args.classes))
    tn = count_parameters(build("tempnet_rgb", cfg)) + count_parameters(build("tempnet_depth", cfg))
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, "
        f"load avg {os.getloadavg()[0]:.2f}; input {args.size}x{args.size}, {args.classes} classes; "
        f"experts {seg / 1e3:.0f} k params, TempNets {tn / 1e3:.1f} k"
    )
    header = (f"{'batch':>5} | {'experts ms':>10} | {'before (a)':>10} | {'(a) math':>9} | {'(b) full-res':>12} | "
              f"{'(b) half-res':>12} | {'(c) MC T=' + str(args.mc):>11}")
    print(header)
    print("-" * len(header))
    for b in args.batches:
        reps = args.reps or (200 if b == 1 else 30)
        r = bench(b, args.size, args.classes, reps, warmup=max(5, reps // 10), mc=args.mc)
        print(f"{b:>5} | {r['experts']:>10.2f} | {r['before_ratio']:>10.1%} | {r['a_ratio']:>9.1%} | "
              f"{r['b_full_ratio']:>12.1%} | {r['b_half_ratio']:>12.1%} | {r['mc_total_ratio']:>10.2f}x")
    print("Shares of the experts' forward time (median of per-repetition ratios). before (a): the previous dict-based "
          "fusion path; (a) uno_fuse: entropy, delta, scaled softmax, Noisy-Or with leak (target <= 5%); (b) (a) plus "
          "both TempNets at full / half resolution (target <= 25%); (c) whole UNO with MC-dropout metrics / experts.")


if __name__ == "__main__":
    main()
