"""Where each degradation puts the experts' deviation ratios: what the ``-cl`` / ``-gd`` front-ends can see.

The oracle drives (so every condition sees the same kind of scenes); on its frames each expert's per-image δ is
computed with the shipped in-loop statistics (``calibration_loop.json``), and the ``-gd`` relative link
``(δ_i / max_j δ_j)^k`` at the shipped k. Conditions are grouped by role (training, study, validation, other):
a free parameter chosen on the validation group can only act on what separates the groups here. A second,
exploratory column asks whether a regional signal would separate them better: δ of the *peak* 4x4-region
entropy, against statistics of this run's own training-condition frames. Where the shipped loop calibration
has them, the ``uno++-gdc`` columns add the consistency ratio c (of the two experts' disagreement) and the
link each expert gets from the sharpened power k / c.

``uno-gym inspect delta-profile uno_gym/Drive-v0`` (default ``--out results/diagnosis/Drive-v0``) writes
``delta_profile.json``, ``delta_profile.md`` and ``delta_profile.png``. Seeds default to the development block,
never the confirmatory.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from uno_gym import catalog
from uno_gym.options import add_env, add_out, add_seeds, comma_list
from uno_gym.provenance import command_line, write_json_atomic

GRID = 4
"""Regions per side for the peak-region entropy (exploratory column)."""
ROLES = ("training", "study", "validation", "other")
"""Condition groups, in table order."""
GD_LINK = "relative"
"""The link type of the ``-gd`` columns (``catalog.LINK_TYPES``; its maths: ``uno_gym.links``)."""
GDC_LINK = "consistency"
"""The link type of the ``uno++-gdc`` columns: its statistic's ratio is the c column."""


def condition_role(name: str) -> str:
    """``training`` (fog 0 / 50), ``study`` (the study's conditions and schedules), ``validation`` or ``other``."""
    from uno_gym import conditions as cond_lib
    from uno_gym.agents.engine.run import STUDY_SCHEDULES

    if name in {c.name for c in cond_lib.TRAIN_CONDITIONS}:
        return "training"
    if name in (*cond_lib.names(), *STUDY_SCHEDULES):
        return "study"
    if name in (*catalog.VALIDATION_DEGRADATIONS, *catalog.VALIDATION_SENSOR_FAILURES):
        return "validation"
    return "other"


def default_conditions() -> tuple[str, ...]:
    """Training fogs, the study's degrading conditions, the validation degradations and sensor failures."""
    from uno_gym import conditions as cond_lib
    from uno_gym.agents.engine.run import STUDY_SCHEDULES

    return (*cond_lib.names(), *STUDY_SCHEDULES, *catalog.VALIDATION_DEGRADATIONS,
            *catalog.VALIDATION_SENSOR_FAILURES)


def link_values(link: str, deltas: np.ndarray, k: float, ratio: np.ndarray | None = None) -> np.ndarray:
    """The link probabilities of link type ``link`` per expert (rows) and frame (columns) of δ ``(E, N)``, at k, with
    the per-frame deviation ratio ``ratio`` ``(N,)`` of its statistic where it reads one: the front-ends' own maths
    (``uno_gym.links.weights``), in float64."""
    import torch

    from uno_gym import links

    d = torch.from_numpy(np.asarray(deltas, np.float64))
    r = None if ratio is None else torch.from_numpy(np.asarray(ratio, np.float64).reshape(-1))
    return links.weights(link, d, float(k), ratio=r).numpy()


def relative_link(deltas: np.ndarray, k: float) -> np.ndarray:
    """The ``-gd`` link ``(δ_i / max_j δ_j)^k`` per expert (rows) and frame (columns) of δ ``(E, N)``."""
    return link_values("relative", deltas, k)


