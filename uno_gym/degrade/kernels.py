"""Resolution scaling and cached convolution kernels (motion line, anti-aliased disk)."""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from uno_gym.degrade.tables import REFERENCE_SIZE


def scale(image: np.ndarray) -> float:
    """Factor that maps ImageNet-C pixel sizes (224-pixel images) to this image: ``min(H, W) / 224``."""
    return min(image.shape[:2]) / REFERENCE_SIZE


def motion_kernel(radius: float, sigma: float, angle_deg: float) -> np.ndarray:
    """Normalised one-sided motion-blur kernel: Gaussian-weighted line of ``radius`` pixels at an angle."""
    return _motion_kernel(round(float(radius), 2), round(float(sigma), 2), int(round(angle_deg)))


@lru_cache(maxsize=4096)
def _motion_kernel(radius: float, sigma: float, angle_deg: int) -> np.ndarray:
    half = int(math.ceil(radius))
    size = 2 * half + 1
    t = np.arange(0.0, radius + 1e-9, 0.25)
    weights = np.exp(-(t**2) / (2.0 * sigma**2))
    angle = math.radians(angle_deg)
    xs = half + t * math.cos(angle)
    ys = half - t * math.sin(angle)
    x0 = np.clip(np.floor(xs).astype(int), 0, size - 1)
    y0 = np.clip(np.floor(ys).astype(int), 0, size - 1)
    fx, fy = xs - x0, ys - y0
    kernel = np.zeros((size, size), np.float64)
    x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
    # bilinear splat of each sample onto its four neighbouring cells
    np.add.at(kernel, (y0, x0), weights * (1 - fx) * (1 - fy))
    np.add.at(kernel, (y0, x1), weights * fx * (1 - fy))
    np.add.at(kernel, (y1, x0), weights * (1 - fx) * fy)
    np.add.at(kernel, (y1, x1), weights * fx * fy)
    kernel = (kernel / kernel.sum()).astype(np.float32)
    kernel.setflags(write=False)
    return kernel


def disk_kernel(radius: float, alias_sigma: float) -> np.ndarray:
    """Normalised anti-aliased disk of ``radius`` pixels, smoothed by a 3x3 Gaussian (defocus blur)."""
    return _disk_kernel(round(float(radius), 2), round(float(alias_sigma), 3))


@lru_cache(maxsize=1024)
def _disk_kernel(radius: float, alias_sigma: float) -> np.ndarray:
    half = int(math.ceil(radius)) + 1
    ax = np.arange(-half, half + 1, dtype=np.float32)
    dist = np.sqrt(ax[None, :] ** 2 + ax[:, None] ** 2)
    kernel = np.clip(radius + 0.5 - dist, 0.0, 1.0).astype(np.float32)
    kernel /= kernel.sum()
    kernel = cv2.GaussianBlur(kernel, (3, 3), alias_sigma)
    kernel /= kernel.sum()
    kernel.setflags(write=False)
    return kernel


def random_ellipses(shape: tuple[int, int], count: int, radius: float, spread: float,
                    rng: np.random.Generator) -> np.ndarray:
    """A float32 (H, W) mask of ``count`` filled ellipses at random places and angles, each semi-axis
    ``radius`` times a factor uniform in [1 - spread, 1 + spread] (holes in depth, dirt on a lens)."""
    h, w = shape
    mask = np.zeros((h, w), np.float32)
    for _ in range(count):
        centre = (int(rng.integers(w)), int(rng.integers(h)))
        axes = tuple(max(1, round(radius * rng.uniform(1 - spread, 1 + spread))) for _ in range(2))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
    return mask


def random_rectangle(shape: tuple[int, int], fraction: float, rng: np.random.Generator) -> tuple[slice, slice]:
    """Rows and columns of a random axis-aligned rectangle covering ``fraction`` of an (H, W) frame, with the
    frame's aspect ratio; the whole frame (and no draw from ``rng``) when ``fraction >= 1``."""
    h, w = shape
    if fraction >= 1.0:
        return slice(0, h), slice(0, w)
    side = math.sqrt(fraction)
    bh, bw = max(1, round(h * side)), max(1, round(w * side))
    y0, x0 = int(rng.integers(h - bh + 1)), int(rng.integers(w - bw + 1))
    return slice(y0, y0 + bh), slice(x0, x0 + bw)
