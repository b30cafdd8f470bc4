"""Sensor degradations for RGB and depth frames (ImageNet-C-style corruptions at severities 1..5).

``names(modality)`` lists the corruptions, ``apply(name, image, severity, rng, modality, max_depth)`` runs
one. The individual functions live in ``rgb`` and ``depth``; parameter tables in ``tables``.
"""

from __future__ import annotations

from uno_gym.degrade import depth, rgb, tables
from uno_gym.degrade.registry import DEPTH_CORRUPTIONS, MODALITIES, RGB_CORRUPTIONS, apply, names

__all__ = [
    "DEPTH_CORRUPTIONS",
    "MODALITIES",
    "RGB_CORRUPTIONS",
    "apply",
    "depth",
    "names",
    "rgb",
    "tables",
]
