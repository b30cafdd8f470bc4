"""Regions of a frame a composite condition's part may be confined to (normalised image coordinates: x to the
right, y down, both 0..1): ``Rect``, ``HalfPlane``, ``Patch``, ``MaskRegion``, and the named ``REGIONS``.

Per-episode randomness comes from ``region_rng(seed, key)`` (see ``uno_gym.conditions.parts``).
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from uno_gym.factories import resolve_factory

SIDES: tuple[str, ...] = ("left", "right", "top", "bottom")


def region_rng(seed: int, key: str) -> np.random.Generator:
    """The generator a region of ``key`` draws from in the episode whose region seed is ``seed``."""
    return np.random.default_rng([int(seed) % 2**63, zlib.crc32(key.encode())])


def _unit(name: str, v: object) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) or not 0 <= v <= 1:
        raise ValueError(f"region {name} must be a number within 0..1 (normalised image coordinates), got {v!r}")
    return float(v)


class Region:
    """Where a part applies; ``mask(height, width, rng) -> bool (H, W)``, True where the part degrades."""

    key: str = ""
    """Regions of one key draw the same per-episode values (``region_rng``)."""
    per_part: bool = False
    """Each part draws its own values (the key is suffixed with the part's name), so two parts with this region
    fall in independent places."""

    def mask(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError


def _grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates in 0..1: y (H, 1), x (1, W)."""
    return (np.arange(height)[:, None] + 0.5) / height, (np.arange(width)[None, :] + 0.5) / width


@dataclass(frozen=True)
class Rect(Region):
    """A fixed rectangle ``x0 <= x < x1``, ``y0 <= y < y1`` (pixel centres, normalised coordinates)."""

    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        for n in ("x0", "y0", "x1", "y1"):
            object.__setattr__(self, n, _unit(n, getattr(self, n)))
        if not (self.x0 < self.x1 and self.y0 < self.y1):
            raise ValueError(f"region Rect needs x0 < x1 and y0 < y1, got {self}")

    def mask(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        y, x = _grid(height, width)
        return (x >= self.x0) & (x < self.x1) & (y >= self.y0) & (y < self.y1)


@dataclass(frozen=True)
class HalfPlane(Region):
    """One side of a vertical or horizontal boundary at ``at``; with ``span`` the boundary is drawn per episode."""

    side: str
    at: float = 0.5
    span: tuple[float, float] | None = None
    """``(lo, hi)``: the boundary is uniform in ``[lo, hi]``, drawn once per episode (``at`` unused)."""
    key: str = "split"

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"region HalfPlane side must be one of {list(SIDES)}, got {self.side!r}")
        object.__setattr__(self, "at", _unit("at", self.at))
        if self.span is not None:
            if not (isinstance(self.span, (tuple, list)) and len(self.span) == 2):
                raise ValueError(f"region HalfPlane span must be a (lo, hi) pair within 0..1, got {self.span!r}")
            lo, hi = _unit("span", self.span[0]), _unit("span", self.span[1])
            if lo > hi:
                raise ValueError(f"region HalfPlane span needs lo <= hi, got {self.span!r}")
            object.__setattr__(self, "span", (lo, hi))
        if not isinstance(self.key, str) or not self.key:
            raise ValueError(f"region key must be a non-empty str, got {self.key!r}")

    def boundary(self, rng: np.random.Generator) -> float:
        """The boundary of this episode (``rng``: ``region_rng(seed, key)``)."""
        return self.at if self.span is None else float(rng.uniform(*self.span))

    def mask(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        at = self.boundary(rng)
        y, x = _grid(height, width)
        coord = x if self.side in ("left", "right") else y
        inside = coord < at if self.side in ("left", "top") else coord >= at
        return np.broadcast_to(inside, (height, width)).copy()


@dataclass(frozen=True)
class Patch(Region):
    """A random axis-aligned rectangle covering ``area`` of the frame (aspect ratio log-uniform in 1/2..2, position
    uniform), drawn once per episode, independently for each part."""

    area: float
    key: str = "patch"
    per_part: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "area", _unit("area", self.area))
        if not self.area > 0:
            raise ValueError(f"region Patch area must be within (0, 1], got {self.area!r}")

    def mask(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        aspect = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
        w = min(1.0, np.sqrt(self.area * aspect))
        h = min(1.0, self.area / w)
        w = min(1.0, self.area / h)
        x0, y0 = rng.uniform(0.0, 1.0 - w), rng.uniform(0.0, 1.0 - h)
        y, x = _grid(height, width)
        return np.broadcast_to((x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h), (height, width)).copy()


@dataclass(frozen=True)
class MaskRegion(Region):
    """A mask generator ``generator(height, width, rng) -> bool (H, W)``, called once per episode."""

    generator: Callable[..., np.ndarray] | str
    key: str = "mask"

    def __post_init__(self) -> None:
        if not (callable(self.generator) or (isinstance(self.generator, str) and self.generator.count(":") == 1)):
            raise ValueError(f"region MaskRegion needs a callable or a 'module:attr' string, got {self.generator!r}")
        if not isinstance(self.key, str) or not self.key:
            raise ValueError(f"region key must be a non-empty str, got {self.key!r}")

    def mask(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        out = np.asarray(resolve_factory(self.generator)(height, width, rng))
        if out.shape != (height, width) or out.dtype != np.bool_:
            raise ValueError(f"mask generator {self.generator!r} must return a bool ({height}, {width}) array, got "
                             f"{out.dtype} {out.shape}")
        return out


SPLIT_SPAN = (0.3, 0.7)
"""Where the moving split of the complementary conditions falls (normalised x), drawn per episode."""

REGIONS: dict[str, Region] = {
    "left": HalfPlane("left"), "right": HalfPlane("right"), "top": HalfPlane("top"), "bottom": HalfPlane("bottom"),
    "left_moving": HalfPlane("left", span=SPLIT_SPAN), "right_moving": HalfPlane("right", span=SPLIT_SPAN),
    "top_moving": HalfPlane("top", span=SPLIT_SPAN, key="split_y"),
    "bottom_moving": HalfPlane("bottom", span=SPLIT_SPAN, key="split_y"),
    "centre": Rect(0.25, 0.25, 0.75, 0.75),
    "patch25": Patch(0.25), "patch50": Patch(0.5), "patch75": Patch(0.75),
}
"""Named regions, usable after ``@`` in a composite condition name (``register_region`` adds more)."""


def register_region(name: str, region: Region) -> None:
    """Name a region for composite condition names (``"snow@NAME"``); ValueError for a bad name or region."""
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_]+", name):
        raise ValueError(f"region name must be letters, digits and '_', got {name!r}")
    if not isinstance(region, Region):
        raise ValueError(f"register_region takes a Region (Rect, HalfPlane, MaskRegion), got {type(region).__name__}")
    REGIONS[name] = region


def region(spec: str | Region | None) -> Region | None:
    """A region by name (``REGIONS``) or as given; ValueError naming the valid regions."""
    if spec is None or isinstance(spec, Region):
        return spec
    if isinstance(spec, str) and spec in REGIONS:
        return REGIONS[spec]
    raise ValueError(f"unknown region {spec!r}; valid regions: {list(REGIONS)} (or a Rect, HalfPlane or MaskRegion)")


def region_name(reg: Region) -> str:
    """The name of a region in ``REGIONS`` (else its repr)."""
    for n, r in REGIONS.items():
        if r is reg or r == reg:
            return n
    return repr(reg)
