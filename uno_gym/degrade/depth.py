"""Depth corruptions: ``f(image, severity, rng, max_depth=50.0) -> image`` on float32 (H, W, 1) metres.

Each validates its inputs, works on depth normalised by ``max_depth`` (so ``tables.DEPTH_TABLES`` is in
[0, 1] units), never modifies ``image``, draws randomness only from ``rng`` and returns a new finite
float32 array of the same shape clipped to [0, max_depth]. Zero depth means "no return" (missing data).
"""

from __future__ import annotations

import numpy as np

from uno_gym.degrade.checks import check_depth, check_rng, check_severity
from uno_gym.degrade.kernels import random_ellipses, random_rectangle
from uno_gym.degrade.tables import DEPTH_TABLES


def _prepare(name: str, image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float):
    """Validate inputs; return (parameters at ``severity``, normalised depth in [0, 1], max_depth)."""
    _, md = check_depth(image, max_depth)
    sev = check_severity(severity)
    check_rng(rng)
    norm = np.clip(image * np.float32(1.0 / md), 0.0, 1.0)
    return DEPTH_TABLES[name][sev - 1], norm, md


def _ceiling(max_depth: float) -> np.float32:
    """Largest float32 not above ``max_depth`` (so outputs never exceed it, even after rounding)."""
    top = np.float32(max_depth)
    return np.nextafter(top, np.float32(0)) if float(top) > max_depth else top


def _clipped(image: np.ndarray, max_depth: float) -> np.ndarray:
    """A clipped copy in metres, for corruptions that only replace some pixels (others stay bit-exact)."""
    return np.clip(image, np.float32(0), _ceiling(max_depth))


def _to_metres(norm: np.ndarray, max_depth: float) -> np.ndarray:
    return np.clip(norm * np.float32(max_depth), np.float32(0), _ceiling(max_depth)).astype(np.float32)


def gaussian_noise(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """Additive Gaussian range noise with sigma given as a fraction of ``max_depth``."""
    sigma, d, md = _prepare("gaussian_noise", image, severity, rng, max_depth)
    return _to_metres(d + np.float32(sigma) * rng.standard_normal(d.shape, dtype=np.float32), md)


def shot_noise(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """Poisson noise on normalised depth: ``Poisson(d * c) / c`` (noise grows with range)."""
    c, d, md = _prepare("shot_noise", image, severity, rng, max_depth)
    return _to_metres(rng.poisson(d * c).astype(np.float32) / np.float32(c), md)


def impulse_noise(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """Salt-and-pepper: a fraction of pixels set to ``max_depth`` (salt) or 0 (pepper), half each."""
    amount, _, md = _prepare("impulse_noise", image, severity, rng, max_depth)
    out = _clipped(image, md)
    u = rng.random(out.shape, dtype=np.float32)
    out[u < amount * 0.5] = 0.0
    out[(u >= amount * 0.5) & (u < amount)] = _ceiling(md)
    return out


def holes(image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0) -> np.ndarray:
    """Missing-data patches: random ellipses (radius a fraction of ``min(H, W)``) set to 0."""
    p, _, md = _prepare("holes", image, severity, rng, max_depth)
    out = _clipped(image, md)
    mask = random_ellipses(out.shape[:2], p.holes, p.radius * min(out.shape[:2]), 0.5, rng)
    out[mask > 0] = 0.0
    return out


def quantization(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """Coarse depth resolution: round to one of ``levels`` evenly spaced values over [0, max_depth]."""
    levels, d, md = _prepare("quantization", image, severity, rng, max_depth)
    steps = np.float32(levels - 1)
    return _to_metres(np.rint(d * steps) / steps, md)


def dropout(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """Random pixel dropout: a fraction of pixels set to 0 (no return)."""
    fraction, _, md = _prepare("dropout", image, severity, rng, max_depth)
    out = _clipped(image, md)
    out[rng.random(out.shape, dtype=np.float32) < fraction] = 0.0
    return out


def signal_loss(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """No signal: a random rectangle (50% / 75% of the frame at severity 1 / 2, all of it from 3) returns uniform
    random ranges over [0, max_depth) (a validation sensor failure, not a study condition)."""
    fraction, _, md = _prepare("signal_loss", image, severity, rng, max_depth)
    rows, cols = random_rectangle(image.shape[:2], fraction, rng)
    out = _clipped(image, md)
    block = out[rows, cols]
    out[rows, cols] = _to_metres(rng.random(block.shape, dtype=np.float32), md)
    return out


def flatline(
    image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0
) -> np.ndarray:
    """A stuck sensor: a random rectangle (50% / 75% at severity 1 / 2, the whole frame from 3) returns half of
    ``max_depth`` (a validation sensor failure, not a study condition)."""
    fraction, _, md = _prepare("flatline", image, severity, rng, max_depth)
    rows, cols = random_rectangle(image.shape[:2], fraction, rng)
    out = _clipped(image, md)
    out[rows, cols] = np.float32(0.5 * md)
    return out
