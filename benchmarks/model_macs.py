"""Multiply-accumulates per frame of every shipped network, and UNO's TempNets as a share of the two experts.

A floor under any exact inference path: whatever the backend, UNO's own work on top of the experts costs at
least the TempNets' arithmetic (``UNO own work`` in ``perception_speed.py`` also counts entropy, δ and the
fusion). Counted with forward hooks on every convolution (3x3 convs dominate; batch norm is folded away on the
fast path, ReLU, pooling and unpooling are not multiply-accumulates).

Run: ``python benchmarks/model_macs.py [--env Drive] [--size 64]``
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from uno_gym.perception.weights import load_models, shipped_dir

INPUTS = {"rgb": ("rgb",), "depth": ("depth",), "tempnet_rgb": ("rgb",), "tempnet_depth": ("depth",),
          "fusenet": ("rgb", "depth"), "ssma": ("rgb", "depth")}


def conv_macs(model: nn.Module, *inputs: torch.Tensor) -> int:
    """Multiply-accumulates of every ``Conv2d`` in one forward pass of ``model`` on ``inputs``."""
    total = 0

    def hook(mod: nn.Conv2d, _inp, out: torch.Tensor) -> None:
        nonlocal total
        k = mod.kernel_size[0] * mod.kernel_size[1]
        total += out.numel() * (mod.in_channels // mod.groups) * k

    hooks = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            model.eval()(*inputs)
    finally:
        for h in hooks:
            h.remove()
    return total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Drive")
    p.add_argument("--size", type=int, default=64)
    args = p.parse_args()
    models, _ = load_models(shipped_dir(args.env))
    frames = {"rgb": torch.zeros(1, 3, args.size, args.size), "depth": torch.zeros(1, 1, args.size, args.size)}
    macs = {k: conv_macs(models[k], *(frames[i] for i in ins)) for k, ins in INPUTS.items()}
    print(f"{args.env} shipped networks, {args.size}x{args.size}, batch 1")
    print("| network | MMAC / frame |")
    print("|---|---|")
    for k, v in macs.items():
        print(f"| {k} | {v / 1e6:.2f} |")
    experts = macs["rgb"] + macs["depth"]
    tempnets = macs["tempnet_rgb"] + macs["tempnet_depth"]
    print(f"\nTempNets / experts: {tempnets / 1e6:.2f} / {experts / 1e6:.2f} MMAC = {tempnets / experts:.0%} "
          "(a floor for UNO's own work at equal arithmetic efficiency)")


if __name__ == "__main__":
    main()
