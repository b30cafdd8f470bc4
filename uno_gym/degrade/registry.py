"""Corruption registry: names per modality and ``apply`` dispatching by name with validation."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from uno_gym import catalog
from uno_gym.degrade import depth, rgb
from uno_gym.degrade.checks import check_depth, check_rgb, check_rng, check_severity

RGB_CORRUPTIONS: Mapping[str, Callable[..., np.ndarray]] = MappingProxyType(
    {
        "fog": rgb.fog,
        "frost": rgb.frost,
        "snow": rgb.snow,
        "motion_blur": rgb.motion_blur,
        "brightness": rgb.brightness,
        "blackout": rgb.blackout,
        "impulse_noise": rgb.impulse_noise,
        "gaussian_noise": rgb.gaussian_noise,
        "shot_noise": rgb.shot_noise,
        "contrast": rgb.contrast,
        "defocus_blur": rgb.defocus_blur,
        "pixelate": rgb.pixelate,
        "jpeg_compression": rgb.jpeg_compression,
        "occlusion": rgb.occlusion,
        "lens_dirt": rgb.lens_dirt,
        "signal_loss": rgb.signal_loss,
        "flatline": rgb.flatline,
    }
)
"""RGB corruption name -> ``f(image, severity, rng)``."""

DEPTH_CORRUPTIONS: Mapping[str, Callable[..., np.ndarray]] = MappingProxyType(
    {
        "gaussian_noise": depth.gaussian_noise,
        "shot_noise": depth.shot_noise,
        "impulse_noise": depth.impulse_noise,
        "holes": depth.holes,
        "quantization": depth.quantization,
        "dropout": depth.dropout,
        "signal_loss": depth.signal_loss,
        "flatline": depth.flatline,
    }
)
"""Depth corruption name -> ``f(image, severity, rng, max_depth=...)``."""

_BY_MODALITY: Mapping[str, Mapping[str, Callable[..., np.ndarray]]] = MappingProxyType(
    {"rgb": RGB_CORRUPTIONS, "depth": DEPTH_CORRUPTIONS}
)
MODALITIES: tuple[str, ...] = tuple(_BY_MODALITY)
_PLUGINS: dict[str, dict[str, Callable[..., np.ndarray]]] = {m: {} for m in MODALITIES}
"""Degradations registered at run time (``uno_gym.register_degradation``), per modality."""


def _table(modality: str, load: bool = True) -> Mapping[str, Callable[..., np.ndarray]]:
    """Built-ins and plugins of ``modality``; ``load``: installed plugins' entry points first (once per process)."""
    if load:
        catalog.load_entry_points()
    if not isinstance(modality, str) or modality not in _BY_MODALITY:
        raise ValueError(f"unknown modality {modality!r}; valid modalities: {list(MODALITIES)}")
    return {**_BY_MODALITY[modality], **_PLUGINS[modality]}


def names(modality: str = "rgb") -> tuple[str, ...]:
    """Corruption names for ``"rgb"`` or ``"depth"`` (built-ins, then registered plugins)."""
    return tuple(_table(modality))


def builtin_names(modality: str = "rgb") -> tuple[str, ...]:
    """The shipped corruption names of one modality."""
    _table(modality, load=False)
    return tuple(_BY_MODALITY[modality])


def plugin_modality(name: str) -> str | None:
    """The modality of a registered plugin degradation ``name`` (None: not a plugin)."""
    catalog.load_entry_points()
    for m, table in _PLUGINS.items():
        if name in table:
            return m
    return None


def add_plugin(name: str, fn: Callable[..., np.ndarray], modality: str) -> None:
    """Put a (checked) plugin function in the table of ``modality`` (``uno_gym.register_degradation`` validates)."""
    _table(modality, load=False)
    for table in _PLUGINS.values():
        table.pop(name, None)
    _PLUGINS[modality][name] = fn


def remove_plugin(name: str) -> None:
    """Drop a plugin degradation (tests)."""
    for table in _PLUGINS.values():
        table.pop(name, None)


def apply(
    name: str,
    image: np.ndarray,
    severity: int,
    rng: np.random.Generator,
    modality: str = "rgb",
    max_depth: float = 50.0,
) -> np.ndarray:
    """Apply corruption ``name`` of ``modality`` at ``severity`` (1..5) to ``image``; returns a new array.

    RGB: uint8 (H, W, 3) in, uint8 (H, W, 3) out. Depth: float32 (H, W, 1) metres in [0, max_depth] in,
    same out (clipped, finite). Randomness comes only from ``rng``. Raises ValueError on bad input.
    """
    builtin = isinstance(name, str) and isinstance(modality, str) and name in _BY_MODALITY.get(modality, {})
    table = _table(modality, load=not builtin)
    if not isinstance(name, str) or name not in table:
        raise ValueError(
            f"unknown {modality} corruption {name!r}; valid {modality} corruptions: {list(table)}"
        )
    # validate everything up front so errors are the same whichever corruption was named
    severity = check_severity(severity)
    check_rng(rng)
    if modality == "depth":
        _, max_depth = check_depth(image, max_depth)
        return table[name](image, severity, rng, max_depth=max_depth)
    check_rgb(image)
    return table[name](image, severity, rng)
