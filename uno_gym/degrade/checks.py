"""Input validation shared by all corruptions: one clear ValueError per kind of bad input."""

from __future__ import annotations

import numpy as np

MIN_SIDE = 8
"""Smallest image side accepted (kernels and patches need a few pixels to work on)."""


def check_severity(severity: object) -> int:
    """Return ``severity`` as an int; ValueError unless it is an integer (Python or NumPy, not a bool) from 1 to 5.

    The one severity check of the corruptions, the parts and the conditions (``uno_gym.conditions`` re-exports it)."""
    if isinstance(severity, (bool, np.bool_)) or not isinstance(severity, (int, np.integer)) or not 1 <= severity <= 5:
        raise ValueError(f"severity must be an integer from 1 to 5 (1, 2, 3, 4 or 5), got {severity!r} "
                         f"({type(severity).__name__})")
    return int(severity)


def check_rng(rng: object) -> np.random.Generator:
    """Raise unless ``rng`` is a ``np.random.Generator`` (the only source of randomness allowed)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(
            f"rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    return rng


def _describe(image: object) -> str:
    if isinstance(image, np.ndarray):
        return f"dtype {image.dtype}, shape {image.shape}"
    return f"type {type(image).__name__}"


def check_rgb(image: object) -> np.ndarray:
    """Raise unless ``image`` is a uint8 array of shape (H, W, 3) with H, W >= MIN_SIDE."""
    if (
        not isinstance(image, np.ndarray)
        or image.dtype != np.uint8
        or image.ndim != 3
        or image.shape[2] != 3
        or min(image.shape[:2]) < MIN_SIDE
    ):
        raise ValueError(
            f"rgb image must be a numpy uint8 array of shape (H, W, 3) with H, W >= {MIN_SIDE}; "
            f"got {_describe(image)}"
        )
    return image


def check_max_depth(max_depth: object) -> float:
    """Raise unless ``max_depth`` is a finite positive number."""
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, float, np.integer, np.floating)):
        raise ValueError(f"max_depth must be a positive finite number, got {max_depth!r}")
    if not np.isfinite(max_depth) or max_depth <= 0:
        raise ValueError(f"max_depth must be a positive finite number, got {max_depth!r}")
    return float(max_depth)


def check_depth(image: object, max_depth: object) -> tuple[np.ndarray, float]:
    """Raise unless ``image`` is a finite, non-negative float32 (H, W, 1) depth map; return it and max_depth.

    Values above ``max_depth`` are allowed (beyond the sensor's range) and are clipped by the corruptions.
    """
    md = check_max_depth(max_depth)
    if (
        not isinstance(image, np.ndarray)
        or image.dtype != np.float32
        or image.ndim != 3
        or image.shape[2] != 1
        or min(image.shape[:2]) < MIN_SIDE
    ):
        raise ValueError(
            f"depth image must be a numpy float32 array of shape (H, W, 1) in metres with "
            f"H, W >= {MIN_SIDE}; got {_describe(image)}"
        )
    if not np.isfinite(image).all():
        raise ValueError("depth image contains NaN or inf; expected finite depths in [0, max_depth] metres")
    low = float(image.min())
    if low < 0:
        raise ValueError(f"depth image contains negative depth (min {low:g}); expected values in [0, {md:g}]")
    return image, md