def region_peak(pixel_map: np.ndarray, grid: int = GRID) -> np.ndarray:
    """Per frame, the largest mean over a ``grid`` x ``grid`` partition of a per-pixel map ``(N, H, W)``."""
    n, h, w = pixel_map.shape
    if h % grid or w % grid:
        raise ValueError(f"a {h}x{w} map does not split into {grid}x{grid} regions")
    cells = pixel_map.reshape(n, grid, h // grid, grid, w // grid).mean(axis=(2, 4))
    return cells.reshape(n, -1).max(axis=1)


def rises_ratio(values: np.ndarray, mean: float, std: float) -> np.ndarray:
    """The paper's deviation ratio for a metric that rises out of distribution (``uncertainty.deviation_ratio``)."""
    from uno_gym.uncertainty import deviation_ratio

    return deviation_ratio(np.asarray(values, np.float64), mean, std, "rises").numpy()


def frame_deltas(weights: Path, rgb: np.ndarray, depth: np.ndarray, batch: int = 50) -> dict[str, np.ndarray]:
    """Per frame: δ_min of each expert under the loop statistics (keys ``rgb``, ``depth``), its peak-region
    entropy (``rgb_peak``, ``depth_peak``) and, where the shipped loop calibration has them, the deviation ratio
    of the two experts' disagreement (``consistency``: what ``uno++-gdc`` reads): one ``expert_pass``."""
    import torch

    from uno_gym import links
    from uno_gym.perception.expert_pass import expert_pass
    from uno_gym.perception.loader import load_loop_calibration
    from uno_gym.perception.weights import load_models
    from uno_gym.uncertainty import DeltaCalibrator, entropy, image_mean
    from uno_gym.uno import MODALITIES

    models, manifest = load_models(weights)
    loop = load_loop_calibration(weights, len(manifest["class_names"]), required=True)
    cal = DeltaCalibrator(loop.stats, MODALITIES, ("entropy", "temperature"))
    statistics = loop.statistics(catalog.link_type(GDC_LINK))
    cons = None if statistics is None else links.statistic_calibrator(GDC_LINK, statistics)

    def measure(b) -> dict[str, np.ndarray]:
        values, peaks = [], {}
        for name in MODALITIES:
            h = entropy(b.logits[name])
            values.append(torch.stack([image_mean(h), image_mean(models[f"tempnet_{name}"](b.inputs[name]))]))
            peaks[name] = region_peak(h.numpy())
        delta = cal(torch.stack(values)).numpy()  # (E, B)
        out = {}
        if cons is not None:
            logits = torch.stack([b.logits[name] for name in MODALITIES])
            out["consistency"] = links.statistic_ratio(GDC_LINK, cons, logits).numpy()
        for j, name in enumerate(MODALITIES):
            out[name] = delta[j]
            out[f"{name}_peak"] = peaks[name]
        return out

    return expert_pass(models, manifest, rgb, depth, measure, batch)


def summarise(per_condition: dict[str, dict[str, np.ndarray]], k: float, k_gdc: float | None = None) -> list[dict]:
    """One row per condition: its role, the sensor it degrades, mean δ and mean ``-gd`` link (at ``k``) per
    expert, the mean peak-region δ against the training conditions' frames and, where the frames carry them, the
    mean consistency ratio and ``-gdc`` link (power ``k_gdc / c``)."""
    from uno_gym.conditions import degraded_sensors
    from uno_gym.uno import MODALITIES

    train = [c for c in per_condition if condition_role(c) == "training"]
    if not train:
        raise ValueError("the profile needs a training condition (fog_0 or fog_50) as its reference")
    ref = {m: np.concatenate([per_condition[c][f"{m}_peak"] for c in train]) for m in MODALITIES}
    rows = []
    for cond, d in per_condition.items():
        deltas = np.stack([d[m] for m in MODALITIES]).astype(np.float64)
        row = {
            "condition": cond, "role": condition_role(cond),
            "degrades": s[0] if len(s := degraded_sensors(cond)) == 1 else "-",
            "frames": int(deltas.shape[1]),
            "delta": {m: float(deltas[i].mean()) for i, m in enumerate(MODALITIES)},
            "link": dict(zip(MODALITIES, map(float, link_values(GD_LINK, deltas, k).mean(axis=1)))),
            "peak_delta": {m: float(rises_ratio(d[f"{m}_peak"], ref[m].mean(), ref[m].std()).mean())
                           for m in MODALITIES},
        }
        if k_gdc is not None and "consistency" in d:
            c = np.asarray(d["consistency"], np.float64)
            row["consistency"] = float(c.mean())
            row["gdc_link"] = dict(zip(MODALITIES, map(float, link_values(GDC_LINK, deltas, k_gdc, c).mean(axis=1))))
        rows.append(row)
    order = {r: i for i, r in enumerate(ROLES)}
    return sorted(rows, key=lambda r: (order[r["role"]], r["degrades"], r["delta"].get(r["degrades"], 1.0)))


def render(report: dict) -> str:
    """The profile as a Markdown table, grouped by role."""
    gdc = all("gdc_link" in r for r in report["rows"])
    lines = [f"# Deviation-ratio profile: {report['env_id']}, seeds {report['seeds'][0]}-{report['seeds'][-1]}", "",
             f"Generated by `{report['command']}`; do not edit by hand. The oracle drives; {report['frames']} frames "
             f"in all (every {report['stride']}th step). δ: each expert's δ_min (entropy and TempNet temperature) "
             f"under the shipped in-loop statistics; link: the `-gd` relative link at the shipped k = "
             f"{report['k']:g}; peak δ (exploratory): δ of the highest {GRID}x{GRID}-region mean entropy against "
             "this run's training-condition frames."
             + (f" c: the deviation ratio of the two experts' disagreement (in-loop statistics); gdc link: "
                f"`uno++-gdc`'s link, the relative δ to the power k / c with k = {report['k_gdc']:g}." if gdc else ""),
             "",
             "| role | condition | degrades | δ rgb | δ depth | link rgb | link depth | peak δ rgb | peak δ depth |"
             + (" c | gdc link rgb | gdc link depth |" if gdc else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|---|---|" if gdc else "")]
    for r in report["rows"]:
        cells = [r["role"], r["condition"], r["degrades"], *(f"{r[key][m]:.2f}" for key in ("delta", "link", "peak_delta")
                                                             for m in ("rgb", "depth"))]
        if gdc:
            cells += [f"{r['consistency']:.2f}", *(f"{r['gdc_link'][m]:.2f}" for m in ("rgb", "depth"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(report: dict, path: Path) -> None:
    """Each degrading condition's δ of the expert it degrades and its links, coloured by role: what a validation
    set spans, and where a front-end mutes the failing sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report["rows"] if r["degrades"] in r["delta"]]
    colors = {"study": "tab:red", "validation": "tab:blue", "other": "tab:green", "training": "0.5"}
    fig, ax = plt.subplots(figsize=(7, 0.28 * len(rows) + 1.4))
    for y, r in enumerate(rows):
        m, c = r["degrades"], colors[r["role"]]
        ax.plot([r["delta"][m]], [y], "o", color=c)
        ax.plot([r["link"][m]], [y], "x", color=c)
        if "gdc_link" in r:
            ax.plot([r["gdc_link"][m]], [y], "^", color=c, mfc="none")
    ax.set_yticks(range(len(rows)), [f"{r['condition']} ({r['degrades']})" for r in rows], fontsize=7)
    ax.set_xlim(0, 1.02)
    label = f"o: δ of the degraded expert   x: its -gd link (k = {report['k']:g})"
    if report.get("k_gdc") is not None:
        label += f"   △: its -gdc link (k = {report['k_gdc']:g})"
    ax.set_xlabel(label, fontsize=8)
    ax.set_title(f"{report['env_id']}: " + ", ".join(f"{k} = {v.split(':')[-1]}" for k, v in colors.items()
                                                     if k != "training") + " (one row per degrading condition)",
                 fontsize=8)
    ax.grid(axis="x", color="0.9")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym inspect delta-profile``."""
    add_env(p)
    p.add_argument("--conditions", default=None,
                   help="comma-separated conditions (default: training fogs, the study grid, the validation set)")
    add_seeds(p, range(1000, 1003), "episode seeds, A-B inclusive (development block)")
    p.add_argument("--stride", type=int, default=5, help="keep every STRIDE-th step's frame")
    add_out(p, "output directory (default results/diagnosis/<env>)")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym inspect delta-profile``."""

    from tqdm import tqdm

    from uno_gym import conditions as cond_lib
    from uno_gym.agents.engine.rollout import rollout_frames
    from uno_gym.agents.engine.run import policy_path
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception import loop_calibration
    from uno_gym.perception.weights import shipped_dir

    entry = catalog.env_entry(args.env_id)
    seeds = catalog.seed_block("development_study").parse(args.seeds)
    if args.stride < 1:
        raise ValueError(f"--stride must be a positive integer, got {args.stride}")
    conds = comma_list(args.conditions, default_conditions())
    for c in conds:
        cond_lib.check_name(c)
    weights = shipped_dir(entry.id)
    loop = loop_calibration.read(weights)
    k = float(loop.get("relative_link_power") or 0.0)
    k_gdc = loop.get("consistency_link_power")
    policy = load_policy(policy_path(entry.id))
    per_condition = {}
    for cond in tqdm(conds, desc="delta-profile", unit="condition"):
        rgb, depth, _ = rollout_frames(entry.id, policy, [(s, catalog.ORACLE, cond) for s in seeds], stride=args.stride)
        per_condition[cond] = frame_deltas(weights, rgb, depth)
    report = {"env_id": entry.id, "seeds": [seeds[0], seeds[-1]], "stride": args.stride, "k": k, "k_gdc": k_gdc,
              "frames": int(sum(len(v["rgb"]) for v in per_condition.values())),
              "command": command_line(),
              "rows": summarise(per_condition, k, k_gdc)}
    out = Path(args.out or f"results/diagnosis/{entry.id.split('/')[-1]}")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "delta_profile.json", report, newline=True)
    (out / "delta_profile.md").write_text(render(report))
    plot(report, out / "delta_profile.png")
    print((out / "delta_profile.md").read_text())
    return 0
