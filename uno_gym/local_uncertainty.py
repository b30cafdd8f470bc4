"""Uncertainty resolved in space: UNO's deviation ratio per patch of the frame instead of per frame.

UNO's δ is one number per expert per frame, so a frame whose left half is dead lowers that expert's weight
everywhere, including where it is the only healthy sensor. Here each expert's per-pixel uncertainty maps (its
entropy and its TempNet's temperature, the paper's two metrics) are averaged over square patches, and each patch
is compared with in-distribution statistics *of the same patch position* (sky, horizon and road differ): the same
ratio as the paper's (``uncertainty._ratio``), min over the metrics, then upsampled bilinearly to a smooth δ map.
Pure tensor functions; ``LocalStats`` holds the fitted statistics (``uno-gym calibrate local`` writes them).

A stuck or dead sensor (depth flat-lined at one value, a black RGB region) leaves its expert confidently wrong: neither
its entropy nor its temperature rises there. ``input_contrast`` sees it from the input instead: the patch's mean
absolute gradient of the sensor image, which falls to zero where a sensor stops changing while the same patch
position has texture in distribution (where it is flat in distribution too, the sky, its statistics say so and δ stays
1). The ``-ic`` region front-ends min-combine it with the paper's two metrics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .uncertainty import METRIC_DIRECTION, _ratio

LOCAL_METRICS: tuple[str, ...] = ("temperature", "entropy")
"""The per-pixel metrics whose patch means give the local δ (the paper's choice, min(Ave.Temp, Ave.En), per patch)."""
INPUT_METRICS: tuple[str, ...] = ("input_contrast",)
"""Per-pixel metrics of the sensor image itself (not of an expert's output): ``input_contrast_map``."""
FITTED_METRICS: tuple[str, ...] = LOCAL_METRICS + INPUT_METRICS
"""What ``uno-gym calibrate local`` fits; each region front-end reads a subset (``catalog.Calibration.local_metrics``)."""
LOCAL_DIRECTION: dict[str, str] = {**METRIC_DIRECTION, "input_contrast": "falls"}
"""How each local metric moves under degradation (the input contrast falls where a sensor is stuck or dead)."""
PATCH_CANDIDATES: tuple[int, ...] = (4, 8, 16)
"""Patch sizes (pixels) among which ``uno-gym calibrate local`` chooses on validation degradations."""


def entropy_map(logits: torch.Tensor) -> torch.Tensor:
    """Per-pixel entropy of ``softmax(logits)`` over the class axis: ``(..., C, H, W) -> (..., H, W)``."""
    logp = torch.log_softmax(logits, dim=-3)
    return (logp.exp() * logp).sum(dim=-3).neg()


CONTRAST_FLOOR = 1e-3
"""Added to every contrast value: a patch that is exactly flat in distribution (clipped sky) then has a mean the
deviation ratio can divide by, and the same flat patch at test time is in distribution (δ = 1), not 0/0."""


def input_contrast_map(x: torch.Tensor) -> torch.Tensor:
    """Per-pixel contrast of a sensor image: mean over channels of ``|dI/dx| + |dI/dy|`` (forward differences, the
    last row / column repeated) plus ``CONTRAST_FLOOR``, ``(B, C, H, W) -> (B, H, W)``; the floor alone where the
    image does not change."""
    dx = (x[..., :, 1:] - x[..., :, :-1]).abs()
    dy = (x[..., 1:, :] - x[..., :-1, :]).abs()
    dx = torch.cat([dx, dx[..., :, -1:]], dim=-1)
    dy = torch.cat([dy, dy[..., -1:, :]], dim=-2)
    return (dx + dy).mean(dim=-3) + CONTRAST_FLOOR


def patch_means(maps: torch.Tensor, patch: int) -> torch.Tensor:
    """Means over ``patch`` x ``patch`` squares: ``(..., H, W) -> (..., H/patch, W/patch)``; ValueError unless the
    frame divides into whole patches."""
    h, w = maps.shape[-2:]
    if patch < 1 or h % patch or w % patch:
        raise ValueError(f"a {h}x{w} map does not divide into {patch}x{patch} patches; valid patch sizes divide "
                         f"both sides, e.g. {[p for p in PATCH_CANDIDATES if h % p == 0 and w % p == 0]}")
    lead = maps.shape[:-2]
    pooled = F.avg_pool2d(maps.reshape(-1, 1, h, w), patch)
    return pooled.reshape(*lead, h // patch, w // patch)


@dataclass(frozen=True)
class LocalStats:
    """In-distribution mean and spread of every expert's patch-mean metrics at every patch position."""

    patch: int
    """Patch side in pixels."""
    experts: tuple[str, ...]
    metrics: tuple[str, ...]
    mean: np.ndarray
    """``(E, M, h, w)``: per expert, metric and patch position, the mean of the patch means over the frames."""
    std: np.ndarray
    """``(E, M, h, w)``: their standard deviation (population)."""
    frames: int
    """How many frames they were fitted on."""

    def __post_init__(self) -> None:
        unknown = [m for m in self.metrics if m not in LOCAL_DIRECTION]
        if unknown:
            raise ValueError(f"unknown metric(s) {unknown}; known: {sorted(LOCAL_DIRECTION)}")
        shape = (len(self.experts), len(self.metrics))
        if self.mean.shape[:2] != shape or self.std.shape != self.mean.shape or self.mean.ndim != 4:
            raise ValueError(f"local statistics must be (experts, metrics, h, w) = {shape} + (h, w); got mean "
                             f"{self.mean.shape}, std {self.std.shape}")

    @property
    def grid(self) -> tuple[int, int]:
        """(h, w): patches per column and per row."""
        return int(self.mean.shape[2]), int(self.mean.shape[3])

    def subset(self, experts: Sequence[str], metrics: Sequence[str] | None = None) -> LocalStats:
        """The statistics of some experts (and metrics), in the given order (ValueError naming a missing one)."""
        metrics = self.metrics if metrics is None else tuple(metrics)
        missing = [e for e in experts if e not in self.experts] + [m for m in metrics if m not in self.metrics]
        if missing:
            raise ValueError(f"no local statistics for {missing}; have experts {list(self.experts)}, metrics "
                             f"{list(self.metrics)} (`uno-gym calibrate local` fits {list(FITTED_METRICS)})")
        idx = [self.experts.index(e) for e in experts]
        mdx = [self.metrics.index(m) for m in metrics]
        return LocalStats(self.patch, tuple(experts), metrics, self.mean[idx][:, mdx], self.std[idx][:, mdx],
                          self.frames)

    def to_dict(self) -> dict:
        return {"patch": self.patch, "experts": list(self.experts), "metrics": list(self.metrics),
                "frames": self.frames, "mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping) -> LocalStats:
        return cls(int(data["patch"]), tuple(data["experts"]), tuple(data["metrics"]),
                   np.asarray(data["mean"], dtype=np.float64), np.asarray(data["std"], dtype=np.float64),
                   int(data["frames"]))

    @classmethod
    def fit(cls, maps: Mapping[str, Mapping[str, np.ndarray]], patch: int,
            metrics: Sequence[str] = LOCAL_METRICS) -> LocalStats:
        """From per-pixel maps ``maps[expert][metric]`` ``(N, H, W)`` of in-distribution frames."""
        experts = tuple(maps)
        if not experts:
            raise ValueError("LocalStats.fit got no experts")
        means, stds, n = [], [], None
        for e in experts:
            rows_m, rows_s = [], []
            for m in metrics:
                if m not in maps[e]:
                    raise ValueError(f"LocalStats.fit: no {m!r} maps for expert {e!r}")
                grid = patch_means(torch.as_tensor(np.asarray(maps[e][m], dtype=np.float64)), patch).numpy()
                if n is not None and len(grid) != n:
                    raise ValueError(f"LocalStats.fit: {len(grid)} {e}/{m} maps, {n} for the others")
                n = len(grid)
                rows_m.append(grid.mean(axis=0))
                rows_s.append(grid.std(axis=0))
            means.append(rows_m)
            stds.append(rows_s)
        if not n:
            raise ValueError("LocalStats.fit got no frames")
        return cls(int(patch), experts, tuple(metrics), np.asarray(means), np.asarray(stds), int(n))


class LocalDelta:
    """δ maps from cached float32 statistics: ``(E, M, B, H, W)`` per-pixel metric maps -> ``(E, B, H, W)``."""

    def __init__(self, stats: LocalStats, experts: Sequence[str], metrics: Sequence[str] | None = None) -> None:
        self.stats = stats.subset(experts, metrics)
        self.patch = stats.patch
        self.mu = torch.tensor(self.stats.mean, dtype=torch.float32)[:, :, None]  # (E, M, 1, h, w)
        self.sd = torch.tensor(self.stats.std, dtype=torch.float32)[:, :, None]
        self.rises = torch.tensor([LOCAL_DIRECTION[m] == "rises" for m in self.stats.metrics]).reshape(1, -1, 1, 1, 1)

    def grid(self, maps: torch.Tensor) -> torch.Tensor:
        """Per-patch δ_min ``(E, B, h, w)`` of per-pixel maps ``(E, M, B, H, W)`` (metrics in ``self.stats.metrics``
        order); ValueError if the frame's patch grid is not the statistics' one."""
        values = patch_means(maps, self.patch)
        if tuple(values.shape[-2:]) != self.stats.grid:
            raise ValueError(f"frames of {tuple(maps.shape[-2:])} pixels give a {tuple(values.shape[-2:])} patch grid; "
                             f"the local statistics are for {self.stats.grid} patches of {self.patch} pixels")
        if self.mu.device != values.device:
            self.mu, self.sd, self.rises = (t.to(values.device) for t in (self.mu, self.sd, self.rises))
        return _ratio(values, self.mu, self.sd, self.rises, dtype=torch.float32).amin(dim=1)

    def __call__(self, maps: torch.Tensor) -> torch.Tensor:
        """Smooth per-pixel δ ``(E, B, H, W)``: the patch grid upsampled bilinearly to the frame."""
        grid = self.grid(maps)
        e, b, h, w = grid.shape
        size = tuple(maps.shape[-2:])
        up = F.interpolate(grid.reshape(e * b, 1, h, w), size=size, mode="bilinear", align_corners=False)
        return up.reshape(e, b, *size)
