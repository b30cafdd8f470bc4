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
(``uno_gym.conditions.regions.REGIONS``) are what composite condition names use:
``"blackout@left_moving+depth_dropout@right_moving"``.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from uno_gym.catalog import MODALITIES

from .regions import (  # noqa: F401  (regions, re-exported: a part's region is part of its API)
    REGIONS,
    SIDES,
    SPLIT_SPAN,
    HalfPlane,
    MaskRegion,
    Patch,
    Rect,
    Region,
    region,
    region_name,
    region_rng,
    register_region,
)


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
