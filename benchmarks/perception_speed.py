"""Per-frame perception time of every learned front-end: eager torch vs the fast inference path, side by side.

One run, shipped weights, batch 1 (``--batch``), one torch thread (``--threads``), random 64x64 RGB-D in model
space. Each repetition times every front-end once per backend, interleaved (so load from other processes hits
all alike); the table gives medians of ms/frame and the median of per-repetition eager/fast ratios.

* ``eager``: ``load_front_end(name)`` (``backend="eager"``, the default): the trained modules as they are;
* ``fast``: ``load_front_end(name, backend="auto")`` (ONNX Runtime when installed, else ``torch``); also
  ``--backends torch`` for the pure-torch fallback (batch norm folded, ``inference_mode``);
* ``pinned``: with ``--pinned DIR`` (default ``/tmp/basepkg`` if it exists), the code before the fast path,
  run in a subprocess with ``PYTHONPATH=DIR`` on the same inputs: its ms/frame (not interleaved: for
  reference) and the max abs probability difference of every backend against it.

UNO's own work: (UNO − the two experts) / the two experts, per backend, where "the two experts" is the same
backend running only the two SegNets (for UNO++ the SSMA leak is subtracted too). Run:
``python benchmarks/perception_speed.py --threads 1``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from uno_gym.provenance import write_json_atomic

NAMES = ("rgb", "depth", "softmult", "softmult_t", "noisyor", "noisyor_t", "fusenet", "ssma", "uno", "uno++")


def _inputs(batch: int, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.rand(batch, 3, size, size, generator=g), torch.rand(batch, 1, size, size, generator=g)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def pinned_child(out: str, batch: int, size: int, reps: int, threads: int) -> None:
    """In the pinned copy: eager ms/frame per front-end and its probabilities on the benchmark inputs."""
    torch.set_num_threads(threads)
    from uno_gym.perception import load_front_end

    rgb, depth = _inputs(batch, size)
    fes = {n: load_front_end(n, env="Drive") for n in NAMES}
    times = {n: [] for n in NAMES}
    with torch.no_grad():
        probs = {n: fe.predict_tensors(rgb, depth)[0] for n, fe in fes.items()}
        for i in range(reps + 5):
            for n, fe in fes.items():
                t = _timed(lambda fe=fe: fe.predict_tensors(rgb, depth))
                if i >= 5:
                    times[n].append(t)
    torch.save({"ms": {n: statistics.median(v) / batch for n, v in times.items()}, "probs": probs}, out)


def _run_pinned(pinned: str, batch: int, size: int, reps: int, threads: int) -> dict | None:
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "pinned.pt")
        env = {**os.environ, "PYTHONPATH": pinned}
        cmd = [sys.executable, __file__, "--child", out, "--batch", str(batch), "--size", str(size),
               "--reps", str(reps), "--threads", str(threads)]
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
        if res.returncode:
            print(f"pinned run failed:\n{res.stderr[-2000:]}")
            return None
        return torch.load(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--backends", nargs="+", default=["auto", "torch"], help="fast backends besides eager")
    ap.add_argument("--pinned", default="/tmp/basepkg" if Path("/tmp/basepkg").is_dir() else "",
                    help="PYTHONPATH of the code before the fast path ('' to skip)")
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        pinned_child(args.child, args.batch, args.size, args.reps, args.threads)
        return
    torch.set_num_threads(args.threads)
    from uno_gym.models.inference import CompiledGraph, FrontEndGraph, FusionGraph, inference_copy
    from uno_gym.perception import load_front_end

    rgb, depth = _inputs(args.batch, args.size)
    backends = ["eager", *args.backends]
    fes = {(n, b): load_front_end(n, env="Drive", backend=b) for n in NAMES for b in backends}
    resolved = {b: fes[("uno", b)].backend for b in backends}
    uno = fes[("uno++", "eager")].module
    parts = {}  # the experts alone (and the leak alone), per backend, as UNO's own work is measured against them
    for b in backends:
        if b == "eager":
            parts[("experts", b)] = lambda: (uno.experts["rgb"](rgb), uno.experts["depth"](depth))
            parts[("leak", b)] = lambda: uno.leak(rgb, depth)
        else:
            ex = FrontEndGraph(FusionGraph([(m, inference_copy(uno.experts[m])) for m in ("rgb", "depth")]), tuple,
                               [{1: "batch", 3: "height", 4: "width"}])
            lk = FrontEndGraph(FusionGraph(single=("rgbd", inference_copy(uno.leak))), tuple,
                               [{0: "batch", 2: "height", 3: "width"}])
            backend = resolved[b] if resolved[b] != "eager" else "torch"
            ce, cl = CompiledGraph(ex, backend, (rgb, depth)), CompiledGraph(lk, backend, (rgb, depth))
            parts[("experts", b)] = lambda ce=ce: ce(rgb, depth)
            parts[("leak", b)] = lambda cl=cl: cl(rgb, depth)
    stages = {**{k: (lambda fe=fe: fe.predict_tensors(rgb, depth)) for k, fe in fes.items()}, **parts}
    times = {k: [] for k in stages}
    with torch.no_grad():
        probs = {k: fe.predict_tensors(rgb, depth)[0] for k, fe in fes.items()}
        warm = max(5, args.reps // 10)
        for i in range(warm + args.reps):
            for k, fn in stages.items():
                t = _timed(fn)
                if i >= warm:
                    times[k].append(t)
    pinned = _run_pinned(args.pinned, args.batch, args.size, args.reps, args.threads) if args.pinned else None

    med = {k: statistics.median(v) / args.batch for k, v in times.items()}
    fast = [b for b in backends if b != "eager"]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {os.cpu_count()} CPUs, load avg "
          f"{os.getloadavg()[0]:.2f}; batch {args.batch}, {args.size}x{args.size}, Drive weights, {args.reps} reps; "
          f"backends: " + ", ".join(f"{b} -> {resolved[b]}" for b in backends))
    cols = [f"{'front-end':>10}", f"{'eager ms':>8}"] + [f"{b + ' ms':>10} {'ratio':>6}" for b in fast]
    cols += [f"{'pinned ms':>9}"] if pinned else []
    cols += [f"{'max|p-eager| ' + b:>20}" for b in fast]
    cols += [f"{'max|p-pinned| ' + b:>21}" for b in backends] if pinned else []
    header = " | ".join(cols)
    print(header)
    print("-" * len(header))
    report = {}
    for n in NAMES:
        row = [f"{n:>10}", f"{med[(n, 'eager')]:>8.2f}"]
        for b in fast:
            ratio = statistics.median(a / c for a, c in zip(times[(n, "eager")], times[(n, b)]))
            row.append(f"{med[(n, b)]:>10.2f} {ratio:>5.2f}x")
            report[(n, b)] = ratio
        if pinned:
            row.append(f"{pinned['ms'][n]:>9.2f}")
        for b in fast:
            row.append(f"{float((probs[(n, b)] - probs[(n, 'eager')]).abs().max()):>20.1e}")
        if pinned:
            for b in backends:
                row.append(f"{float((probs[(n, b)] - pinned['probs'][n]).abs().max()):>21.1e}")
        print(" | ".join(row))
    print()
    print(f"{'UNO own work':>13} | " + " | ".join(f"{b:>22}" for b in backends))
    for n, sub in (("uno", ("experts",)), ("uno++", ("experts", "leak"))):
        cells = []
        for b in backends:
            per_rep = [(u - sum(times[(s, b)][i] for s in sub)) / e
                       for i, (u, e) in enumerate(zip(times[(n, b)], times[("experts", b)]))]
            cells.append(f"{statistics.median(per_rep):>6.0%} (experts {med[('experts', b)]:.2f} ms)")
        print(f"{n:>13} | " + " | ".join(f"{c:>22}" for c in cells))
    print("UNO own work: (front-end - experts" + " - SSMA leak for uno++" + ") / experts, median of per-repetition "
          "ratios; experts = the two SegNets alone on the same backend.")
    if os.environ.get("PERCEPTION_SPEED_JSON"):
        write_json_atomic(os.environ["PERCEPTION_SPEED_JSON"], {f"{k[0]}/{k[1]}": v for k, v in report.items()}, indent=None)


if __name__ == "__main__":
    main()
