"""What the continuous pooling switches cost the shipped networks: test-split mIoU per paper-grid condition with
a plain first-maximum argmax (the rule the networks were trained with) and with the switches.

    python benchmarks/switches_miou.py uno_gym/Drive-v0 --data data/drive --out docs/results/determinism/Drive-v0-miou.json
"""

from __future__ import annotations

import argparse

import numpy as np

FRONT_ENDS = ("rgb", "depth", "softmult", "noisyor", "fusenet", "ssma", "uno", "uno++", "uno++-gdc")


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--data", required=True, help="dataset directory with a test/ split (`uno-gym perception collect`)")
    p.add_argument("--front-ends", default=",".join(FRONT_ENDS))
    p.add_argument("--weights", default=None, help="weights directory (default: the shipped ones)")
    p.add_argument("--out", required=True, help="JSON file to write")
    args = p.parse_args(argv)

    import torch

    from uno_gym import conditions as cond_lib
    from uno_gym.models import switches
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.frames import condition_frames
    from uno_gym.perception.loader import load_front_end
    from uno_gym.perception.metrics import confusion, mean_iou
    from uno_gym.perception.weights import read_manifest, recorded_tie_tolerance, shipped_dir
    from uno_gym.provenance import environment, write_json_atomic

    torch.set_num_threads(1)
    test, meta = load_split(args.data, "test")
    shipped = recorded_tie_tolerance(read_manifest(args.weights or shipped_dir(args.env_id)))
    frames = {c.name: condition_frames(test, c, meta.max_depth, seed=0) for c in cond_lib.PAPER_GRID}
    out: dict = {}
    for name in [n.strip() for n in args.front_ends.split(",") if n.strip()]:
        out[name] = {}
        for label, tol in (("plain argmax", (0.0, 0.0)), ("switches", shipped)):
            row = {}
            with switches.tolerance_override(tol):
                fe = load_front_end(name, args.env_id, weights=args.weights, backend="eager")
                for cond, (rgb, depth, seg) in frames.items():
                    probs = np.concatenate([fe.predict(rgb[i:i + 50], depth[i:i + 50])[0]
                                            for i in range(0, len(rgb), 50)])
                    row[cond] = mean_iou(confusion(probs.argmax(1), seg, len(meta.class_names)))
            ind = [row[c.name] for c in cond_lib.PAPER_GRID if c.in_distribution]
            ood = [row[c.name] for c in cond_lib.PAPER_GRID if not c.in_distribution]
            out[name][label] = {"conditions": row, "in_distribution": float(np.mean(ind)), "ood_mean": float(np.mean(ood))}
        a, b = out[name]["plain argmax"], out[name]["switches"]
        print(f"{name}: in distribution {a['in_distribution']:.2f} -> {b['in_distribution']:.2f}; "
              f"OOD mean {a['ood_mean']:.2f} -> {b['ood_mean']:.2f}", flush=True)
    result = {"env_id": args.env_id, "frames_per_condition": int(len(next(iter(frames.values()))[0])),
              "tie_tolerance": list(shipped), "results": out, "environment": environment("eager", threads=1)}
    write_json_atomic(args.out, result)
    return result


if __name__ == "__main__":
    main()
