"""SSMA (Valada et al. 2019): RGB-D segmentation with self-supervised model adaptation fusion blocks."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import SSMABlock, check_channels, check_divisible, conv_stack, stream_pair


class SSMA(nn.Module):
    """Two encoders (RGB, depth) fused by SSMA blocks at the bottleneck and at every skip connection;
    a decoder that upsamples bilinearly and merges the fused skips (concat + conv stack).

    Encoder level ``i`` (channels ``width · 2**i``) ends in a 2x2 max-pool; the bottleneck is the pooled
    output of the last level (``H / 2**depth``). ``forward(rgb, depth) -> logits (B, C, H, W)``.
    Parameters at the default config (width 12, depth 3, η 16, 6 classes): 290 k, against 292 k for
    the two SegNet experts together.
    """

    def __init__(
        self,
        num_classes: int,
        rgb_channels: int = 3,
        depth_channels: int = 1,
        width: int = 12,
        depth: int = 3,
        eta: int = 16,
        dropout: float = 0.1,
        min_gate: int = 8,
    ) -> None:
        super().__init__()
        self.rgb_channels, self.depth_channels, self.depth = rgb_channels, depth_channels, depth
        chans = [width * 2**i for i in range(depth)]
        self.rgb_enc, self.depth_enc = stream_pair(rgb_channels, depth_channels, chans)
        self.skip_fusion = nn.ModuleList(SSMABlock(c, eta, min_gate) for c in chans)
        self.bottleneck_fusion = SSMABlock(chans[-1], eta, min_gate)
        # decoder level i: upsampled input (chans[i+1], or chans[-1] from the bottleneck) + skip chans[i]
        ups = chans[1:] + [chans[-1]]
        self.decoders = nn.ModuleList(conv_stack(u + c, c) for u, c in zip(ups, chans))
        self.dropout = nn.Dropout2d(dropout)
        self.classifier = nn.Conv2d(chans[0], num_classes, 1)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Class logits ``(B, C, H, W)`` from RGB ``(B, 3, H, W)`` and depth ``(B, 1, H, W)``."""
        check_channels(rgb, self.rgb_channels, "SSMA", "rgb")
        check_channels(depth, self.depth_channels, "SSMA", "depth")
        if rgb.shape[-2:] != depth.shape[-2:] or rgb.shape[0] != depth.shape[0]:
            raise ValueError(f"SSMA: rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} differ in size")
        check_divisible(rgb, 2**self.depth, "SSMA")
        x, d = rgb, depth
        skips = []
        for enc_rgb, enc_d, fuse in zip(self.rgb_enc, self.depth_enc, self.skip_fusion):
            fx, fd = enc_rgb(x), enc_d(d)
            skips.append(fuse(fx, fd))
            x, d = F.max_pool2d(fx, 2), F.max_pool2d(fd, 2)
        y = self.dropout(self.bottleneck_fusion(x, d))
        for i in reversed(range(self.depth)):
            skip = skips[i]
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = self.decoders[i](torch.cat([y, skip], dim=1))
            if i > 0:
                y = self.dropout(y)
        return self.classifier(y)
