"""The parts of a composite condition: (modality, corruption, severity), each optionally confined to a region.

A ``Part`` degrades one sensor stream with one corruption of ``uno_gym.degrade`` (built-in or registered with
``uno_gym.register_degradation``) at one severity, over the whole frame or inside a ``Region``. Regions live in
normalised image coordinates (x to the right, y down, both 0..1):

* ``Rect(x0, y0, x1, y1)``: a fixed rectangle;
* ``HalfPlane(side, at, span=None, key="split")``: ``x < at`` (``"left"``), ``x >= at`` (``"right"``), ``y < at``
  (``"top"``) or ``y >= at`` (``"bottom"``); with ``span=(lo, hi)`` the boundary is drawn uniformly in ``[lo, hi]``
  once per episode, and half-planes with the same ``key`` share the draw (``left`` and ``right`` of one key are
  exact complements);
* ``Patch(area)``: a random rectangle covering ``area`` of the frame, drawn once per episode for each part;
* ``MaskRegion(generator, key)``: ``generator(height, width, rng) -> bool (H, W)``, a callable or ``"module:attr"``,
  called once per episode.

Per-episode randomness comes from ``region_rng(seed, key)``: the environment passes a seed drawn with its sensor
noise seed, so a region moves between episodes and is the same for every front-end of one episode. Named regions
(``REGIONS``) are what composite condition names use: ``"blackout@left_moving+depth_dropout@right_moving"``.
"""

from __future__ import annotations

import functools
import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from uno_gym.catalog import MODALITIES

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
        from uno_gym.plugins import resolve_factory

        out = np.asarray(resolve_factory(self.generator)(height, width, rng))
        if out.shape != (height, width) or out.dtype != np.bool_:
            raise ValueError(f"mask generator {self.generator!r} must return a bool ({height}, {width}) array, got "
                             f"{out.dtype} {out.shape}")
        return out


def _depth_blackout(image: np.ndarray, severity: int, rng: np.random.Generator, max_depth: float = 50.0) -> np.ndarray:
    """A dead depth sensor: no return (0 m) over a random rectangle of 50% / 75% of the frame at severity 1 / 2, over
    all of it from 3 (the depth counterpart of the RGB ``blackout``)."""
    from uno_gym.degrade.checks import check_depth, check_rng
    from uno_gym.degrade.kernels import random_rectangle

    check_depth(image, max_depth)
    check_rng(rng)
    out = np.clip(image, 0.0, max_depth).astype(np.float32)
    if severity >= 3:
        out[:] = 0.0
        return out
    rows, cols = random_rectangle(image.shape[:2], (0.5, 0.75)[severity - 1], rng)
    out[rows, cols] = 0.0
    return out


PART_ONLY: dict[str, dict[str, Callable[..., np.ndarray]]] = {"rgb": {}, "depth": {"blackout": _depth_blackout}}
"""Degradations offered as parts of composite conditions only (not in ``uno_gym.degrade``'s tables): the dead depth
sensor of the complementary conditions. ``depth_blackout`` on its own is the one-part composite."""


def part_only_names() -> tuple[str, ...]:
    """The part-only degradations as part names (``"depth_blackout"``)."""
    return tuple(n if m == "rgb" else f"depth_{n}" for m, t in PART_ONLY.items() for n in t)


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


def valid_parts() -> list[str]:
    """Every part name a composite condition accepts: RGB corruptions bare, depth ones as ``depth_<name>``,
    registered degradations by their own name."""
    from uno_gym import degrade

    plugins = {n for m in MODALITIES for n in degrade.names(m) if degrade.registry.plugin_modality(n) == m}
    rgb = [n for n in (*degrade.names("rgb"), *PART_ONLY["rgb"]) if n not in plugins]
    depth = [f"depth_{n}" for n in (*degrade.names("depth"), *PART_ONLY["depth"]) if n not in plugins]
    return [*rgb, *depth, *sorted(plugins)]


