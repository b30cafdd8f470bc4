"""A custom fusion as a uno-gym plugin: per pixel, trust whichever shipped expert (RGB or depth) is more confident.

Run it through the whole study:

    uno-gym evaluate uno_gym/Drive-v0 --plugins examples/max_confidence_fusion.py \
        --front-ends maxconf,uno++ --conditions fog_0,blackout --seeds 1000
"""

from __future__ import annotations

import numpy as np

import uno_gym
from uno_gym.perception import load_front_end


class MaxConfidenceFusion(uno_gym.FrontEnd):
    """Both shipped experts; each pixel takes the distribution of the expert whose top class is more probable."""

    def __init__(self, env_family: str) -> None:
        self.rgb = load_front_end("rgb", env=env_family)
        self.depth = load_front_end("depth", env=env_family)
        # the wrapper checks these against the environment, as for the built-in front-ends
        self.num_classes, self.max_depth, self.frame_size = self.rgb.num_classes, self.rgb.max_depth, self.rgb.frame_size
        self.class_names = self.rgb.class_names

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        p_rgb, _ = self.rgb.predict(rgb, depth)
        p_depth, _ = self.depth.predict(rgb, depth)
        rgb_wins = p_rgb.max(axis=1, keepdims=True) >= p_depth.max(axis=1, keepdims=True)
        probs = np.where(rgb_wins, p_rgb, p_depth).astype(np.float32)
        return probs, {"rgb_share": rgb_wins.mean(axis=(1, 2, 3)).astype(np.float32)}


uno_gym.register_front_end("maxconf", MaxConfidenceFusion, inputs=("rgb", "depth"))
