"""FuseNet (Hazirbas et al. 2016): RGB-D segmentation by adding depth features into the RGB encoder."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import DecoderBlock, check_channels, check_divisible, stream_pair, unpool_decode
from .switches import pool_switches


class FuseNet(nn.Module):
    """Two SegNet encoders (RGB, depth); at the end of each encoder block, before pooling, the depth
    features are added into the RGB stream; one SegNet decoder on the RGB stream, unpooling with the
    RGB stream's pooling switches. ``forward(rgb, depth) -> logits (B, C, H, W)``.

    Parameters at the default config (width 18, depth 3, 6 classes): 276 k, against 292 k for the
    two SegNet experts together.
    """

    def __init__(
        self,
        num_classes: int,
        rgb_channels: int = 3,
        depth_channels: int = 1,
        width: int = 18,
        depth: int = 3,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.rgb_channels, self.depth_channels, self.depth = rgb_channels, depth_channels, depth
        chans = [width * 2**i for i in range(depth)]
        self.rgb_enc, self.depth_enc = stream_pair(rgb_channels, depth_channels, chans)
        self.decoders = nn.ModuleList(DecoderBlock(chans[i], chans[max(i - 1, 0)]) for i in reversed(range(depth)))
        self.dropout = nn.Dropout2d(dropout)
        self.classifier = nn.Conv2d(chans[0], num_classes, 1)
        self.tie_tolerance: tuple[float, float] | None = None
        """Its pooling tie tolerance (``switches.set_tie_tolerance``); None: the default at call time."""

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Class logits ``(B, C, H, W)`` from RGB ``(B, 3, H, W)`` and depth ``(B, 1, H, W)``."""
        check_channels(rgb, self.rgb_channels, "FuseNet", "rgb")
        check_channels(depth, self.depth_channels, "FuseNet", "depth")
        if rgb.shape[-2:] != depth.shape[-2:] or rgb.shape[0] != depth.shape[0]:
            raise ValueError(f"FuseNet: rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} differ in size")
        check_divisible(rgb, 2**self.depth, "FuseNet")
        x, d = rgb, depth
        stack = []
        for i, (enc_rgb, enc_d) in enumerate(zip(self.rgb_enc, self.depth_enc)):
            fd = enc_d(d)
            f = enc_rgb(x) + fd
            x, switches = pool_switches(f, self.tie_tolerance)
            stack.append(switches)
            x = self.dropout(x)
            if i < self.depth - 1:
                d = F.max_pool2d(fd, 2, 2)
        return self.classifier(unpool_decode(self.decoders, x, stack, self.dropout))
