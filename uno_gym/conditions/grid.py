"""The evaluation grid: named test conditions (fog level + one degradation) as data, in one place.

A condition says how an episode's sensors are degraded: the in-simulation fog level and, optionally,
one image corruption applied to one modality at one severity. The paper's grid is ``PAPER_GRID``;
``resolve`` also accepts any corruption name (``"snow"`` degrades RGB, ``"depth_snow"``-style
``depth_`` names degrade depth) so further conditions need no code.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from uno_gym.catalog import COMPOSITE_CONDITIONS, MODALITIES, TRAIN_FOGS
from uno_gym.degrade.checks import check_severity

from .parts import Part, parse_part, part_only_names, valid_parts

DEFAULT_SEVERITY = 3
FOG_RANGE = (0.0, 100.0)
"""Valid in-simulation fog levels, inclusive."""


def check_fog(fog: object) -> float:
    """Return ``fog`` as a float; ValueError unless it is a real number (Python or NumPy) within 0..100."""
    lo, hi = FOG_RANGE
    if isinstance(fog, (bool, np.bool_)) or not isinstance(fog, (int, float, np.integer, np.floating)):
        raise ValueError(f"fog must be a number within {lo:g}..{hi:g}, got {fog!r} ({type(fog).__name__})")
    if not (math.isfinite(float(fog)) and lo <= float(fog) <= hi):
        raise ValueError(f"fog must be a number within {lo:g}..{hi:g}, got {fog!r}")
    return float(fog)


@dataclass(frozen=True)
class Condition:
    """One sensor condition: fog level in the simulator plus an optional corruption of one modality."""

    name: str
    """The condition's name as used by ``make``, the CLIs and the tables (e.g. ``"snow"``)."""
    fog: float = 0.0
    """In-simulation fog density, 0 (clear) to 100 (dense)."""
    modality: str | None = None
    """``"rgb"`` or ``"depth"``: the sensor the corruption degrades; ``None`` for no corruption."""
    corruption: str | None = None
    """Name of the corruption in ``uno_gym.degrade`` (``None``: no corruption)."""
    severity: int = DEFAULT_SEVERITY
    """Corruption severity, 1 (mild) to 5 (strong)."""
    in_distribution: bool = False
    """True for the conditions perception and policies are trained on (fog 0 and fog 50)."""
    parts: tuple[Part, ...] = ()
    """A composite condition's degradations (``uno_gym.conditions.Part``), applied in order; ``()``: the single
    (``modality``, ``corruption``, ``severity``) above. For a composite, ``corruption`` is the parts' labels joined
    by ``+`` and ``modality`` the one modality they degrade (None when they degrade both)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"condition name must be a non-empty str, got {self.name!r}")
        object.__setattr__(self, "fog", check_fog(self.fog))
        object.__setattr__(self, "severity", check_severity(self.severity))
        if self.parts:
            object.__setattr__(self, "parts", _check_parts(self.parts))
            mods = {p.modality for p in self.parts}
            object.__setattr__(self, "modality", mods.pop() if len(mods) == 1 else None)
            object.__setattr__(self, "corruption", "+".join(p.label for p in self.parts))
            return
        if self.modality not in (None, *MODALITIES):
            raise ValueError(f"modality must be one of {list(MODALITIES)} or None, got {self.modality!r}")
        if (self.modality is None) != (self.corruption is None):
            raise ValueError("modality and corruption must be given together (both None: no corruption)")
        if self.corruption is not None:
            from uno_gym import degrade

            valid = degrade.registry.builtin_names(self.modality)  # a plugin's: after the entry points load
            if self.corruption not in valid and self.corruption not in (valid := degrade.names(self.modality)):
                raise ValueError(f"unknown {self.modality} corruption {self.corruption!r}; valid: {list(valid)}")

    def with_severity(self, severity: int) -> Condition:
        """The same condition at another severity (validated); a composite's parts all take it."""
        severity = check_severity(severity)
        if self.parts:
            return replace(self, severity=severity, parts=tuple(replace(p, severity=severity) for p in self.parts))
        return replace(self, severity=severity)

    @property
    def degradations(self) -> tuple[Part, ...]:
        """Its degradations as parts, single-part conditions included (``()`` for pure fog)."""
        if self.parts:
            return self.parts
        if self.corruption is None:
            return ()
        return (Part(self.modality, self.corruption, self.severity),)

    @property
    def modalities(self) -> tuple[str, ...]:
        """The sensor streams its corruptions degrade (fog aside), in ``MODALITIES`` order."""
        hit = {p.modality for p in self.degradations}
        return tuple(m for m in MODALITIES if m in hit)


