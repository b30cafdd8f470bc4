"""The privileged switch: a reference front-end told, per pixel, which sensors the condition degrades.

Where exactly one sensor is degraded it takes the healthy expert alone; where neither (or both) is, its catalogue
entry's fusion rule over the two experts (Noisy-Or, δ = 1: the ``noisyor`` front-end). It reads the environment's
``info["degraded"]`` (``uno_gym.conditions.degraded_masks``), which the perception wrappers pass to every front-end
with ``reads_degraded = True``. Privileged: a reference for what switching can reach, never ranked.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from uno_gym.catalog import MODALITIES
from uno_gym.contract import FrontEnd
from uno_gym.fusion import get_fusion_rule


def _masks(degraded: Mapping[str, np.ndarray] | None, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Per modality a bool (B, 1, H, W) mask for probabilities of ``shape`` (B, C, H, W); ValueError if malformed.
    ``None``: nothing is known to be degraded (all False)."""
    b, _, h, w = shape
    if degraded is None:
        return {m: np.zeros((b, 1, h, w), np.bool_) for m in MODALITIES}
    if not isinstance(degraded, Mapping) or any(m not in degraded for m in MODALITIES):
        raise ValueError(f"the privileged switch reads the degradation masks: predict(rgb, depth, degraded={{"
                         f"{', '.join(repr(m) + ': bool (B, H, W)' for m in MODALITIES)}}}) (the environment's "
                         f"info['degraded']), got {type(degraded).__name__}")
    out = {}
    for m in MODALITIES:
        a = np.asarray(degraded[m])
        if a.ndim == 2:
            a = a[None]
        if a.shape != (b, h, w):
            raise ValueError(f"degraded[{m!r}] must be a bool ({b}, {h}, {w}) mask (or ({h}, {w})), got {a.shape}")
        out[m] = a.astype(np.bool_)[:, None]
    return out


class PrivilegedSwitch(FrontEnd):
    """``predict(rgb, depth, degraded)``: the healthy expert alone where one sensor is degraded, else the fusion;
    without ``degraded`` nothing is known to be degraded, so it is the fusion everywhere (the perception wrappers
    always pass the environment's masks, and refuse an environment without them)."""

    reads_degraded = True

    def __init__(self, name: str, experts: Mapping[str, object], fusion: str = "noisy_or") -> None:
        self.name = name
        self.experts = {m: experts[m] for m in MODALITIES}
        self.rule = get_fusion_rule(fusion)
        first = self.experts[MODALITIES[0]]
        self.num_classes, self.max_depth = first.num_classes, first.max_depth
        self.frame_size, self.class_names = first.frame_size, first.class_names

    def predict(self, rgb: np.ndarray, depth: np.ndarray, degraded: Mapping[str, np.ndarray] | None = None,
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        probs = {m: fe.predict(rgb, depth)[0] for m, fe in self.experts.items()}
        masks = _masks(degraded, probs["rgb"].shape)
        fused = self.rule({m: torch.from_numpy(p) for m, p in probs.items()}, validate=False).numpy()
        only_rgb = masks["depth"] & ~masks["rgb"]  # depth degraded, RGB healthy: the RGB expert alone
        only_depth = masks["rgb"] & ~masks["depth"]
        out = np.where(only_rgb, probs["rgb"], np.where(only_depth, probs["depth"], fused)).astype(np.float32)
        return out, {}

    def __deepcopy__(self, memo: dict) -> PrivilegedSwitch:
        return self  # like LearnedFrontEnd: nothing changes at inference

    def __repr__(self) -> str:
        return f"PrivilegedSwitch({self.name!r}, rule={self.rule.name!r})"
