"""The pooling tie tolerance chosen by the rule declared in ``docs/protocols/declarations.md`` (retraining, rule 1).

Candidates are relative tolerances of a window's maximum, each with the same absolute floor. A candidate is
*eligible* when its worst pair of arithmetic paths agrees on at least ``AGREEMENT_TARGET`` of argmax pixels for
every network of both environments; among the eligible ones the best mean validation mIoU of the two experts
wins, and a tie within ``MIOU_TIE_POINTS`` goes to the smaller tolerance. With none eligible, the highest worst
agreement wins. Pure: it reads the sweep's cells (``benchmarks/tie_tolerance_sweep.py``) and nothing else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from uno_gym.perception.agreement import AGREEMENT_TARGET

TIE_CANDIDATES: tuple[float, ...] = (0.0, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05)
"""Relative tolerances swept (0, 0.1, 0.25, 0.5, 1, 2 and 5 % of the window's maximum), declared before the sweep."""
TIE_FLOOR = 1e-6
"""Absolute floor added to every candidate (``tol = floor + rel·|max|``), so exact ties of zeros count too."""
MIOU_TIE_POINTS = 0.1
"""Mean expert mIoU (points) within which two eligible candidates tie; the smaller tolerance then wins."""
SWEEP_NETWORKS: tuple[str, ...] = ("rgb", "depth", "fusenet", "ssma", "uno++")
"""Front-ends whose agreement is measured: together they run every network (both experts, both TempNets
through UNO++, FuseNet and SSMA)."""
SWEEP_EXPERTS: tuple[str, ...] = ("rgb", "depth")
"""The experts whose validation mIoU ranks the eligible candidates."""


def candidate_tolerance(rel: float) -> tuple[float, float]:
    """(absolute, relative) tolerance of a candidate; ValueError for one that was not declared."""
    if rel not in TIE_CANDIDATES:
        raise ValueError(f"tie tolerance {rel!r} is not a declared candidate; valid: {list(TIE_CANDIDATES)}")
    return (TIE_FLOOR, float(rel))


def summarise_candidate(cells: Mapping[str, Mapping]) -> dict:
    """One candidate's figures over environments: ``cells[env] = {"agreement": {net: share}, "miou": {expert:
    points}}`` -> worst agreement (and where), mean expert mIoU, and whether it is eligible."""
    if not cells:
        raise ValueError("summarise_candidate: no environments measured")
    worst, where, mious = 1.0, None, []
    for env, cell in sorted(cells.items()):
        missing = [n for n in SWEEP_NETWORKS if n not in cell.get("agreement", {})]
        missing += [f"{e} mIoU" for e in SWEEP_EXPERTS if e not in cell.get("miou", {})]
        if missing:
            raise ValueError(f"summarise_candidate: {env} lacks {missing}")
        for net in SWEEP_NETWORKS:
            share = float(cell["agreement"][net])
            if where is None or share < worst:
                worst, where = share, f"{env} {net}"
        mious += [float(cell["miou"][e]) for e in SWEEP_EXPERTS]
    return {"worst_agreement": worst, "worst_at": where, "expert_miou_mean": sum(mious) / len(mious),
            "eligible": worst >= AGREEMENT_TARGET}


def choose_tie_tolerance(candidates: Mapping[float, Mapping[str, Mapping]],
                         envs: Iterable[str] | None = None) -> dict:
    """The rule's pick over ``candidates[rel][env]`` cells (every candidate measured on the same ``envs``)."""
    if not candidates:
        raise ValueError("choose_tie_tolerance: no candidates measured")
    envs = sorted(envs) if envs is not None else sorted(next(iter(candidates.values())))
    table = {}
    for rel in sorted(candidates):
        if sorted(candidates[rel]) != envs:
            raise ValueError(f"choose_tie_tolerance: candidate {rel} measured on {sorted(candidates[rel])}, "
                             f"expected {envs}")
        table[rel] = summarise_candidate(candidates[rel])
    eligible = [rel for rel in sorted(table) if table[rel]["eligible"]]
    if eligible:
        best = max(table[rel]["expert_miou_mean"] for rel in eligible)
        pick = min(rel for rel in eligible if table[rel]["expert_miou_mean"] >= best - MIOU_TIE_POINTS)
        reason = (f"eligible: {eligible}; best mean expert mIoU {best:.2f}; smallest eligible within "
                  f"{MIOU_TIE_POINTS} point of it")
    else:
        pick = max(sorted(table), key=lambda rel: table[rel]["worst_agreement"])
        reason = "no candidate eligible: the highest worst-pair agreement"
    return {"pick": pick, "tolerance": list(candidate_tolerance(pick)), "eligible": eligible, "reason": reason,
            "table": {f"{rel:g}": row for rel, row in table.items()}}
