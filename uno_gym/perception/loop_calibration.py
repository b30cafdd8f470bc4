"""``calibration_loop.json``: its one owner. The in-loop deviation-ratio statistics of the ``-cl`` front-ends and every
keyed artefact of the catalogue's link types (their chosen k, their statistics), beside the weights.

Writers (``uno-gym calibrate loop``, ``calibrate consistency``, ``calibrate link``) replace the file (``write``) or
update keys of it (``update``); both write atomically (``write_json_atomic``, sorted keys) and keep the weights
manifest's sha256 record of the file, and the command that wrote it, in step (``record_sha256``). Readers parse it
into a ``LoopCalibration`` (``load``) or read its raw keys (``read``)."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from uno_gym import catalog
from uno_gym.catalog import Artefact
from uno_gym.provenance import sha256_file, write_json_atomic
from uno_gym.uncertainty import CalibrationStats

FILE = catalog.LOOP_FILE
"""Deviation-ratio statistics of the in-loop frames and the links' chosen k (``uno-gym calibrate loop``)."""
MANIFEST = catalog.MANIFEST_FILE


@dataclass(frozen=True, init=False)
class LoopCalibration:
    """What ``calibration_loop.json`` holds: the in-loop statistics, and by key every artefact of the catalogue's link
    types found in it (their k, their statistics)."""

    stats: CalibrationStats
    values: Mapping[str, Any]
    """Artefact key (``catalog.LINK_TYPES``: ``link_power``, ``relative_link_power``, ``consistency``, ...) -> its
    value (a float k, or ``CalibrationStats``); absent keys were not written yet."""

    def __init__(self, stats: CalibrationStats, link_power: float | None = None,
                 relative_link_power: float | None = None, consistency: CalibrationStats | None = None,
                 consistency_link_power: float | None = None, values: Mapping[str, Any] | None = None) -> None:
        merged = {"link_power": link_power, "relative_link_power": relative_link_power, "consistency": consistency,
                  "consistency_link_power": consistency_link_power, **(values or {})}
        object.__setattr__(self, "stats", stats)
        object.__setattr__(self, "values", MappingProxyType({k: v for k, v in merged.items() if v is not None}))

    def get(self, key: str) -> Any:
        """The artefact ``key`` (None if absent)."""
        return self.values.get(key)

    def power(self, kind: catalog.LinkType) -> float | None:
        """The stored k of link type ``kind`` (None if absent)."""
        return self.get(kind.power.key)

    def statistics(self, kind: catalog.LinkType) -> CalibrationStats | None:
        """The further statistics link type ``kind`` reads (None if it reads none or they are absent)."""
        return None if kind.statistics is None else self.get(kind.statistics.key)

    def has(self, artefact: Artefact) -> bool:
        """Whether it holds ``artefact`` (of ``calibration_loop.json``)."""
        return artefact.file == FILE and (artefact.key is None or artefact.key in self.values)

    @property
    def link_power(self) -> float | None:
        """k of the ``-cl`` front-ends' link δ^k (chosen on the validation degradations by mIoU)."""
        return self.get("link_power")

    @property
    def relative_link_power(self) -> float | None:
        """k of the ``-gd`` front-ends' link (None until ``uno-gym calibrate link`` has written it)."""
        return self.get("relative_link_power")

    @property
    def consistency(self) -> CalibrationStats | None:
        """In-loop statistics of the experts' disagreement (the ``-gdc`` link), None until written."""
        return self.get("consistency")

    @property
    def consistency_link_power(self) -> float | None:
        """k of the ``-gdc`` front-end's link, None until chosen."""
        return self.get("consistency_link_power")


def loop_artefacts() -> tuple[Artefact, ...]:
    """Every keyed artefact of ``calibration_loop.json`` the catalogue's link types and calibrations read."""
    out: dict[str, Artefact] = {}
    readers = [a for kind in catalog.LINK_TYPES.values() for a in (kind.power, kind.statistics)]
    for a in [*readers, *(a for c in catalog.CALIBRATIONS.values() for a in (c.reads, c.local_link))]:
        if a is not None and a.file == FILE and a.key:
            out.setdefault(a.key, a)
    return tuple(out.values())


def _parse(artefact: Artefact, value: Any) -> Any:
    """An artefact's stored JSON -> its value: k, ``CalibrationStats``, or the chosen patch's ``LocalStats``."""
    if artefact.value == "power":
        return float(value)
    if artefact.value == "local":
        from uno_gym.local_uncertainty import LocalStats

        return LocalStats.from_dict(value["candidates"][str(int(value["patch"]))])
    return CalibrationStats.from_dict(value)


def path_of(weights: str | Path) -> Path:
    """The file in the weights directory ``weights``."""
    return Path(weights) / FILE


def read(weights: str | Path) -> dict:
    """The file's raw keys (``FileNotFoundError`` if absent)."""
    return json.loads(path_of(weights).read_text())


def load(weights: str | Path, num_classes: int, required: bool, experts: Iterable[str]) -> LoopCalibration | None:
    """The file of ``weights`` as a ``LoopCalibration`` (None if absent and not ``required``; ValueError if damaged or
    if it does not fit weights of ``num_classes`` classes with the experts ``experts``)."""
    path, experts = Path(weights), list(experts)
    file = path / FILE
    if not file.is_file():
        if required:
            raise ValueError(f"{file} is missing: the -cl front-ends need it (`uno-gym calibrate loop ENV --out {path}`)")
        return None
    try:
        data = json.loads(file.read_text())
        stats = CalibrationStats.from_dict(data)
        values = {}
        for a in loop_artefacts():
            if data.get(a.key) is not None:
                values[a.key] = _parse(a, data[a.key])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"corrupted loop calibration {file}: {err!r}") from err
    if stats.num_classes != num_classes or any(e not in stats.mean for e in experts):
        raise ValueError(f"loop calibration {file} does not fit these weights ({num_classes} classes, experts "
                         f"{experts})")
    return LoopCalibration(stats, values=values)


def record_sha256(weights: str | Path, command: str | None = None, key: str = "loop_calibration") -> None:
    """Record the file's sha256 in the weights' manifest (as for every shipped file), and under ``key`` the command
    that wrote it, if given; nothing without a manifest."""
    manifest_path = Path(weights) / MANIFEST
    if not manifest_path.is_file():
        return
    manifest = json.loads(manifest_path.read_text())
    manifest.setdefault("sha256", {})[FILE] = sha256_file(path_of(weights))
    if command is not None:
        manifest[key] = command
    write_json_atomic(manifest_path, manifest, newline=True)


def write(weights: str | Path, data: Mapping[str, Any], command: str | None = None,
          key: str = "loop_calibration") -> Path:
    """Replace the file with ``data`` (atomically, sorted keys) and record it in the manifest (``record_sha256``)."""
    path = path_of(weights)
    write_json_atomic(path, dict(data), sort_keys=True, newline=True)
    record_sha256(weights, command=command, key=key)
    return path


def update(weights: str | Path, changes: Mapping[str, Any], command: str | None = None, key: str = "loop_calibration",
           drop: Iterable[str] = (), missing: str | None = None) -> Path:
    """Set the keys ``changes`` (and remove ``drop``) in the existing file, the rest kept, as ``write`` does; ValueError
    ``missing`` (or a default naming the job that writes the file) if there is none yet."""
    path = path_of(weights)
    if not path.is_file():
        raise ValueError(missing or f"{path} is missing: run `uno-gym calibrate loop` first")
    data = {**read(weights), **changes}
    for k in drop:
        data.pop(k, None)
    return write(weights, data, command=command, key=key)
