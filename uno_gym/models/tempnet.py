"""TempNet: a shallow SegNet predicting a positive per-pixel temperature map, and its training loss."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import DecoderBlock, EncoderBlock, check_channels, check_divisible


class TempNet(nn.Module):
    """Spatial temperature network (paper §III-B): 2 down blocks, 2 up blocks (conv3x3-BN-ReLU ×2,
    max-pool / unpool with switches), a 1-channel head, ``ReLU + floor`` so that ``t >= floor > 0``.

    Input is the expert's own input; output ``t`` ``(B, 1, H, W)`` multiplies the expert's logits
    (``softmax(logits · t)``). H and W must be divisible by 4. 9.1 k parameters at width 8, RGB input.
    """

    depth = 2

    def __init__(self, in_channels: int, width: int = 8, floor: float = 0.3) -> None:
        super().__init__()
        if floor <= 0:
            raise ValueError(f"TempNet floor must be positive, got {floor}")
        self.in_channels, self.floor = in_channels, float(floor)
        self.down1 = EncoderBlock(in_channels, width)
        self.down2 = EncoderBlock(width, 2 * width)
        self.up2 = DecoderBlock(2 * width, width)
        self.up1 = DecoderBlock(width, width)
        self.head = nn.Conv2d(width, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Temperature map ``(B, 1, H, W)``, every value ``>= floor``."""
        check_channels(x, self.in_channels, "TempNet")
        check_divisible(x, 2**self.depth, "TempNet")
        _, x, s1 = self.down1(x)
        _, x, s2 = self.down2(x)
        x = self.up2(x, s2)
        x = self.up1(x, s1)
        return F.relu(self.head(x)) + self.floor


def tempnet_loss(
    logits: torch.Tensor, temperature: torch.Tensor, labels: torch.Tensor, ignore_index: int = -1
) -> torch.Tensor:
    """Mean per-pixel NLL of ``softmax(logits · t)`` (paper eq. 9-10); the expert's logits are detached,
    so only TempNet learns. ``labels`` ``(B, H, W)`` (``ignore_index`` pixels skipped)."""
    if temperature.ndim == 3:
        temperature = temperature.unsqueeze(1)
    if logits.shape[0] != temperature.shape[0] or logits.shape[2:] != temperature.shape[2:]:
        raise ValueError(f"temperature {tuple(temperature.shape)} does not match logits {tuple(logits.shape)}")
    return F.cross_entropy(logits.detach() * temperature, labels.long(), ignore_index=ignore_index)
