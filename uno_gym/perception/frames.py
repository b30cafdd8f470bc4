"""The test frames of one condition, shared by the perception tables and figures."""

from __future__ import annotations

import numpy as np

from uno_gym import conditions as cond_lib
from uno_gym.catalog import MODALITIES


def condition_indices(test: dict[str, np.ndarray], cond: cond_lib.Condition,
                      max_frames: int | None = None) -> np.ndarray:
    """Indices of the test frames a condition uses: the frames rendered at its fog (fog 0 for a corruption);
    one per simulator state, so every condition covers the same states and scenes."""
    fog = cond.fog if cond.corruption is None else 0.0
    sel = np.flatnonzero(test["fog"] == fog)
    if not len(sel):
        raise ValueError(f"the test split has no frames at fog {fog:g} (has {sorted(set(test['fog'].tolist()))})")
    return sel[:max_frames]


def condition_frames(test: dict[str, np.ndarray], cond: cond_lib.Condition, max_depth: float,
                     seed: int, max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The test frames of one condition: fog conditions select the frames rendered at that fog; a corruption
    degrades the fog-0 frames (deterministically in ``seed`` and the condition name; a composite's regions are drawn
    per frame, as per episode in the environment)."""
    rgb, depth, seg, _ = condition_frames_and_masks(test, cond, max_depth, seed, max_frames)
    return rgb, depth, seg


def condition_frames_and_masks(test: dict[str, np.ndarray], cond: cond_lib.Condition, max_depth: float, seed: int,
                               max_frames: int | None = None
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``condition_frames`` and, per modality, the bool ``(N, H, W)`` masks of the pixels the condition degrades in
    each frame (``conditions.degraded_masks`` of the frame's region seed): what a diagnosis splits accuracy by."""
    sel = condition_indices(test, cond, max_frames)
    rgb, depth, seg = test["rgb"][sel], test["depth"][sel], test["segmentation"][sel]
    h, w = seg.shape[1:]
    region_seeds = [0] * len(sel)
    if cond.corruption is not None:
        rng = np.random.default_rng([seed, *cond.name.encode()])
        rgb, depth = rgb.copy(), depth.copy()
        regions = any(p.region is not None for p in cond.parts)  # a composite's regions move from frame to frame
        for i in range(len(sel)):
            region_seeds[i] = seed_i = int(rng.integers(2**63)) if regions else 0
            rgb[i], depth[i] = cond_lib.corrupt(cond, rgb[i], depth[i], rng, max_depth, seed_i)
    per_frame = [cond_lib.degraded_masks(cond, h, w, s) for s in region_seeds]
    masks = {m: np.stack([f[m] for f in per_frame]) if per_frame else np.zeros((0, h, w), np.bool_)
             for m in MODALITIES}
    return rgb, depth, seg, masks