def _check_parts(parts: object) -> tuple[Part, ...]:
    """A composite's parts as a tuple; ValueError for a non-part or a part listed twice, naming the valid parts."""
    if not isinstance(parts, (tuple, list)) or not all(isinstance(p, Part) for p in parts):
        raise ValueError(f"parts must be a sequence of uno_gym.conditions.Part, got {parts!r}; valid parts: {valid_parts()}")
    seen = [(p.modality, p.corruption) for p in parts]
    twice = sorted({p.part_name for p, k in zip(parts, seen) if seen.count(k) > 1})
    if twice:
        raise ValueError(f"part(s) {twice} listed twice in one condition; give each part once (valid parts: "
                         f"{valid_parts()})")
    return tuple(parts)


def _fog(level: int, in_dist: bool) -> Condition:
    return Condition(name=f"fog_{level}", fog=float(level), in_distribution=in_dist)


def _rgb(corruption: str) -> Condition:
    return Condition(name=corruption, modality="rgb", corruption=corruption)


def _depth(corruption: str) -> Condition:
    return Condition(name=f"depth_{corruption}", modality="depth", corruption=corruption)


PAPER_GRID: tuple[Condition, ...] = (
    _fog(0, True),
    _fog(50, True),
    _fog(100, False),
    _rgb("motion_blur"),
    _rgb("frost"),
    _rgb("snow"),
    _rgb("brightness"),
    _rgb("blackout"),
    _rgb("impulse_noise"),
    _depth("gaussian_noise"),
    _depth("shot_noise"),
    _depth("impulse_noise"),
)
"""The paper's twelve test conditions (Tables I-III), in table order."""

TRAIN_CONDITIONS: tuple[Condition, ...] = tuple(c for c in PAPER_GRID if c.in_distribution)
OOD_CONDITIONS: tuple[Condition, ...] = tuple(c for c in PAPER_GRID if not c.in_distribution)
_BY_NAME = {c.name: c for c in PAPER_GRID}
_FOG_RE = re.compile(r"^fog_(\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)$")


def fog_condition(fog: float) -> Condition:
    """The pure in-simulation fog condition at level ``fog`` (any real number in 0..100, NumPy scalars too).

    Named ``fog_<level>`` (``f"{level:g}"``); levels 0 and 50 are the in-distribution grid entries.
    """
    level = check_fog(fog)
    name = f"fog_{level:g}"
    if name in _BY_NAME and _BY_NAME[name].fog == level:
        return _BY_NAME[name]
    return Condition(name=name, fog=level, in_distribution=level in TRAIN_FOGS)


def names() -> tuple[str, ...]:
    """Names of the paper grid's conditions, in table order."""
    return tuple(_BY_NAME)


def resolve(name: str | Condition, severity: int | None = None) -> Condition:
    """Turn a condition name into a ``Condition``.

    Accepts a paper-grid name, ``fog_N`` for any N in 0..100, ``"clean"``, a bare RGB corruption name,
    or ``depth_<corruption>``. ``severity`` overrides the default severity of 3.
    """
    from uno_gym import degrade

    if isinstance(name, Condition):
        cond = name
    elif not isinstance(name, str):
        raise ValueError(f"condition must be a name (str) or a Condition, got {type(name).__name__}")
    elif name in _BY_NAME:
        cond = _BY_NAME[name]
    elif name in ("clean", "none"):
        cond = _BY_NAME["fog_0"]
    elif m := _FOG_RE.match(name):
        level = float(m.group(1))
        if not 0 <= level <= 100:
            raise ValueError(f"fog level must be within 0..100, got {level:g} in {name!r}")
        cond = Condition(name=name, fog=level, in_distribution=level in TRAIN_FOGS)
    elif name in COMPOSITE_CONDITIONS:
        cond = composite(COMPOSITE_CONDITIONS[name], name=name)
    elif any(ch in name for ch in "+:@") or name in part_only_names():
        cond = composite(name)
    elif (plugin := degrade.registry.plugin_modality(name)) is not None:  # a registered degradation: its own name
        cond = Condition(name=name, modality=plugin, corruption=name)
    elif name.startswith("depth_") and name[len("depth_") :] in degrade.names("depth"):
        cond = _depth(name[len("depth_") :])
    elif name in degrade.names("rgb"):
        cond = _rgb(name)
    else:
        raise ValueError(
            f"unknown condition {name!r}; valid: the paper grid {list(_BY_NAME)}, 'fog_N' (N in 0..100), "
            f"an RGB corruption {list(degrade.names('rgb'))}, 'depth_' + a depth corruption "
            f"{list(degrade.names('depth'))}, a named composite {list(COMPOSITE_CONDITIONS)}, or parts joined by "
            "'+' (<part>[:<severity>][@<region>])"
        )
    if severity is not None:
        cond = cond.with_severity(severity)
    return cond


