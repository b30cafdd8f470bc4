"""Segmentation scores: confusion matrices and mean IoU (classes absent from both GT and prediction skipped)."""

from __future__ import annotations

import numpy as np
import torch


def confusion(pred: torch.Tensor | np.ndarray, target: torch.Tensor | np.ndarray, num_classes: int) -> np.ndarray:
    """(C, C) counts: rows ground truth, columns prediction."""
    p = torch.as_tensor(pred).reshape(-1).long()
    t = torch.as_tensor(target).reshape(-1).long()
    idx = t * num_classes + p
    return torch.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes).numpy()


def iou_per_class(conf: np.ndarray) -> np.ndarray:
    """IoU per class; NaN where the class is in neither ground truth nor prediction."""
    tp = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def mean_iou(conf: np.ndarray) -> float:
    """Mean IoU in percent over the classes that occur."""
    return float(np.nanmean(iou_per_class(conf)) * 100.0)
