"""Where the arithmetic paths part: every shipped network, layer by layer, on rendered frames.

Runs each network (experts, TempNets, FuseNet, SSMA) eager on the same rendered frames at batch 64 and at
batch 1, with the continuous pooling switches of ``uno_gym.models.switches`` and with a plain argmax
(tolerance 0, the rule of the models before them), and records per layer, in execution order, the largest
difference between the two batch sizes, plus the share of unpooling positions whose weight moved by > 0.5.
Writes ``<env>-layers.json`` and ``<env>-layers.png``:

    python benchmarks/pooling_ties.py uno_gym/Drive-v0 --frames 70 --out docs/results/determinism
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn


def _record(model: nn.Module, run) -> tuple[list[str], list[torch.Tensor], list[torch.Tensor]]:
    """Run ``run()`` with hooks on every convolution and decoder block: (layer names, outputs, switches)."""
    from uno_gym.models.blocks import DecoderBlock

    names, outs, switches = [], [], []
    hooks = []
    for name, mod in model.named_modules():
        if isinstance(mod, DecoderBlock):  # its input: what unpooling places where
            def pre_hook(m, args, name=name):
                switches.append(args[1].detach().clone())
            hooks.append(mod.register_forward_pre_hook(pre_hook))
        if isinstance(mod, nn.Conv2d):
            def hook(m, args, out, name=name):
                names.append(name)
                outs.append(out.detach().clone())
            hooks.append(mod.register_forward_hook(hook))
    try:
        with torch.no_grad():
            run()
    finally:
        for h in hooks:
            h.remove()
    return names, outs, switches


def layer_divergence(model: nn.Module, inputs: tuple[torch.Tensor, ...], batch: int = 64) -> dict:
    """Per layer max |batch-64 output - batch-1 output| (relative to the layer's largest value), and per unpooling
    the share of positions whose switch weight moved by more than 0.5 (a flip)."""
    n = inputs[0].shape[0]
    big = [_record(model, lambda i=i: model(*(x[i:i + batch] for x in inputs))) for i in range(0, n, batch)]
    one = [_record(model, lambda i=i: model(*(x[i:i + 1] for x in inputs))) for i in range(n)]
    names = big[0][0]
    cat = lambda runs, k: [torch.cat([r[k][j] for r in runs]) for j in range(len(runs[0][k]))]  # noqa: E731
    a_out, b_out = cat(big, 1), cat(one, 1)
    a_idx, b_idx = cat(big, 2), cat(one, 2)
    rel = [float((a - b).abs().max() / a.abs().max().clamp_min(1e-12)) for a, b in zip(a_out, b_out)]
    flips = [float(((a - b).abs() > 0.5).float().mean()) for a, b in zip(a_idx, b_idx)]
    first = next((nm for nm, r in zip(names, rel) if r > 1e-3), None)
    return {"layers": names, "relative_max_diff": rel, "index_flip_share": flips, "first_divergent_layer": first}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--frames", type=int, default=70, help="rendered frames per fog level (0, 50, 100)")
    p.add_argument("--out", required=True, help="output folder (diagnosis.json, .md, .png)")
    args = p.parse_args(argv)

    from uno_gym import catalog
    from uno_gym.models import switches
    from uno_gym.perception.agreement import rendered_frames
    from uno_gym.perception.weights import load_models, recorded_tie_tolerance, shipped_dir
    from uno_gym.plots import plt
    from uno_gym.preprocess import to_tensors
    from uno_gym.provenance import environment, write_json_atomic

    torch.set_num_threads(1)
    models, manifest = load_models(shipped_dir(catalog.env_family(args.env_id)))
    rgb, depth = to_tensors(*rendered_frames(args.env_id, args.frames)[:2], manifest["max_depth"])
    shipped = recorded_tie_tolerance(manifest)
    report: dict = {"env_id": args.env_id, "frames": int(len(rgb)), "tie_tolerance": list(shipped),
                    "clipped_depth_share": float((depth == 1).float().mean()), "networks": {},
                    "environment": environment("eager", threads=1)}
    for kind, model in models.items():
        inputs = (rgb, depth) if kind in ("fusenet", "ssma") else ((rgb,) if kind.endswith("rgb") else (depth,))
        row = {}
        for label, tol in (("plain argmax", (0.0, 0.0)), ("switches", shipped)):
            with switches.tolerance_override(tol):
                row[label] = layer_divergence(model, inputs)
        report["networks"][kind] = row
        print(f"{kind}: first divergent layer (plain argmax) {row['plain argmax']['first_divergent_layer']}, "
              f"worst relative diff {max(row['plain argmax']['relative_max_diff']):.3g} -> "
              f"{max(row['switches']['relative_max_diff']):.3g} with the switches", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = args.env_id.split("/")[-1]
    write_json_atomic(out / f"{name}-layers.json", report)

    fig, axes = plt.subplots(1, len(models), figsize=(3.2 * len(models), 3.2), sharey=True)
    for ax, (kind, row) in zip(np.atleast_1d(axes), report["networks"].items()):
        for label, style in (("plain argmax", "-o"), ("switches", "-s")):
            ax.semilogy(np.maximum(row[label]["relative_max_diff"], 1e-9), style, ms=3, label=label)
        ax.set_title(kind, fontsize=9)
        ax.set_xlabel("layer (execution order)")
    np.atleast_1d(axes)[0].set_ylabel("max |batch 64 - batch 1| / max |x|")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.suptitle(f"{args.env_id}: {len(rgb)} rendered frames, eager modules", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / f"{name}-layers.png", dpi=110)
    print(json.dumps({k: v["plain argmax"]["first_divergent_layer"] for k, v in report["networks"].items()}))
    return report


if __name__ == "__main__":
    main()
