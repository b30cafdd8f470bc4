"""Model sizes in one place (``ModelConfig``) and a factory for every network kind (``build``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from torch import nn

from . import switches
from .fusenet import FuseNet
from .segnet import SegNet
from .ssma import SSMA
from .tempnet import TempNet

RGB_CHANNELS = 3
DEPTH_CHANNELS = 1

KINDS = ("rgb", "depth", "tempnet_rgb", "tempnet_depth", "fusenet", "ssma")
"""Network kinds ``build`` knows: the two modality experts, their TempNets, the two learned fusions."""


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of every network, sized for a 2-core CPU at 64x64 inputs.

    These are the shipped perception's sizes. Parameter counts, 10 classes: SegNet rgb 37.0 k, depth
    36.9 k (73.8 k together), TempNet 5.2 k each, FuseNet 85.9 k, SSMA 86.2 k: the two learned fusions
    have the same budget, 1.16x the two experts together.
    """

    width: int = 8
    """SegNet experts: channels of the first encoder block (doubling per level)."""
    depth: int = 3
    """SegNet / FuseNet / SSMA: number of pooling levels; inputs must be divisible by 2**depth."""
    dropout: float = 0.1
    """Dropout2d probability in SegNet, FuseNet and SSMA (MC-dropout metrics sample with it)."""
    tempnet_width: int = 6
    """TempNet: channels of its first block (its second has twice as many)."""
    tempnet_floor: float = 0.3
    """TempNet: lower bound of the predicted temperature (ReLU + floor), keeps t > 0."""
    fusenet_width: int = 10
    """FuseNet: first-block channels, chosen so it has about the two experts' parameter count."""
    ssma_width: int = 6
    """SSMA: first-block channels, chosen so it has about the two experts' parameter count."""
    ssma_eta: int = 16
    """SSMA: gate bottleneck reduction η (hidden channels max(ssma_min_gate, 2C // η)); 16 as in the original."""
    ssma_min_gate: int = 8
    """SSMA: narrowest gate bottleneck; at small widths 2C // η would be 1-3 channels (rank-1 gates)."""
    tie_tolerance: tuple[float, float] = field(default_factory=lambda: switches.TIE_TOLERANCE)
    """Pooling switches: (absolute, relative) tie tolerance the networks train and run with (``models/switches.py``);
    today's ``TIE_TOLERANCE`` when built, recorded with the weights, ``LEGACY_TIE_TOLERANCE`` for older weights."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "tie_tolerance", switches.check_tolerance(self.tie_tolerance))

    def to_dict(self) -> dict:
        """The config as a plain dict (for JSON next to saved weights)."""
        return asdict(self)


def build(kind: str, cfg: ModelConfig | None = None, num_classes: int = 0) -> nn.Module:
    """Construct the network ``kind`` (one of ``KINDS``) with sizes from ``cfg``.

    ``rgb`` / ``depth``: SegNet on 3 / 1 channels; ``tempnet_rgb`` / ``tempnet_depth``: TempNet on
    3 / 1 channels (no classes); ``fusenet`` / ``ssma``: RGB-D models taking ``(rgb, depth)``.
    """
    cfg = cfg or ModelConfig()
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}; known: {list(KINDS)}")
    return switches.set_tie_tolerance(_construct(kind, cfg, num_classes), cfg.tie_tolerance)


def _construct(kind: str, cfg: ModelConfig, num_classes: int) -> nn.Module:
    if kind.startswith("tempnet_"):
        ch = RGB_CHANNELS if kind == "tempnet_rgb" else DEPTH_CHANNELS
        return TempNet(ch, width=cfg.tempnet_width, floor=cfg.tempnet_floor)
    if num_classes < 1:
        raise ValueError(f"build({kind!r}) needs num_classes >= 1, got {num_classes}")
    if kind in ("rgb", "depth"):
        ch = RGB_CHANNELS if kind == "rgb" else DEPTH_CHANNELS
        return SegNet(ch, num_classes, width=cfg.width, depth=cfg.depth, dropout=cfg.dropout)
    if kind == "fusenet":
        return FuseNet(num_classes, RGB_CHANNELS, DEPTH_CHANNELS, cfg.fusenet_width, cfg.depth, cfg.dropout)
    return SSMA(num_classes, RGB_CHANNELS, DEPTH_CHANNELS, cfg.ssma_width, cfg.depth, cfg.ssma_eta, cfg.dropout,
                cfg.ssma_min_gate)