def composite(spec: str | tuple | list, name: str | None = None) -> Condition:
    """A condition of several parts: ``spec`` a name like ``"snow:2+depth_shot_noise@right_moving"`` (parts joined by
    ``+``, each ``<part>[:<severity>][@<region>]``, ``uno_gym.conditions.parts``) or a sequence of ``Part``; ``name``
    defaults to the spec. One whole-frame part is the plain single-part condition (same pixels as its own name).
    ValueError for an unknown part or region, a bad severity or a part listed twice, naming the valid parts."""
    if isinstance(spec, str):
        if not spec or any(not t for t in spec.split("+")):
            raise ValueError(f"bad composite condition {spec!r}: parts joined by '+', each "
                             f"<part>[:<severity>][@<region>]; valid parts: {valid_parts()}")
        parts = tuple(parse_part(t) for t in spec.split("+"))
        name = spec if name is None else name
    else:
        parts = _check_parts(spec)
        if name is None:
            name = "+".join(p.label for p in parts)
    if not parts:
        raise ValueError(f"a composite condition needs at least one part; valid parts: {valid_parts()}")
    _check_parts(parts)
    if len(parts) == 1 and parts[0].region is None and parts[0].part_name not in part_only_names():
        p = parts[0]
        return Condition(name=name, modality=p.modality, corruption=p.corruption, severity=p.severity)
    return Condition(name=name, parts=parts)


def degraded_masks(cond: Condition, height: int, width: int, region_seed: int = 0,
                   base_fog: float = 0.0) -> dict[str, np.ndarray]:
    """Per modality, the bool (H, W) mask of the pixels ``cond`` degrades in the episode of ``region_seed``: the union
    of its parts' regions (a whole-frame part: everywhere) and, for RGB, everywhere when the fog in force lies above
    the training levels."""
    out = {m: np.zeros((height, width), np.bool_) for m in MODALITIES}
    for p in cond.degradations:
        out[p.modality] = out[p.modality] | p.mask(height, width, region_seed)
    if effective_fog(cond, base_fog) > max(TRAIN_FOGS):
        out["rgb"][:] = True
    return out


SCHEDULES: dict[str, tuple[tuple[int, str], ...]] = {
    "fog_rolling_in": ((0, "fog_0"), (15, "fog_25"), (30, "fog_50"), (45, "fog_75"), (60, "fog_100")),
    "rgb_camera_failing": ((0, "fog_0"), (30, "blackout")),
    "depth_sensor_failing": ((0, "fog_0"), (30, "depth_dropout")),
}
"""Named mid-episode schedules: (control step from which it applies, condition name)."""


def resolve_schedule(
    schedule: str | Sequence[tuple[int, str | Condition]] | Mapping[int, str | Condition],
    severity: int | None = None,
) -> tuple[tuple[int, Condition], ...]:
    """Normalise a schedule (a name of ``SCHEDULES``, a mapping step -> condition, or (step, condition)
    pairs) into sorted (step, Condition) pairs starting at step 0."""
    if isinstance(schedule, str):
        if schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {schedule!r}; valid: {list(SCHEDULES)}")
        pairs = SCHEDULES[schedule]
    elif isinstance(schedule, Mapping):
        pairs = tuple(schedule.items())
    elif isinstance(schedule, (Sequence, np.ndarray)) or hasattr(schedule, "__iter__"):
        pairs = tuple(schedule)
    else:
        raise ValueError(
            f"schedule must be a name {list(SCHEDULES)}, a mapping step -> condition or (step, condition) pairs, "
            f"got {type(schedule).__name__}"
        )
    if not pairs:
        raise ValueError("schedule must name at least one (step, condition) pair")
    out = []
    for item in pairs:
        try:
            step, cond = item
        except (TypeError, ValueError):
            raise ValueError(f"schedule entries must be (step, condition) pairs, got {item!r}") from None
        if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"schedule steps must be non-negative integers, got {step!r}")
        out.append((int(step), resolve(cond, severity)))
    out.sort(key=lambda p: p[0])
    starts = [t for t, _ in out]
    if len(set(starts)) != len(starts):
        raise ValueError(f"schedule steps must be distinct, got {starts}")
    if out[0][0] != 0:
        out.insert(0, (0, _BY_NAME["fog_0"]))
    return tuple(out)


