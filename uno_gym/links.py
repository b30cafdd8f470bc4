"""Noisy-Or links (not in the paper): the maths of every link type, stated once.

A link weights each expert's probabilities in the Noisy-Or by a link probability in [0, 1] computed from its
deviation ratio δ, so an expert whose δ falls towards 0 drops out of the product instead of adding uniform
evidence to every class (k = 0: no link, the paper's rule). A link type is declared in exactly two places:

* its row in the catalogue, ``uno_gym/catalog.py`` (``LinkType`` in ``LINK_TYPES``): where its k is stored and
  which job chooses it, the further statistics it reads, whether it needs both modality experts;
* its maths here, ``uno_gym/links.py`` (``LinkMaths`` in ``LINK_MATHS``): ``weights(delta, leak, power, ratio)``
  and, if it reads statistics, the per-frame value whose deviation ratio against them is ``ratio``.

Everything else asks this module and branches on nothing of a link type: ``uno_fuse`` (eager and fast paths,
``link_weights``), ``UNOFusion`` (``check_link``), ``perception.loader.compose`` (passes the catalogue row's name,
k and statistics), the consistency calibration (``statistic``) and the deviation-ratio profile (``weights`` on
float64 tensors). So a new link type touches these two files, or none: ``register_link_type`` adds a row and its
maths at run time (plugins, tests) and every front-end composed with ``Link(type=name)`` uses it.

Before this module a new link type touched five files (``uno_gym/catalog.py``, ``uno_gym/uno.py``: ``uno_fuse``
and ``UNOFusion``, ``uno_gym/perception/loader.py``: ``compose``, ``agents/inspect/delta_profile.py``, and for new
statistics ``agents/calibrate/consistency.py``), each re-reading the row's ``relative`` and ``statistics``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from uno_gym import catalog
from uno_gym.uncertainty import (
    CONSISTENCY_KEY,
    CONSISTENCY_METRIC,
    METRIC_DIRECTION,
    CalibrationStats,
    DeltaCalibrator,
    expert_disagreement,
)

Weights = Callable[[torch.Tensor, "torch.Tensor | None", torch.Tensor, "torch.Tensor | None"], torch.Tensor]


@dataclass(frozen=True)
class LinkMaths:
    """The maths of one link type (its catalogue row says what it reads; this says what it computes)."""

    weights: Weights
    """``weights(delta, leak, power, ratio) -> (E[+1], B)``: the link probability of each modality expert (rows of
    ``delta`` ``(E, B)``) and of the leak expert (last row; ``leak`` is its δ ``(B,)``, None without one), given the
    power per frame ``power`` ``(B,)`` (k) and the deviation ratio ``ratio`` ``(B,)`` of the type's statistic (None
    where it is not read: no statistics, or fewer experts than it needs). Traced into the fast path: no
    data-dependent branches, no host syncs."""
    statistic: Callable[[torch.Tensor], torch.Tensor] | None = None
    """Stacked modality logits ``(E, B, C, H, W)`` -> the per-frame value ``(B,)`` whose in-distribution statistics
    the type reads (the catalogue row's ``statistics``); None: it reads none."""
    metric: str | None = None
    """The statistic's metric name in ``CalibrationStats`` (and ``uncertainty.METRIC_DIRECTION``)."""
    key: str = CONSISTENCY_KEY
    """The name its statistics are stored under in ``CalibrationStats`` (one value per frame, not per expert)."""
    direction: str = "rises"
    """How the statistic moves out of distribution (``uncertainty.METRIC_DIRECTION``): ``"rises"`` or ``"falls"``."""

    def __post_init__(self) -> None:
        if (self.statistic is None) != (self.metric is None):
            raise ValueError("a link's statistic needs its metric name, and a metric name needs its statistic")
        if self.direction not in ("rises", "falls"):
            raise ValueError(f"direction must be 'rises' or 'falls', got {self.direction!r}")


def _rows(delta: torch.Tensor, leak: torch.Tensor | None) -> torch.Tensor:
    """δ of the modality experts, then the leak's, clamped into [0, 1]: ``(E[+1], B)``."""
    return (delta if leak is None else torch.cat([delta, leak[None]])).clamp(0.0, 1.0)


def _relative(delta: torch.Tensor, leak: torch.Tensor | None) -> torch.Tensor:
    """``δ_i / max_j δ_j`` over the modality experts j (the leak's δ is their min), clamped into [0, 1]."""
    top = (delta.amax(dim=0) if delta.shape[0] else leak).clamp_min(torch.finfo(delta.dtype).tiny)
    return (_rows(delta, leak) / top).clamp(0.0, 1.0)


def absolute_weights(delta: torch.Tensor, leak: torch.Tensor | None, power: torch.Tensor,
                     ratio: torch.Tensor | None) -> torch.Tensor:
    """``δ_i^k``: an expert fades with its own δ (the ``-cl`` front-ends)."""
    return _rows(delta, leak).pow(power[None])


def relative_weights(delta: torch.Tensor, leak: torch.Tensor | None, power: torch.Tensor,
                     ratio: torch.Tensor | None) -> torch.Tensor:
    """``(δ_i / max_j δ_j)^k``: the most trusted expert keeps link 1 and the others fade relative to it, a soft choice
    of the healthy sensor that leaves frames where the experts agree on δ as the paper fuses them (the ``-gd``
    front-ends)."""
    return _relative(delta, leak).pow(power[None])


def consistency_weights(delta: torch.Tensor, leak: torch.Tensor | None, power: torch.Tensor,
                        ratio: torch.Tensor | None) -> torch.Tensor:
    """The relative link with power ``k / c``, c the deviation ratio of the experts' disagreement
    (``expert_disagreement``): where they contradict each other far beyond the clean range the choice of the more
    trusted one sharpens, even when its δ lead is small (c = 1 in distribution, or where c is not read: the relative
    link; the ``-gdc`` front-end)."""
    return _relative(delta, leak).pow((power if ratio is None else power / ratio)[None])


_BUILTIN_MATHS: dict[str, LinkMaths] = {
    "absolute": LinkMaths(absolute_weights),
    "relative": LinkMaths(relative_weights),
    "consistency": LinkMaths(consistency_weights, expert_disagreement, CONSISTENCY_METRIC),
}
LINK_MATHS: dict[str, LinkMaths] = dict(_BUILTIN_MATHS)
"""Link type name (``catalog.LINK_TYPES``) -> its maths. ``register_link_type`` adds to both."""


def link_maths(link: str) -> LinkMaths:
    """The maths of link type ``link`` (ValueError naming the valid types)."""
    catalog.link_type(link)  # ValueError naming the valid ones
    if link not in LINK_MATHS:
        raise ValueError(f"link type {link!r} has no maths in uno_gym.links (register_link_type adds both)")
    return LINK_MATHS[link]


def statistic_metrics() -> frozenset[str]:
    """The metrics only links read (never an expert's own uncertainty, so UNO's δ never min-combines them)."""
    return frozenset(m.metric for m in LINK_MATHS.values() if m.metric is not None)


def register_link_type(kind: catalog.LinkType, maths: LinkMaths) -> None:
    """Add a link type: its catalogue row and its maths (ValueError for a built-in name or a row and maths that
    disagree on what it reads). Front-ends composed with ``Link(type=kind.name)`` then use it."""
    if not isinstance(kind, catalog.LinkType) or not isinstance(maths, LinkMaths):
        raise ValueError("register_link_type takes a catalog.LinkType and a links.LinkMaths")
    if kind.name in _BUILTIN_MATHS:
        raise ValueError(f"link type {kind.name!r} is a built-in; choose another name")
    if (kind.statistics is None) != (maths.statistic is None):
        raise ValueError(f"link type {kind.name!r}: the catalogue row's statistics ({kind.statistics}) and the maths' "
                         f"statistic ({maths.metric}) must both be given or both be None")
    if maths.metric is not None and METRIC_DIRECTION.get(maths.metric, maths.direction) != maths.direction:
        raise ValueError(f"metric {maths.metric!r} already {METRIC_DIRECTION[maths.metric]}, not {maths.direction}")
    catalog.add_link_type(kind)
    LINK_MATHS[kind.name] = maths
    if maths.metric is not None:
        METRIC_DIRECTION.setdefault(maths.metric, maths.direction)  # the one table of directions DeltaCalibrator reads


def unregister_link_type(name: str) -> None:
    """Drop a registered link type (tests); built-ins stay."""
    if name not in _BUILTIN_MATHS:
        LINK_MATHS.pop(name, None)
        catalog.remove_link_type(name)


def statistic_calibrator(link: str, statistics: CalibrationStats) -> DeltaCalibrator:
    """The calibrator of ``link``'s statistic from its in-distribution ``statistics`` (ValueError if the type reads
    none, or naming what the statistics lack)."""
    maths = link_maths(link)
    if maths.statistic is None:
        raise ValueError(f"link type {link!r} reads no statistics")
    return DeltaCalibrator(statistics, (maths.key,), (maths.metric,))  # ValueError naming what is missing


def check_link(link: str, power: float, statistics: CalibrationStats | None, experts: int) -> DeltaCalibrator | None:
    """What a fusion module with ``experts`` modality experts needs to apply link ``link`` at k = ``power``: the
    calibrator of its statistic (None where it reads none). ValueError where they do not fit: statistics without
    a link (k = 0 reads nothing), statistics the type does not read, or its statistics missing, or fewer experts
    than it needs."""
    kind = catalog.link_type(link)  # ValueError naming the valid ones
    maths = link_maths(link)
    if not power:
        if statistics is not None:
            raise ValueError(f"link statistics are read only by a link (link_power > 0); the {link!r} link got k = 0")
        return None
    if kind.two_experts and experts < 2:
        raise ValueError(f"the {link!r} link needs two experts, got {experts}")
    if statistics is None:
        if maths.statistic is not None:
            raise ValueError(f"the {link!r} link reads {kind.statistics} (`{kind.statistics.writer}` writes it)")
        return None
    return statistic_calibrator(link, statistics)


def statistic_ratio(link: str, calibrator: DeltaCalibrator | None, logits: torch.Tensor,
                    dtype: torch.dtype | None = None) -> torch.Tensor | None:
    """The deviation ratio ``(B,)`` of ``link``'s statistic on stacked modality logits ``(E, B, C, H, W)``; None where
    it reads none, no ``calibrator`` is given, or fewer experts are present than the type needs."""
    maths = link_maths(link)
    if maths.statistic is None or calibrator is None or (catalog.link_type(link).two_experts and logits.shape[0] < 2):
        return None
    return calibrator(maths.statistic(logits)[None, None].to(dtype or logits.dtype))[0]


def weights(link: str, delta: torch.Tensor, k: float | torch.Tensor, leak: torch.Tensor | None = None,
            ratio: torch.Tensor | None = None) -> torch.Tensor:
    """Link probabilities ``(E[+1], B)`` of type ``link`` from δ ``(E, B)`` (and the leak's ``(B,)``), at k (a number
    or per frame ``(B,)``), with the deviation ratio ``ratio`` ``(B,)`` of its statistic where it reads one."""
    power = delta.new_full((delta.shape[1],), float(k)) if not isinstance(k, torch.Tensor) else k.to(delta.dtype)
    return link_maths(link).weights(delta, leak, power, ratio)


def link_weights(link: str, delta: torch.Tensor, leak: torch.Tensor | None, k: float, logits: torch.Tensor,
                 calibrator: DeltaCalibrator | None = None) -> torch.Tensor:
    """``uno_fuse``'s link: ``weights`` at k with the ratio of the type's statistic on the stacked modality
    ``logits`` (``statistic_ratio``; its ``calibrator`` from ``check_link``)."""
    return weights(link, delta, k, leak, statistic_ratio(link, calibrator, logits, delta.dtype))
