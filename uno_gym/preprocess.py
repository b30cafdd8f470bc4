"""Sensor arrays to model inputs: uint8 RGB and metric depth (NumPy, HWC) -> float tensors (NCHW).

Every model takes RGB ``(B, 3, H, W)`` in [0, 1] and depth ``(B, 1, H, W)`` as metres / ``max_depth``
clipped to [0, 1]; this module is the one place that conversion happens.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def _batched(a: np.ndarray, channels: int, name: str) -> np.ndarray:
    """``(H, W, c)`` or ``(B, H, W, c)`` -> ``(B, H, W, c)``; ValueError for any other shape."""
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] != channels:
        raise ValueError(f"{name} must be (H, W, {channels}) or (B, H, W, {channels}), got shape {a.shape}")
    if 0 in a.shape:
        raise ValueError(f"{name} is empty: shape {a.shape}")
    return a


def rgb_to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """uint8 RGB ``(H,W,3)`` / ``(B,H,W,3)`` -> float32 ``(B, 3, H, W)`` in [0, 1]."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (0-255), got dtype {rgb.dtype}")
    rgb = _batched(rgb, 3, "rgb")
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(0, 3, 1, 2))).float().div_(255.0)


def depth_to_tensor(depth: np.ndarray, max_depth: float) -> torch.Tensor:
    """Metric depth ``(H,W,1)`` / ``(B,H,W,1)`` -> float32 ``(B, 1, H, W)``: metres / max_depth in [0, 1].

    Values beyond ``max_depth`` (sky, far plane) clip to 1, negative ones (noise) to 0; NaN is read as
    a missing return and set to 0, as depth sensors report it; +inf counts as far (1).
    """
    try:
        md = float(max_depth)
    except (TypeError, ValueError):
        md = float("nan")
    if not (math.isfinite(md) and md > 0):
        raise ValueError(f"max_depth must be a positive finite number, got {max_depth!r}")
    depth = np.asarray(depth)
    if not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
        raise ValueError(f"depth must be numeric (metres), got dtype {depth.dtype}")
    depth = _batched(depth, 1, "depth").astype(np.float32, copy=False)
    d = np.nan_to_num(depth, nan=0.0, posinf=md, neginf=0.0) / np.float32(md)
    d = np.clip(d, 0.0, 1.0)
    return torch.from_numpy(np.ascontiguousarray(d.transpose(0, 3, 1, 2)))


def to_tensors(rgb_uint8: np.ndarray, depth_metres: np.ndarray, max_depth: float) -> tuple[torch.Tensor, torch.Tensor]:
    """RGB and depth observations -> ``(rgb (B,3,H,W), depth (B,1,H,W))`` float32 model inputs.

    Accepts single frames ``(H, W, c)`` or batches ``(B, H, W, c)``; both must agree in B, H and W.
    """
    rgb = rgb_to_tensor(rgb_uint8)
    depth = depth_to_tensor(depth_metres, max_depth)
    if rgb.shape[0] != depth.shape[0] or rgb.shape[-2:] != depth.shape[-2:]:
        raise ValueError(f"rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} (as B, C, H, W) differ in batch or size")
    return rgb, depth
