"""Perception as a function of its input: every shipped front-end's maps down every arithmetic path.

Renders frames along autopilot episodes (fog 0, 50 and 100: sky, far field and close range), runs each learned
front-end on each path (batch 1, 7 and 64; eager modules and the fast path; oneDNN on and off; 1 and 2
threads; ``uno_gym.perception.agreement``) and reports, for the worst pair of paths, the share of pixels whose
fused class agrees and the largest change of a probability. Target: >= 99.99 % and <= 1e-3.

    python benchmarks/backend_agreement.py uno_gym/Drive-v0 --frames 70 --out docs/results/determinism/Drive-v0.json
"""

from __future__ import annotations

import argparse
import time
from contextlib import ExitStack
from pathlib import Path

from tqdm import tqdm


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--frames", type=int, default=70, help="rendered frames per fog level (fog 0, 50, 100)")
    p.add_argument("--seed", type=int, default=1000, help="first episode seed of the rendered frames")
    p.add_argument("--front-ends", default="all", help="comma-separated names (default: every learned front-end)")
    p.add_argument("--batches", default="1,7,64")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--paths", default=None, help="explicit paths instead of every combination of --batches and "
                   "--threads, e.g. 'eager/1,eager/64/no-onednn,auto/7/t2' (SPANNING_PATHS pairs every kind)")
    p.add_argument("--weights", default=None, help="weights directory (default: the shipped ones)")
    p.add_argument("--tie-tolerance", default=None, metavar="ABS,REL",
                   help="pooling tie tolerance to measure (default: the shipped one; 0,0 is the plain argmax of "
                        "the models before the continuous switches)")
    p.add_argument("--out", default=None, help="also write the figures as JSON here")
    args = p.parse_args(argv)
    if args.frames < 1:
        raise ValueError(f"--frames must be positive, got {args.frames}")

    from uno_gym.models import switches
    from uno_gym.perception.weights import read_manifest, recorded_tie_tolerance, shipped_dir

    with ExitStack() as stack:
        if args.tie_tolerance is not None:
            tolerance = switches.check_tolerance(args.tie_tolerance.split(","))
            stack.enter_context(switches.tolerance_override(tolerance))
        else:
            tolerance = recorded_tie_tolerance(read_manifest(args.weights or shipped_dir(args.env_id)))
        return _measure(args, tolerance)


def _measure(args: argparse.Namespace, tolerance: tuple[float, float]) -> dict:
    """Every front-end's outputs over every path, compared; ``tolerance`` is the one the networks pool with."""
    from uno_gym import catalog
    from uno_gym.models import switches
    from uno_gym.perception.agreement import compare_paths, default_paths, parse_paths, path_outputs, rendered_frames
    from uno_gym.perception.loader import load_front_end
    from uno_gym.provenance import environment, write_json_atomic

    family = catalog.env_family(args.env_id)
    learned = [n for n in catalog.front_ends() if n != catalog.ORACLE]
    names = learned if args.front_ends == "all" else [n.strip() for n in args.front_ends.split(",") if n.strip()]
    paths = (parse_paths(args.paths) if args.paths else
             default_paths([int(b) for b in args.batches.split(",")], [int(t) for t in args.threads.split(",")]))
    start = time.perf_counter()
    rgb, depth, fog = rendered_frames(args.env_id, args.frames, seed=args.seed)
    report: dict[str, dict] = {}
    print(f"{len(rgb)} rendered frames, {len(paths)} paths per front-end")
    print("| front-end | argmax agree (worst pair) | max abs dp (worst pair) | meets target |")
    print("|---|---|---|---|")
    result = {"env_id": args.env_id, "frames": int(len(rgb)), "fogs": sorted(set(fog.tolist())), "seed": args.seed,
              "paths": [q.name for q in paths], "tie_tolerance": list(tolerance),
              "tie_band": switches.TIE_BAND, "results": report, "environment": environment()}
    for name in tqdm(names, desc="front-ends", leave=False):
        outputs = path_outputs(lambda backend, n=name: load_front_end(n, family, weights=args.weights, backend=backend),
                               rgb, depth, paths)
        s = report[name] = compare_paths(outputs)
        tqdm.write(f"| {name} | {100 * s['argmax_agree_worst']:.4f} % ({' / '.join(s['worst_agree_pair'])}) | "
                   f"{s['max_dp_worst']:.2g} ({' / '.join(s['worst_dp_pair'])}) | {'yes' if s['meets_target'] else 'NO'} |")
        result["seconds"] = round(time.perf_counter() - start, 1)
        if args.out:  # after every front-end: an interrupted run keeps what it measured
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(args.out, result)
    return result


if __name__ == "__main__":
    main()
