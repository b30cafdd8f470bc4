"""Perception front-ends: what turns one RGB-D frame into class probabilities for a policy.

Every front-end is a ``uno_gym.FrontEnd`` (the contract, stated once in ``uno_gym.contract``); the oracle reads
the ground-truth segmentation instead (``predict_segmentation``). Learned front-ends run on a torch ``device``
(default ``"cpu"``) and always return NumPy arrays.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from uno_gym.catalog import ORACLE
from uno_gym.contract import FrontEnd  # the contract, re-exported here

DEVICE_CHOICES = "'cpu', 'cuda', 'cuda:N', 'mps', 'meta', 'auto' (cuda if available, else cpu) or a torch.device"
"""The devices ``check_device`` accepts, as listed in its error messages."""

if TYPE_CHECKING:
    import torch


def check_device(device: Any) -> torch.device:
    """``device`` as a ``torch.device`` (``"auto"``: cuda if available, else cpu); ValueError naming the choices."""
    import torch  # lazy: the oracle path needs no torch

    if isinstance(device, str) and device.strip().lower() == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not isinstance(device, (str, torch.device)):
        raise ValueError(f"device must be a string or torch.device, got {type(device).__name__}; valid: {DEVICE_CHOICES}")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as err:
        raise ValueError(f"unknown device {device!r}; valid: {DEVICE_CHOICES}") from err
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} needs CUDA, which this torch build/machine lacks; valid here: 'cpu', 'meta'")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) here (cuda:0..)")
    if dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ValueError(f"device {device!r} needs Apple MPS, which is not available here; valid here: 'cpu', 'meta'")
    return dev


class OracleFrontEnd(FrontEnd):
    """Ground truth as one-hot probabilities: the upper bound on what perception can give a policy."""

    name = ORACLE
    uses_segmentation = True

    def __init__(self, num_classes: int) -> None:
        if num_classes < 1:
            raise ValueError(f"num_classes must be positive, got {num_classes}")
        self.num_classes = int(num_classes)

    def predict_segmentation(self, seg: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Class ids (B,H,W) or (H,W) -> one-hot float32 (B,C,H,W)."""
        seg = np.asarray(seg)
        if seg.ndim == 2:
            seg = seg[None]
        if seg.ndim != 3 or not np.issubdtype(seg.dtype, np.integer):
            raise ValueError(f"segmentation must be integer (B,H,W) or (H,W), got {seg.dtype} {seg.shape}")
        if seg.min() < 0 or seg.max() >= self.num_classes:
            raise ValueError(f"segmentation ids must lie in 0..{self.num_classes - 1}")
        onehot = np.eye(self.num_classes, dtype=np.float32)[seg]  # B,H,W,C
        return np.ascontiguousarray(onehot.transpose(0, 3, 1, 2)), {}

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        raise ValueError("the oracle front-end reads ground-truth segmentation: use predict_segmentation(seg)")
