"""Protocol v2's subject, chosen on validation episodes by the rule declared before they ran.

The rule (``docs/protocols/declarations.md``, "Protocol v2's subject"): on the v1 validation grid
(``catalog.VALIDATION_GRIDS["v1"]``) and the policy-validation seeds 600-629, the candidate or comparator with the
highest pooled success, among those whose success is at least 0.9x the healthy single expert's on every validation
single-sensor failure; pooled successes within one episode's worth tie, and a tie goes to the simpler method (fewer
free parameters chosen on validation, then per-frame before per-region before per-pixel). The privileged switch runs
beside them as a reference and is never picked. ``validation_targets`` measures issue 34's targets for the pick.
Pure functions over per-seed outcomes; ``selection_argv`` is the run's command.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from uno_gym import catalog

CANDIDATES: tuple[str, ...] = ("uno-region", "uno++-region", "uno++-region-ic", "uno++-region-link")
"""The front-ends that fuse by region (``uno_gym.region_front_ends``)."""
COMPARATORS: tuple[str, ...] = ("uno++-gdc", "delta-switch", "max-confidence", "region-switch", "region-switch-ic",
                                "ssma", "fusenet", "rgb", "depth")
REFERENCE = "privileged-switch"
SEEDS = range(600, 630)
"""Policy-validation seeds of the selection run, 30 paired episodes per pair."""
V2_SEED_START = 600_000
"""First seed of v2's confirmatory block, declared with the rule."""
RATIO = 0.9
"""Of the healthy single expert's success, on every validation single-sensor failure."""
GRANULARITY = ("per-frame", "per-region", "per-pixel")
COMPLEXITY: Mapping[str, tuple[int, str]] = {
    "rgb": (0, "per-frame"), "depth": (0, "per-frame"), "delta-switch": (0, "per-frame"),
    "ssma": (0, "per-pixel"), "fusenet": (0, "per-pixel"), "max-confidence": (0, "per-pixel"),
    "uno++-gdc": (1, "per-frame"), "region-switch": (1, "per-region"), "uno-region": (1, "per-region"),
    "uno++-region": (1, "per-region"), "uno++-region-ic": (1, "per-region"), "region-switch-ic": (1, "per-region"),
    "uno++-region-link": (2, "per-region"),
}
"""Name -> (free parameters chosen on validation, granularity of its choice): the ties' order. The learned fusions'
weights are fitted on the training split, not chosen on validation; ``uno++-gdc`` has its link power k, the region
front-ends their patch size (the input contrast adds no parameter: the same patch, the same fitted frames), and
``uno++-region-link`` its link power k beside it."""
SWITCHES: tuple[str, ...] = ("delta-switch", "max-confidence", "region-switch", "region-switch-ic")
"""The switches the pick must beat by 1.1x where both sensors carry evidence (issue 34, target 1)."""

Outcomes = Mapping[str, Mapping[str, Mapping[str, Sequence[bool]]]]
"""``outcomes[env][front_end][condition]``: success per seed, in seed order (every pair on the same seeds)."""


def validation_families() -> Mapping[str, tuple[str, ...]]:
    """The v1 validation grid, family by family."""
    return catalog.VALIDATION_GRIDS["v1"]


def healthy_expert(condition: str) -> str | None:
    """The single expert a validation single-sensor failure leaves healthy (None for a condition on both)."""
    from uno_gym.conditions import degraded_sensors

    sensors = degraded_sensors(condition)
    return ("depth" if sensors[0] == "rgb" else "rgb") if len(sensors) == 1 else None


def selection_argv(env_id: str, out: str) -> list[str]:
    """``uno-gym`` arguments of the selection run of one environment: every candidate, comparator and the reference
    in one paired run on the validation grid (and clean fog 0), seeds 600-629."""
    names = [*CANDIDATES, *COMPARATORS, REFERENCE]
    conds = ["fog_0", *catalog.protocol_grid("v1", validation=True)]
    return ["evaluate", env_id, "--plugins", "uno_gym.region_front_ends", "--front-ends", ",".join(names),
            "--conditions", ",".join(conds), "--seeds", f"{SEEDS.start}-{SEEDS.stop - 1}", "--no-video",
            "--out", out]


def _rate(outcomes: Outcomes, env: str, fe: str, cond: str) -> float:
    runs = outcomes[env][fe][cond]
    if len(runs) != len(SEEDS):
        raise ValueError(f"{env} {fe} {cond}: {len(runs)} episodes, the rule needs {len(SEEDS)} paired seeds")
    return float(np.mean(runs))


