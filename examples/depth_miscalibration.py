"""Custom depth-sensor faults as a uno-gym plugin: a mis-calibrated depth scale and a smeared depth map.

Neither is in the study grid, the validation degradations or any schedule, so they make a held-out check
of a fusion front-end (README "Held-out check"):

    uno-gym evaluate uno_gym/Drive-v0 --plugins examples/depth_miscalibration.py \
        --front-ends uno++,depth --conditions fog_0,depth_bias,depth_smear --seeds 1000
"""

from __future__ import annotations

import cv2
import numpy as np

import uno_gym

SCALE = (0.9, 0.8, 0.7, 0.6, 0.5)
"""Factor on every range reading at severities 1-5: the sensor reports surfaces nearer than they are."""
SMEAR = (0.6, 1.0, 1.5, 2.2, 3.0)
"""Gaussian blur sigma (pixels of a 64x64 frame, scaled with its width) at severities 1-5: mixed pixels at edges."""


def depth_bias(image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0) -> np.ndarray:
    """A wrong scale calibration: every reading times ``SCALE[severity - 1]`` (missing returns stay 0)."""
    del rng  # deterministic
    return np.clip(image * np.float32(SCALE[severity - 1]), 0.0, max_depth).astype(np.float32)


def depth_smear(image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0) -> np.ndarray:
    """Edge smearing (flying pixels between foreground and background): a Gaussian blur of the range map."""
    del rng  # deterministic
    sigma = SMEAR[severity - 1] * image.shape[1] / 64
    out = cv2.GaussianBlur(image[..., 0], (0, 0), sigma)[..., None]
    return np.clip(out, 0.0, max_depth).astype(np.float32)


uno_gym.register_degradation("depth_bias", depth_bias, modality="depth")
uno_gym.register_degradation("depth_smear", depth_smear, modality="depth")
