"""Policy selection by a rule that excludes the methods the study compares (the UNO family).

A candidate policy is ranked by its validation success with the oracle (ground-truth perception: how well the
policy drives at all), then by the mean validation success of the baselines it was validated with (every
front-end that is not of the ``uno`` kind), never by UNO's or UNO++'s own validation episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from uno_gym import catalog


def selection_key(validation: Mapping[str, Any]) -> tuple[float, float]:
    """(oracle success rate, mean baseline success rate) from a DAgger manifest's ``validation`` record."""
    per_fe = validation["front_ends"]
    if catalog.ORACLE not in per_fe:
        raise ValueError(f"validation has no {catalog.ORACLE!r} episodes; the selection rule needs them "
                         f"(validated: {sorted(per_fe)})")
    baselines = [v["success_rate"] for name, v in per_fe.items()
                 if name != catalog.ORACLE and name in catalog.front_ends() and catalog.front_end(name).kind != "uno"]
    return float(per_fe[catalog.ORACLE]["success_rate"]), (sum(baselines) / len(baselines) if baselines else 0.0)


def select(candidates: Sequence[tuple[str, Mapping[str, Any]]]) -> tuple[str, list[tuple[str, tuple[float, float]]]]:
    """The best of ``(name, validation)`` candidates by ``selection_key``; ties keep the earlier candidate.
    Returns the chosen name and every candidate's key, for the manifest."""
    if not candidates:
        raise ValueError("no candidate policies to select from")
    keyed = [(name, selection_key(v)) for name, v in candidates]
    best = max(range(len(keyed)), key=lambda i: (keyed[i][1], -i))
    return keyed[best][0], keyed