def choose_subject(outcomes: Outcomes) -> dict:
    """The rule's pick over both environments' validation grids, with every front-end's pooled success and why it
    was or was not eligible."""
    fams = validation_families()
    conds = [c for names in fams.values() for c in names]
    single = {c: healthy_expert(c) for c in (*fams["rgb"], *fams["depth"])}
    names = [*CANDIDATES, *COMPARATORS]
    envs = sorted(outcomes)
    missing = [(e, n) for e in envs for n in (*names, "rgb", "depth") if n not in outcomes[e]]
    if missing:
        raise ValueError(f"choose_subject: no validation episodes for {missing}")
    rows = {}
    for n in names:
        pooled = float(np.mean([_rate(outcomes, e, n, c) for e in envs for c in conds]))
        short = [f"{e} {c}: {_rate(outcomes, e, n, c):.3f} < {RATIO} x {h} {_rate(outcomes, e, h, c):.3f}"
                 for e in envs for c, h in single.items()
                 if _rate(outcomes, e, n, c) < RATIO * _rate(outcomes, e, h, c) - 1e-12]
        params, granularity = COMPLEXITY[n]
        rows[n] = {"pooled": pooled, "eligible": not short, "short_of_healthy": short, "free_parameters": params,
                   "granularity": granularity, "candidate": n in CANDIDATES}
    eligible = [n for n in names if rows[n]["eligible"]]
    if not eligible:
        raise ValueError("choose_subject: no front-end is within 0.9x of the healthy expert on every single-sensor "
                         "failure, not even the single experts; check the run")
    tie = 1.0 / (len(SEEDS) * len(conds) * len(envs))
    best = max(rows[n]["pooled"] for n in eligible)
    tied = [n for n in eligible if rows[n]["pooled"] >= best - tie - 1e-12]
    pick = min(tied, key=lambda n: (rows[n]["free_parameters"], GRANULARITY.index(rows[n]["granularity"]),
                                    names.index(n)))
    beats = rows[pick]["candidate"]
    return {"pick": pick, "tied": tied, "tie_width": tie, "table": rows, "conditions": conds, "envs": envs,
            "note": None if beats else "no candidate that fuses by region beat the comparators: the rule picked "
                                       f"{pick}"}


def validation_targets(outcomes: Outcomes, pick: str, n_boot: int = 10_000) -> dict:
    """Issue 34's closed-loop targets for ``pick``: its pooled success over the validation joint and complementary
    conditions against the best switch there (>= 1.1x, paired bootstrap lower bound > 1), and the one-sided exact
    test of >= 0.9x the healthy expert on each validation single-sensor failure (``noninferiority``)."""
    from uno_gym.agents.benchmark.noninferiority import counts, paired_ratio_test, ratio_lower_bound
    from uno_gym.agents.report.stats import paired_bootstrap

    fams = validation_families()
    both = [*fams["joint"], *fams["complementary"]]
    envs = sorted(outcomes)

    def matrix(fe: str) -> np.ndarray:
        return np.asarray([outcomes[e][fe][c] for e in envs for c in both], np.float64)

    switch = max(SWITCHES, key=lambda s: matrix(s).mean())
    boot = paired_bootstrap(matrix(pick), matrix(switch), n_boot=n_boot)
    fusion = {"best_switch": switch, "ratio": boot["ratio"], "ratio_ci95": boot["ratio_ci95"],
              "met": boot["ratio"] >= 1.1 and boot["ratio_ci95"][0] > 1.0}
    single, by_table = {}, {}
    for e in envs:
        for c in (*fams["rgb"], *fams["depth"]):
            h = healthy_expert(c)
            a, b = np.asarray(outcomes[e][pick][c], bool), np.asarray(outcomes[e][h][c], bool)
            key = counts(a, b)  # the test depends on the 2x2 table only: each distinct one is computed once
            if key not in by_table:
                by_table[key] = (paired_ratio_test(a, b, RATIO)["p"], ratio_lower_bound(a, b))
            p, bound = by_table[key]
            single[f"{e} {c}"] = {"healthy": h, "p": p, "lower_bound": bound, "table": list(key),
                                  "success": float(a.mean()), "healthy_success": float(b.mean()), "met": p <= 0.05}
    return {"pick": pick, "fusion_vs_switches": fusion, "single_sensor": single,
            "single_sensor_met": all(v["met"] for v in single.values())}
