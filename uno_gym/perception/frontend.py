"""Perception front-ends: what turns one RGB-D frame into class probabilities for a policy.

Every front-end has ``predict(rgb, depth) -> (probs, deltas)``: ``rgb`` uint8 (B,H,W,3) or (H,W,3),
``depth`` float32 metres (B,H,W,1) or (H,W,1); ``probs`` float32 (B,C,H,W) summing to one over C;
``deltas`` maps expert name -> float32 (B,) deviation ratios (empty for non-UNO front-ends).
The oracle instead reads the ground-truth segmentation (``predict_segmentation``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

FRONT_END_NAMES: tuple[str, ...] = (
    "rgb", "depth", "softmult", "softmult_t", "noisyor", "noisyor_t", "fusenet", "ssma", "uno", "uno++",
)
"""Learned front-ends shipped per environment (``load_front_end``); ``"oracle"`` is the ground truth."""
ORACLE = "oracle"


@runtime_checkable
class FrontEnd(Protocol):
    """A perception front-end: RGB-D batch in, fused class probabilities (and deviation ratios) out."""

    name: str
    num_classes: int

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]: ...


class OracleFrontEnd:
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
