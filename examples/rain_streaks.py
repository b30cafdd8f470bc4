"""A custom sensor degradation as a uno-gym plugin: rain streaks on the RGB camera.

    uno-gym evaluate uno_gym/Drive-v0 --plugins examples/rain_streaks.py \
        --front-ends uno++,depth --conditions fog_0,rain --seeds 1000
    uno-gym inspect show uno_gym/Drive-v0 --plugins examples/rain_streaks.py --condition rain
"""

from __future__ import annotations

import cv2
import numpy as np

import uno_gym

STREAKS = (20, 40, 70, 110, 160)
"""Streaks per 64x64 frame at severities 1-5 (scaled with the frame's area)."""


def rain(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Bright, slanted, semi-transparent streaks, then a slight blur (drops out of focus); uint8 in and out."""
    h, w = image.shape[:2]
    n = int(round(STREAKS[severity - 1] * h * w / 64 ** 2))
    layer = np.zeros((h, w), np.float32)
    angle = rng.uniform(-0.4, 0.4)  # one wind direction per frame
    length = max(2.0, 0.12 * h * (1 + 0.25 * severity))
    for x, y in zip(rng.uniform(0, w, n), rng.uniform(-length, h, n)):
        x2, y2 = x + length * np.sin(angle), y + length * np.cos(angle)
        cv2.line(layer, (int(x), int(y)), (int(x2), int(y2)), float(rng.uniform(0.5, 1.0)), 1, cv2.LINE_AA)
    layer = cv2.GaussianBlur(layer, (3, 3), 0)[..., None] * 0.6
    out = image.astype(np.float32) / 255.0 * (1 - 0.15 * severity / 5)  # overcast: a little darker
    out = out * (1 - layer) + layer * 0.85
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)


uno_gym.register_degradation("rain", rain, modality="rgb")
