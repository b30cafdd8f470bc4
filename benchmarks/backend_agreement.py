"""How far the fast path (``backend="auto"``) is from the eager modules on real frames, per front-end.

``tests/test_fast_inference.py`` holds the backends to 1e-4 on random inputs. Real frames can still tell them
apart: the shipped Drive depth network's maps change with the convolution's rounding (the eager modules at
batch 1 against the same modules batched, or the fast path). This measures it on a dataset split, frame by
frame at batch 1: the share of pixels whose fused argmax differs, the largest change of a probability, and
each expert's deviation ratio δ on both backends, grouped by the frames' fog:

    python benchmarks/backend_agreement.py uno_gym/Drive-v0 --data data/drive --frames 120
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

FRONT_ENDS = ("rgb", "depth", "uno++", "uno++-gd", "uno++-gdc")


def agreement(eager, fast, rgb: np.ndarray, depth: np.ndarray) -> dict[str, float]:
    """One frame (batch 1) through both front-ends: argmax agreement, max |Δp|, max |Δδ| per expert."""
    (pe, de), (pf, df) = eager.predict(rgb[None], depth[None]), fast.predict(rgb[None], depth[None])
    out = {"argmax_agree": float((pe.argmax(1) == pf.argmax(1)).mean()), "max_dp": float(np.abs(pe - pf).max())}
    for k in de:
        out[f"dd_{k}"] = float(np.abs(np.asarray(de[k]) - np.asarray(df[k])).max())
        out[f"eager_{k}"], out[f"fast_{k}"] = float(np.mean(de[k])), float(np.mean(df[k]))
    return out


def summarize(rows: list[dict[str, float]]) -> dict[str, float]:
    """Mean argmax agreement, its worst frame, and the largest |Δp| and |Δδ| over the frames."""
    out = {"frames": len(rows), "argmax_agree_mean": float(np.mean([r["argmax_agree"] for r in rows])),
           "argmax_agree_min": float(np.min([r["argmax_agree"] for r in rows])),
           "max_dp": float(np.max([r["max_dp"] for r in rows]))}
    for k in sorted({k for r in rows for k in r if k.startswith("dd_")}):
        out[f"max_{k}"] = float(np.max([r[k] for r in rows]))
        out[f"mean_{k}"] = float(np.mean([r[k] for r in rows]))
    for k in sorted({k for r in rows for k in r if k.startswith(("eager_", "fast_"))}):
        out[f"mean_delta_{k}"] = float(np.mean([r[k] for r in rows]))  # which way the backends move δ
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--data", required=True, help="dataset directory (`uno-gym collect`)")
    p.add_argument("--split", default="test")
    p.add_argument("--frames", type=int, default=120, help="frames per fog level, the split's first ones")
    p.add_argument("--front-ends", default=",".join(FRONT_ENDS))
    p.add_argument("--weights", default=None, help="weights directory (default: the shipped ones)")
    p.add_argument("--out", default=None, help="also write the figures as JSON here")
    args = p.parse_args(argv)
    if args.frames < 1:
        raise ValueError(f"--frames must be positive, got {args.frames}")

    import torch

    from uno_gym import catalog
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.loader import load_front_end

    torch.set_num_threads(1)
    names = [n.strip() for n in args.front_ends.split(",") if n.strip()]
    data, _ = load_split(args.data, args.split)
    family = catalog.env_family(args.env_id)
    report: dict[str, dict] = {}
    print("| front-end | fog | frames | argmax agree (mean / worst frame) | max abs dp | max abs dδ per expert (mean δ) |")
    print("|---|---|---|---|---|---|")
    for name in names:
        eager = load_front_end(name, family, weights=args.weights, backend="eager")
        fast = load_front_end(name, family, weights=args.weights, backend="auto")
        for fog in sorted({float(f) for f in data["fog"]}):
            idx = np.flatnonzero(data["fog"] == fog)[: args.frames]
            s = summarize([agreement(eager, fast, data["rgb"][i], data["depth"][i]) for i in idx])
            report.setdefault(name, {})[f"fog_{fog:g}"] = s
            dd = ", ".join(f"{k[7:]} {v:.3f} (mean δ {s[f'mean_delta_eager_{k[7:]}']:.3f} eager, "
                           f"{s[f'mean_delta_fast_{k[7:]}']:.3f} fast)" for k, v in s.items() if k.startswith("max_dd_"))
            print(f"| {name} ({fast.backend}) | {fog:g} | {s['frames']} | {s['argmax_agree_mean']:.4f} / "
                  f"{s['argmax_agree_min']:.4f} | {s['max_dp']:.3g} | {dd or '-'} |", flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"env_id": args.env_id, "split": args.split, "results": report}, indent=1))
    return report


if __name__ == "__main__":
    main()