def is_schedule_name(name: str) -> bool:
    """True if ``name`` names a mid-episode schedule rather than a single condition."""
    return name in SCHEDULES


def stages(name: str | Condition, severity: int | None = None) -> tuple[tuple[int, Condition], ...]:
    """Any condition or schedule name as its (step, Condition) stages: the one place that tells them apart."""
    if isinstance(name, str) and is_schedule_name(name):
        return resolve_schedule(name, severity)
    return ((0, resolve(name, severity)),)


def check_name(name: str) -> str:
    """``name`` if it is a condition or a schedule, else ValueError naming the valid choices."""
    if isinstance(name, str) and is_schedule_name(name):
        return name
    try:
        resolve(name)
    except ValueError as err:
        raise ValueError(f"{err}; or a schedule {list(SCHEDULES)}") from None
    return name


def effective_fog(cond: Condition, base_fog: float) -> float:
    """The fog rule: a pure fog condition sets its own level; a corruption keeps the environment's ``base_fog``."""
    return cond.fog if cond.corruption is None else float(base_fog)


def stream_view(cond: Condition, modality: str, base_fog: float = 0.0) -> tuple:
    """What one condition does to one sensor stream, as a comparable value (fog is an RGB effect: depth is the
    z-buffer, fog-free). Equal views give bit-identical inputs for the same seed."""
    corrupted = (cond.corruption, cond.severity) if cond.modality == modality else None
    if cond.parts:  # the parts share one noise stream: a stream a part degrades depends on every part before it
        corrupted = ("parts", cond.parts) if modality in cond.modalities else None
    if modality == "rgb":
        return (round(effective_fog(cond, base_fog), 6), corrupted)
    return (corrupted,)


CONDITION_KINDS = ("clean", "in_distribution", "ood", "unknown")
"""What ``condition_kind`` tells a condition or schedule to be."""


def _kind(conds: Sequence[Condition]) -> str:
    if any(not c.in_distribution for c in conds):
        return "ood"
    if all(c.fog == 0 and c.corruption is None for c in conds):
        return "clean"
    return "in_distribution"


def condition_kind(name: str | Condition) -> str:
    """``"ood"`` when any stage of a condition or schedule is not a training condition, ``"clean"`` when every stage
    is fog 0 without corruption (it is also in distribution), ``"in_distribution"`` otherwise (fog 50), and
    ``"unknown"`` for a name that is neither a condition nor a schedule."""
    try:
        conds = [c for _, c in stages(name)]
    except ValueError:
        return "unknown"
    return _kind(conds)


def is_out_of_distribution(name: str | Condition) -> bool:
    """A condition or schedule is OOD when any of its stages is not a training condition (ValueError for an unknown
    name)."""
    return _kind([c for _, c in stages(name)]) == "ood"


def degraded_sensors(name: str | Condition) -> tuple[str, ...]:
    """The sensors a condition or schedule degrades, in ``MODALITIES`` order (``()``: none).

    Over all stages: in-simulation fog at any level other than the training levels degrades RGB (depth is the
    geometric z-buffer, fog-free), a corruption or a composite's part degrades its modality, a training stage
    (fog 0 / 50) nothing. ValueError for an unknown name. A one-sensor condition is one with a single entry."""
    hit: set[str] = set()
    for _, c in stages(name):
        if c.fog not in TRAIN_FOGS:
            hit.add("rgb")
        hit.update(c.modalities)
    return tuple(m for m in MODALITIES if m in hit)


def corrupt(
    cond: Condition, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator, max_depth: float,
    region_seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply a condition's image corruption (if any) to one RGB-D frame; fog is the simulator's job.

    A composite applies its parts in order from the one ``rng``, each inside its region of the episode whose
    region seed is ``region_seed``."""
    if cond.corruption is None:
        return rgb, depth
    from uno_gym import degrade

    if cond.parts:
        frames = {"rgb": rgb, "depth": depth}
        h, w = rgb.shape[:2]
        for p in cond.parts:
            mask = None if p.region is None else p.mask(h, w, region_seed)
            frames[p.modality] = p.apply(frames[p.modality], rng, max_depth, mask)
        return frames["rgb"], frames["depth"]

    if cond.modality == "rgb":
        return degrade.apply(cond.corruption, rgb, cond.severity, rng, modality="rgb"), depth
    return rgb, degrade.apply(cond.corruption, depth, cond.severity, rng, modality="depth", max_depth=max_depth)
