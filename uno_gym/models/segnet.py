"""SegNet-style segmentation expert with MC-dropout sampling (one modality in, class logits out)."""

from __future__ import annotations

import torch
from torch import nn

from .blocks import DecoderBlock, EncoderBlock, check_channels, check_divisible, unpool_decode

_DROPOUT_TYPES = (nn.Dropout, nn.Dropout1d, nn.Dropout2d, nn.Dropout3d, nn.AlphaDropout)


def mc_dropout_samples(model: nn.Module, x: torch.Tensor, T: int, max_batch: int = 256) -> torch.Tensor:
    """``T`` stochastic passes of ``model`` on ``x`` with only dropout active -> ``(T, B, ...)``.

    Batch norm and everything else stay in eval mode; the passes are batched (up to ``max_batch``
    images per forward). Runs without gradients; every module's train/eval flag is restored.
    """
    if T < 1:
        raise ValueError(f"MC dropout needs T >= 1 samples, got {T}")
    flags = {m: m.training for m in model.modules()}
    try:
        model.eval()
        for m in model.modules():
            if isinstance(m, _DROPOUT_TYPES):
                m.train()
        with torch.no_grad():
            rep = x.repeat(T, *([1] * (x.ndim - 1)))
            out = torch.cat([model(chunk) for chunk in rep.split(max_batch)], dim=0)
    finally:
        for m, flag in flags.items():
            m.train(flag)
    return out.reshape(T, x.shape[0], *out.shape[1:])


class SegNet(nn.Module):
    """SegNet encoder/decoder: ``depth`` blocks of (conv3x3-BN-ReLU ×2, max-pool with switches), mirrored
    by max-unpool decoder blocks, then a 1x1 classifier. Channels ``width · 2**level``.

    ``nn.Dropout2d`` after every encoder block and every inner decoder block makes it a Bayesian
    SegNet for MC dropout (``mc_samples``); in eval mode the forward pass is deterministic.
    Parameters at the default config (width 16, depth 3): 146 k for 3 input channels and 6 classes.
    """

    def __init__(self, in_channels: int, num_classes: int, width: int = 16, depth: int = 3, dropout: float = 0.1) -> None:
        super().__init__()
        if depth < 1 or width < 1 or num_classes < 1 or in_channels < 1:
            raise ValueError("SegNet needs in_channels, num_classes, width, depth >= 1")
        self.in_channels, self.num_classes, self.depth = in_channels, num_classes, depth
        chans = [width * 2**i for i in range(depth)]
        self.encoders = nn.ModuleList(EncoderBlock(a, b) for a, b in zip([in_channels] + chans[:-1], chans))
        self.decoders = nn.ModuleList(DecoderBlock(chans[i], chans[max(i - 1, 0)]) for i in reversed(range(depth)))
        self.dropout = nn.Dropout2d(dropout)
        self.classifier = nn.Conv2d(chans[0], num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Class logits ``(B, num_classes, H, W)`` of input ``(B, in_channels, H, W)``."""
        check_channels(x, self.in_channels, "SegNet")
        check_divisible(x, 2**self.depth, "SegNet")
        stack = []
        for enc in self.encoders:
            _, x, switches = enc(x)
            stack.append(switches)
            x = self.dropout(x)
        return self.classifier(unpool_decode(self.decoders, x, stack, self.dropout))

    def mc_samples(self, x: torch.Tensor, T: int) -> torch.Tensor:
        """MC-dropout logits ``(T, B, C, H, W)``: dropout on, batch norm in eval mode, no gradients."""
        return mc_dropout_samples(self, x, T)
