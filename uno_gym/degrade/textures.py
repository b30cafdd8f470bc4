"""Procedural textures for the weather corruptions: plasma fractal (fog), ice crystals (frost), snow layer.

Everything is generated with NumPy/OpenCV, no external files. Frost textures are a small fixed bank per
image size (like ImageNet-C's six frost photos), built once from fixed seeds and cached; per call only a
random crop/flip is drawn from the caller's ``rng``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from uno_gym.degrade.kernels import motion_kernel
from uno_gym.degrade.tables import REFERENCE_SIZE, SnowParams

FROST_SEEDS = (11, 23, 37, 41)
"""Seeds of the frost texture bank (fixed: the textures play the role of ImageNet-C's frost photos)."""
FROST_TINT = np.array([0.82, 0.9, 1.0], np.float32)
"""Frost colour (RGB), a pale ice blue."""


def plasma_fractal(size: int, decay: float, rng: np.random.Generator) -> np.ndarray:
    """Toroidal diamond-square plasma of shape (size, size) in [0, 1]; larger ``decay`` is smoother.

    ``size`` is rounded up to a power of two. Each octave halves the grid spacing and adds uniform noise
    whose amplitude shrinks by ``1 / decay``.
    """
    target = 1 << max(1, math.ceil(math.log2(max(2, size))))
    grid = np.zeros((1, 1), np.float32)
    wibble = 1.0
    n = 1
    while n < target:
        wibble /= decay
        noise = rng.random((3, n, n), dtype=np.float32) * (2.0 * wibble) - wibble
        right = np.roll(grid, -1, axis=1)
        down = np.roll(grid, -1, axis=0)
        centres = (grid + right + down + np.roll(right, -1, axis=0)) * 0.25 + noise[0]
        # diamond step: edge midpoints average their two grid ends and the two adjacent centres
        top = (grid + right + centres + np.roll(centres, 1, axis=0)) * 0.25 + noise[1]
        left = (grid + down + centres + np.roll(centres, 1, axis=1)) * 0.25 + noise[2]
        new = np.empty((2 * n, 2 * n), np.float32)
        new[0::2, 0::2] = grid
        new[0::2, 1::2] = top
        new[1::2, 0::2] = left
        new[1::2, 1::2] = centres
        grid, n = new, 2 * n
    grid -= grid.min()
    grid /= max(float(grid.max()), 1e-12)
    return grid


def snow_layer(height: int, width: int, params: SnowParams, rng: np.random.Generator) -> np.ndarray:
    """Snow flakes in [0, 1], shape (H, W): zoomed Gaussian field, thresholded, motion-blurred into streaks.

    Flake size is set by ``params.zoom`` in pixels (kept, so flakes stay visible on small frames); the streak
    length and blur are scaled by ``min(H, W) / 224``.
    """
    s = min(height, width) / REFERENCE_SIZE
    sh = max(2, math.ceil(height / params.zoom))
    sw = max(2, math.ceil(width / params.zoom))
    field = rng.normal(params.loc, params.scale, (sh, sw)).astype(np.float32)
    field = cv2.resize(field, (width, height), interpolation=cv2.INTER_CUBIC)
    field[field < params.threshold] = 0.0
    np.clip(field, 0.0, 1.0, out=field)
    kernel = motion_kernel(
        max(2.0, params.blur_radius * s), max(0.5, params.blur_sigma * s), rng.uniform(-135.0, -45.0)
    )
    return cv2.filter2D(field, -1, kernel, borderType=cv2.BORDER_REFLECT)


@lru_cache(maxsize=16)
def frost_bank(height: int, width: int) -> tuple[np.ndarray, ...]:
    """Fixed frost textures (float32 RGB in [0, 1]) a bit larger than (height, width), to crop from."""
    th, tw = height + height // 2 + 1, width + width // 2 + 1
    s = min(height, width) / REFERENCE_SIZE
    bank = []
    for seed in FROST_SEEDS:
        tex = _frost_texture(th, tw, s, np.random.default_rng(seed))
        tex.setflags(write=False)
        bank.append(tex)
    return tuple(bank)


def _frost_texture(h: int, w: int, s: float, rng: np.random.Generator) -> np.ndarray:
    """Ice crystals (thin branching star-shaped lines) over a faint, dark plasma haze, slightly blurred.

    Gaps stay dark so the frost layer brightens only where crystals are (as in frost photos).
    """
    canvas = np.zeros((h, w), np.float32)
    mean_len = 40.0 * s
    n_crystals = max(6, int(0.8 * h * w / max(mean_len, 3.0) ** 2))
    for _ in range(n_crystals):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        length = max(3.0, rng.uniform(0.4, 1.6) * mean_len)
        value = float(rng.uniform(0.6, 1.0))
        arms = int(rng.integers(4, 7))
        base = rng.uniform(0, 2 * math.pi)
        for k in range(arms):
            a = base + 2 * math.pi * k / arms + rng.uniform(-0.3, 0.3)
            arm = length * rng.uniform(0.5, 1.0)
            ex, ey = cx + arm * math.cos(a), cy + arm * math.sin(a)
            _line(canvas, cx, cy, ex, ey, value)
            for frac in (0.45, 0.75):  # side twigs at +-50 degrees
                px, py = cx + frac * arm * math.cos(a), cy + frac * arm * math.sin(a)
                twig = 0.35 * arm
                for sign in (-1.0, 1.0):
                    b = a + sign * 0.87
                    _line(canvas, px, py, px + twig * math.cos(b), py + twig * math.sin(b), 0.8 * value)
    canvas = cv2.GaussianBlur(canvas, (0, 0), max(0.5, 0.8 * s))
    haze = cv2.resize(plasma_fractal(max(h, w), 1.8, rng)[: max(h, w), : max(h, w)], (w, h))
    gray = np.clip(0.03 + 0.12 * haze + 1.2 * canvas, 0.0, 1.0)
    return (gray[..., None] * FROST_TINT).astype(np.float32)


def _line(canvas: np.ndarray, x0: float, y0: float, x1: float, y1: float, value: float) -> None:
    cv2.line(canvas, (int(x0), int(y0)), (int(x1), int(y1)), value, 1, cv2.LINE_AA)
