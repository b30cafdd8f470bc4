"""The study plan: episodes as units of work, and which (condition, front-end) pairs are one measurement.

An episode is ``(condition, front-end, seed)`` with ``seed = base seed + k``: its scene and its per-step
sensor noise depend on that seed alone, never on the number of workers or the order they run in. Pairs
whose input does not depend on the condition (the oracle under every condition, the depth expert under
conditions that only touch RGB, a plugin reading one stream, ...) are derived from the front-ends' inputs
(``uno_gym.catalog``) and the conditions' per-stream views (``uno_gym.conditions.stream_view``), run once and
reported with ``"reused_from"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from uno_gym import catalog
from uno_gym import conditions as cond_lib


@dataclass(frozen=True)
class Task:
    """One episode: the unit of work."""

    condition: str
    front_end: str
    seed: int
    index: int
    """k in ``seed = base seed + k``."""

    @property
    def key(self) -> tuple[str, str, int]:
        """Identity of the episode in the log."""
        return (self.condition, self.front_end, self.seed)


# ---------------------------------------------------------------------- which pairs are one measurement
def input_signature(condition: str, front_end: str, base_fog: float = 0.0) -> tuple:
    """What ``front_end`` sees under ``condition``, step by step, as a comparable value.

    Two conditions with equal signatures give ``front_end`` bit-identical inputs for the same seed, hence
    the same episode: it is measured once. ``base_fog``: the env's own fog (used by corruption conditions).
    """
    schedule = cond_lib.stages(condition)
    sig = []
    for modality in catalog.front_end_inputs(front_end):
        steps: list[tuple[int, tuple]] = []
        for start, c in schedule:
            view = cond_lib.stream_view(c, modality, base_fog)
            if not steps or steps[-1][1] != view:
                steps.append((start, view))
        sig.append((modality, tuple(steps)))
    return tuple(sig)


def reuse_map(conditions: Sequence[str], front_ends: Sequence[str], base_fog: float = 0.0) -> dict[tuple[str, str], str]:
    """(condition, front-end) -> the earlier condition whose episodes it reuses (absent: measured)."""
    out: dict[tuple[str, str], str] = {}
    for fe in front_ends:
        first: dict[tuple, str] = {}
        for c in conditions:
            sig = input_signature(c, fe, base_fog)
            if sig in first:
                out[(c, fe)] = first[sig]
            else:
                first[sig] = c
    return out


def plan(conditions: Sequence[str], front_ends: Sequence[str], episodes: int, seed: int,
         base_fog: float = 0.0) -> tuple[list[Task], dict[tuple[str, str], str]]:
    """The episodes to run (reused pairs left out) and the reuse map.

    Seed-major: every pair's episode k is queued before any pair's episode k+1, so a run cut short at any
    point holds a paired, balanced study of fewer seeds rather than a complete study of some conditions.
    """
    reuse = reuse_map(conditions, front_ends, base_fog)
    tasks = [Task(c, fe, seed + k, k) for k in range(episodes) for c in conditions for fe in front_ends
             if (c, fe) not in reuse]
    return tasks, reuse
