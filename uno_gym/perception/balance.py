"""Class weights for the segmentation loss, so the small classes a policy needs are not drowned out.

Median-frequency balancing (Eigen & Fergus 2015, used by SegNet) weights class c by
median(freq) / freq_c; its square root is the milder variant used here by default, which lifts
small classes (obstacle, pedestrian, lane marking) without wrecking the large ones.
"""

from __future__ import annotations

import numpy as np
import torch

CLASS_WEIGHTINGS = ("none", "median_freq", "sqrt_median_freq")
"""Valid values of ``TrainConfig.class_weighting``."""


def class_frequencies(segmentation: torch.Tensor | np.ndarray, num_classes: int) -> np.ndarray:
    """Fraction of labelled pixels of each class, shape ``(num_classes,)``; labels outside [0, C) raise."""
    labels = torch.as_tensor(segmentation).reshape(-1).long()
    if labels.numel() == 0:
        raise ValueError("class_frequencies: empty segmentation")
    lo, hi = int(labels.min()), int(labels.max())
    if lo < 0 or hi >= num_classes:
        raise ValueError(f"class_frequencies: labels span [{lo}, {hi}], expected within [0, {num_classes - 1}]")
    counts = torch.bincount(labels, minlength=num_classes).double().numpy()
    return counts / counts.sum()


def class_weights(frequencies: np.ndarray, mode: str = "sqrt_median_freq", max_weight: float = 10.0) -> np.ndarray:
    """Per-class loss weights from class frequencies; absent classes get weight 0.

    Weights are capped at ``max_weight`` times the smallest and scaled so that the expected weight of a
    pixel, sum_c freq_c w_c, is 1 (the loss keeps its scale and the learning rate its meaning).
    """
    if mode not in CLASS_WEIGHTINGS:
        raise ValueError(f"unknown class weighting {mode!r}; choose one of {list(CLASS_WEIGHTINGS)}")
    freq = np.asarray(frequencies, dtype=np.float64)
    if freq.ndim != 1 or np.any(freq < 0) or not np.isfinite(freq).all() or freq.sum() <= 0:
        raise ValueError("class_weights: frequencies must be a non-negative, finite 1-D array with a positive sum")
    present = freq > 0
    if mode == "none":
        return present.astype(np.float64)
    w = np.zeros_like(freq)
    w[present] = np.median(freq[present]) / freq[present]
    if mode == "sqrt_median_freq":
        w[present] = np.sqrt(w[present])
    w[present] = np.minimum(w[present], w[present].min() * max_weight)
    return w / float((freq * w).sum())
