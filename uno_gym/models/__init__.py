"""Segmentation networks: SegNet experts, TempNet, and the FuseNet / SSMA learned-fusion baselines."""

from .blocks import SSMABlock, count_parameters
from .config import KINDS, ModelConfig, build
from .fusenet import FuseNet
from .segnet import SegNet, mc_dropout_samples
from .ssma import SSMA
from .tempnet import TempNet, tempnet_loss

__all__ = [
    "KINDS",
    "SSMA",
    "FuseNet",
    "ModelConfig",
    "SSMABlock",
    "SegNet",
    "TempNet",
    "build",
    "count_parameters",
    "mc_dropout_samples",
    "tempnet_loss",
]
