"""Building blocks shared by the segmentation models: conv-BN-ReLU stacks, SegNet encoder/decoder
blocks (max-pool with switches / max-unpool, ``switches``), the SSMA gated fusion block, and small helpers."""

from __future__ import annotations

import torch
from torch import nn

from .switches import pool_switches, unpool_switches


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters of ``module`` (only those with ``requires_grad`` if ``trainable_only``)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def check_divisible(x: torch.Tensor, factor: int, model: str) -> None:
    """ValueError unless ``x`` is ``(B, C, H, W)`` with H and W divisible by ``factor``."""
    if x.ndim != 4:
        raise ValueError(f"{model} expects input (B, C, H, W), got shape {tuple(x.shape)}")
    h, w = x.shape[-2:]
    if h % factor or w % factor:
        raise ValueError(
            f"{model} needs height and width divisible by {factor} (2**depth), got {h}x{w}; "
            f"resize or crop the input, e.g. to {h - h % factor or factor}x{w - w % factor or factor}"
        )


def check_channels(x: torch.Tensor, channels: int, model: str, name: str = "input") -> None:
    """ValueError unless ``x`` has ``channels`` channels in dim 1."""
    if x.ndim != 4 or x.shape[1] != channels:
        raise ValueError(f"{model} expects {name} (B, {channels}, H, W), got shape {tuple(x.shape)}")


class ConvBNReLU(nn.Sequential):
    """3x3 convolution (no bias), batch norm, ReLU: the unit every block here is made of."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3) -> None:
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


def conv_stack(in_channels: int, out_channels: int, n: int = 2, mid_channels: int | None = None) -> nn.Sequential:
    """``n`` ConvBNReLU units, ``in -> mid -> ... -> out`` (mid defaults to out)."""
    mid = out_channels if mid_channels is None else mid_channels
    chans = [in_channels] + [mid] * (n - 1) + [out_channels]
    return nn.Sequential(*[ConvBNReLU(a, b) for a, b in zip(chans[:-1], chans[1:])])


def stream_pair(rgb_channels: int, depth_channels: int, chans: list[int]) -> tuple[nn.ModuleList, nn.ModuleList]:
    """Two parallel encoders (RGB, depth) of conv stacks with the given per-level channels."""
    def stream(in_ch: int) -> nn.ModuleList:
        return nn.ModuleList(conv_stack(a, b) for a, b in zip([in_ch] + chans[:-1], chans))

    return stream(rgb_channels), stream(depth_channels)


def unpool_decode(decoders: nn.ModuleList, x: torch.Tensor, stack: list, dropout: nn.Module) -> torch.Tensor:
    """SegNet decoding: pop the pooling switches per level, unpool + convs, dropout between levels."""
    for i, dec in enumerate(decoders):
        x = dec(x, stack.pop())
        if i < len(decoders) - 1:
            x = dropout(x)
    return x


class EncoderBlock(nn.Module):
    """SegNet encoder block: conv stack, then 2x2 max-pool that remembers where each maximum was
    (``switches.pool_switches``: continuous unpooling weights, one-hot except at near-ties).

    ``forward(x) -> (features before pooling, pooled, switches)``; the pre-pool features serve as skip
    connections (SSMA) or fusion points (FuseNet).
    """

    def __init__(self, in_channels: int, out_channels: int, n_convs: int = 2) -> None:
        super().__init__()
        self.convs = conv_stack(in_channels, out_channels, n_convs)
        self.tie_tolerance: tuple[float, float] | None = None
        """This network's pooling tie tolerance (``switches.set_tie_tolerance``); None: the default at call time."""

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        f = self.convs(x)
        pooled, switches = pool_switches(f, self.tie_tolerance)
        return f, pooled, switches


class DecoderBlock(nn.Module):
    """SegNet decoder block: 2x2 max-unpool with the encoder's switches, then a conv stack."""

    def __init__(self, in_channels: int, out_channels: int, n_convs: int = 2) -> None:
        super().__init__()
        self.convs = conv_stack(in_channels, out_channels, n_convs, mid_channels=in_channels)

    def forward(self, x: torch.Tensor, switches: torch.Tensor) -> torch.Tensor:
        return self.convs(unpool_switches(x, switches))


class SSMABlock(nn.Module):
    """SSMA gated fusion (Valada et al. 2019): gate the concatenated modality features, then reduce.

    concat (2C) -> conv3x3 to max(min_gate, 2C // η) + ReLU -> conv3x3 to 2C + sigmoid -> multiply with
    the concatenation -> conv3x3 to C + BN. η = 16 assumes C in the hundreds; at small widths ``min_gate``
    keeps the bottleneck a real gate (a 1-channel bottleneck gives rank-1 gates that learn poorly).
    """

    def __init__(self, channels: int, eta: int = 16, min_gate: int = 8) -> None:
        super().__init__()
        if eta < 1:
            raise ValueError(f"SSMA eta must be >= 1, got {eta}")
        if min_gate < 1:
            raise ValueError(f"SSMA min_gate must be >= 1, got {min_gate}")
        both = 2 * channels
        hidden = min(both, max(min_gate, both // eta))
        self.hidden_channels = hidden
        self.gate = nn.Sequential(
            nn.Conv2d(both, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, both, 3, padding=1),
            nn.Sigmoid(),
        )
        self.reduce = nn.Sequential(nn.Conv2d(both, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels))

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        x = torch.cat([a, b], dim=1)
        return self.reduce(x * self.gate(x))
