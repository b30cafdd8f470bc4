"""Scene-level bootstrap for segmentation scores: frames of one scene are correlated, so scenes are resampled.

Every figure of the perception tables (a cell's mIoU, an average over conditions, a ratio or gap between
methods, a mean deviation ratio) is a function of per-scene sums (confusion matrices, δ sums, frame counts).
One set of multinomial scene weights is drawn per evaluation and applied to every method and condition, so
paired figures (UNO++ / best learned fusion, UNO++ minus the best model) keep their pairing in every draw.
"""

from __future__ import annotations

import numpy as np
import torch

from .dataset import LEGACY_SCENE

DRAWS = 1000
"""Bootstrap draws per evaluation."""
LEVEL = 0.95
"""Coverage of the reported percentile intervals."""


def scene_units(scene: np.ndarray, state_id: np.ndarray) -> tuple[np.ndarray, int, str]:
    """Per frame, the index (0..S-1) of its bootstrap unit; S; and the unit's name. The unit is the scene;
    a legacy split without scene ids falls back to the simulator state (anti-conservative, and named so)."""
    scene = np.asarray(scene)
    if len(scene) and np.all(scene != LEGACY_SCENE):
        _, units = np.unique(scene, return_inverse=True)
        return units.astype(np.int64), int(units.max()) + 1, "scene"
    _, units = np.unique(np.asarray(state_id), return_inverse=True)
    return units.astype(np.int64), int(units.max()) + 1 if len(units) else 0, "state"


def unit_confusion(pred: torch.Tensor | np.ndarray, target: torch.Tensor | np.ndarray, units: np.ndarray,
                   num_units: int, num_classes: int) -> np.ndarray:
    """(S, C, C) confusion counts per unit (rows ground truth, columns prediction); ``units`` holds one unit
    index per image of the batch."""
    p = torch.as_tensor(pred).long()
    t = torch.as_tensor(target).long()
    u = torch.as_tensor(np.asarray(units), dtype=torch.long).view(-1, *([1] * (p.dim() - 1))).expand_as(p)
    idx = (u * num_classes + t) * num_classes + p
    counts = torch.bincount(idx.reshape(-1), minlength=num_units * num_classes * num_classes)
    return counts.reshape(num_units, num_classes, num_classes).numpy()


def unit_sums(values: np.ndarray, units: np.ndarray, num_units: int) -> np.ndarray:
    """Per-unit sums of one value per image (e.g. a deviation ratio)."""
    return np.bincount(np.asarray(units), weights=np.asarray(values, dtype=float), minlength=num_units)


def resample_weights(num_units: int, draws: int = DRAWS, seed: int = 0) -> np.ndarray:
    """(draws, S) multinomial counts: how often each unit appears in each bootstrap resample."""
    if num_units <= 0:
        raise ValueError("the bootstrap needs at least one scene")
    rng = np.random.default_rng([seed, num_units, draws])
    return rng.multinomial(num_units, np.full(num_units, 1.0 / num_units), size=draws).astype(float)


def resampled_confusions(unit_conf: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(draws, C, C) confusions of every resample."""
    return np.einsum("bs,scd->bcd", weights, unit_conf.astype(float))


def iou_samples(confs: np.ndarray) -> np.ndarray:
    """(..., C) IoU per class of a stack of confusions; NaN where a class is in neither GT nor prediction."""
    tp = np.diagonal(confs, axis1=-2, axis2=-1)
    union = confs.sum(-2) + confs.sum(-1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / np.where(union > 0, union, 1), np.nan)


def miou_samples(confs: np.ndarray) -> np.ndarray:
    """(...) mean IoU in percent over the classes that occur, per confusion of the stack."""
    iou = iou_samples(confs)
    present = ~np.isnan(iou)
    return 100.0 * np.where(present, iou, 0.0).sum(-1) / np.maximum(present.sum(-1), 1)


def ratio_of_sums(unit_num: np.ndarray, unit_den: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(draws,) resampled ratio sum(num) / sum(den), e.g. the mean deviation ratio over frames."""
    return (weights @ unit_num) / np.maximum(weights @ unit_den, 1e-12)


def interval(samples: np.ndarray, level: float = LEVEL) -> list[float] | None:
    """The percentile interval [lo, hi] of bootstrap samples (NaN draws dropped); None if none is finite."""
    s = np.asarray(samples, dtype=float)
    s = s[np.isfinite(s)]
    if not len(s):
        return None
    a = (1.0 - level) / 2.0
    return [float(np.quantile(s, a)), float(np.quantile(s, 1.0 - a))]