@dataclass(frozen=True)
class Part:
    """One degradation of a composite condition: ``corruption`` of ``modality`` at ``severity``, in ``region``."""

    modality: str
    corruption: str
    severity: int = 3
    region: Region | None = None
    """None: the whole frame."""

    def __post_init__(self) -> None:
        from uno_gym import degrade
        from uno_gym.degrade.checks import check_severity

        if self.modality not in MODALITIES:
            raise ValueError(f"part modality must be one of {list(MODALITIES)}, got {self.modality!r}; "
                             f"valid parts: {valid_parts()}")
        if not isinstance(self.corruption, str) or (self.corruption not in degrade.names(self.modality)
                                                    and self.corruption not in PART_ONLY[self.modality]):
            raise ValueError(f"unknown {self.modality} part {self.corruption!r}; valid parts: {valid_parts()}")
        object.__setattr__(self, "severity", check_severity(self.severity))
        object.__setattr__(self, "region", region(self.region))

    @property
    def part_name(self) -> str:
        """The part as a condition name: ``"snow"``, ``"depth_shot_noise"``, a plugin's own name."""
        from uno_gym import degrade

        if self.modality == "depth" and degrade.registry.plugin_modality(self.corruption) != "depth":
            return f"depth_{self.corruption}"
        return self.corruption

    @property
    def label(self) -> str:
        """``part_name[:severity][@region]`` (severity shown unless 3)."""
        sev = "" if self.severity == 3 else f":{self.severity}"
        where = "" if self.region is None else f"@{region_name(self.region)}"
        return f"{self.part_name}{sev}{where}"

    def mask(self, height: int, width: int, seed: int) -> np.ndarray:
        """Where this part degrades in the episode of region seed ``seed`` (all True without a region; read-only)."""
        return _part_mask(self, int(height), int(width), int(seed))

    def apply(self, image: np.ndarray, rng: np.random.Generator, max_depth: float,
              mask: np.ndarray | None) -> np.ndarray:
        """The part applied to one frame of its modality; outside ``mask`` the input stays bit-exact."""
        from uno_gym import degrade

        kw: dict[str, Any] = {"max_depth": max_depth} if self.modality == "depth" else {}
        if self.corruption in PART_ONLY[self.modality] and self.corruption not in degrade.names(self.modality):
            out = PART_ONLY[self.modality][self.corruption](image, self.severity, rng, **kw)
        else:
            out = degrade.apply(self.corruption, image, self.severity, rng, modality=self.modality, **kw)
        if mask is None or self.region is None:
            return out
        return np.where(mask[..., None], out, image)


@functools.lru_cache(maxsize=512)
def _part_mask(part: Part, height: int, width: int, seed: int) -> np.ndarray:
    if part.region is None:
        out = np.ones((height, width), np.bool_)
    else:
        key = f"{part.region.key}/{part.part_name}" if part.region.per_part else part.region.key
        out = np.array(part.region.mask(height, width, region_rng(seed, key)), np.bool_)
    out.setflags(write=False)
    return out


_TOKEN = re.compile(r"^(?P<part>[^:@]+)(?::(?P<sev>[^:@]*))?(?:@(?P<region>[^:@]*))?$")


def parse_part(token: str) -> Part:
    """``"<part>[:<severity>][@<region>]"`` -> a ``Part``; ValueError naming the valid parts (or regions)."""
    from uno_gym import degrade

    m = _TOKEN.match(token or "")
    if not m:
        raise ValueError(f"bad part {token!r}: write <part>[:<severity>][@<region>]; valid parts: {valid_parts()}")
    name, sev, where = m.group("part"), m.group("sev"), m.group("region")
    if sev is not None and not re.fullmatch(r"[1-5]", sev):
        raise ValueError(f"bad severity {sev!r} in part {token!r}: severity must be an integer from 1 to 5")
    if (plugin := degrade.registry.plugin_modality(name)) is not None:
        modality, corruption = plugin, name
    elif name.startswith("depth_") and (name[len("depth_"):] in degrade.names("depth")
                                        or name[len("depth_"):] in PART_ONLY["depth"]):
        modality, corruption = "depth", name[len("depth_"):]
    elif name in degrade.names("rgb") or name in PART_ONLY["rgb"]:
        modality, corruption = "rgb", name
    else:
        raise ValueError(f"unknown part {name!r} in {token!r}; valid parts: {valid_parts()} (in-simulation fog is "
                         "the environment's fog argument, not a part)")
    try:
        reg = region(where) if where is not None else None
    except ValueError as err:
        raise ValueError(f"{err}; in part {token!r} (valid parts: {valid_parts()})") from None
    return Part(modality, corruption, 3 if sev is None else int(sev), reg)
