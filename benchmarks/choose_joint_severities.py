"""Choose the severities of the v1 grid's joint conditions from the single experts' validation-split mIoU.

A joint condition degrades both sensors at once. Each part's severity is chosen so that the expert reading that
sensor, alone, is clearly below clean but not useless: its mIoU under the part lies within ``BAND`` of its clean
(fog 0) mIoU, on the perception *validation* split, in every environment (the severity whose worst ratio over the
environments is nearest the band's middle, among those inside the band everywhere). Only the shipped ``rgb`` and
``depth`` experts are evaluated: no fusion's result enters the choice. The validation grid's joint conditions
(validation degradations only) are chosen by the same rule. The complementary conditions are dead sensors by design
(severity 5 in their regions); their single-expert mIoU is reported, not chosen on.

    uno-gym perception collect uno_gym/Drive-v0 --out data/drive --frames 480 --split val --seed 0
    uno-gym perception collect uno_gym/Navigate-v0 --out data/navigate --frames 480 --split val --seed 0
    python benchmarks/choose_joint_severities.py            # writes docs/results/v1_grid/severities.{json,md}

Joint candidates whose parts find no severity inside the band are listed as rejected; ``uno_gym.catalog``'s
``COMPOSITE_CONDITIONS`` holds the chosen ones (``--check`` fails if it disagrees with this script's choice).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.perception import load_front_end
from uno_gym.perception.dataset import load_split
from uno_gym.perception.frames import condition_frames
from uno_gym.perception.metrics import confusion, mean_iou

BAND = (0.35, 0.75)
"""A part's single expert keeps this share of its clean mIoU (validation split)."""
TARGET = 0.55
"""Within the band, the severity whose worst ratio over the environments is nearest this wins."""
SEVERITIES = (1, 2, 3, 4, 5)
LADDER: tuple[tuple[int, str | None], ...] = (
    (1, "patch25"), (1, "patch50"), (1, "patch75"), *((s, None) for s in SEVERITIES),
    (2, "patch25"), (2, "patch50"), (3, "patch25"), (3, "patch50"))
"""Candidate strengths of a part: severity 1 over a random patch of 25 / 50 / 75 % of the frame (drawn per frame,
``uno_gym.conditions.Patch``), the whole frame at severities 1 to 5, and severities 2 and 3 over 25 / 50 % patches (the
severity scale alone starts too strong for some parts: the Drive depth expert keeps about 20 % of its clean mIoU
under depth noise at severity 1, and the two environments' experts differ in how fast they fall)."""


def label(part: str, level: tuple[int, str | None]) -> str:
    """The part at one ladder level, as a composite-condition token."""
    sev, where = level
    return f"{part}:{sev}" + (f"@{where}" if where else "")

STUDY_JOINT = {  # name -> (RGB part, depth part): study degradations only (none of the validation ones)
    "joint_snow_shot": ("snow", "depth_shot_noise"),
    "joint_frost_impulse": ("frost", "depth_impulse_noise"),
    "joint_impulse_dropout": ("impulse_noise", "depth_dropout"),
    "joint_pixelate_gaussian": ("pixelate", "depth_gaussian_noise"),
    "joint_jpeg_dropout": ("jpeg_compression", "depth_dropout"),
    "joint_snow_gaussian": ("snow", "depth_gaussian_noise"),
}
VALIDATION_JOINT = {  # validation degradations only
    "val_joint_contrast_holes": ("contrast", "depth_holes"),
    "val_joint_gaussian_holes": ("gaussian_noise", "depth_holes"),
    "val_joint_shot_quantization": ("shot_noise", "depth_quantization"),
    "val_joint_lens_dirt_quantization": ("lens_dirt", "depth_quantization"),
    "val_joint_occlusion_quantization": ("occlusion", "depth_quantization"),
}
FIRST_PASS_REJECTED = {  # candidates of the first pass (docs/results/v1_grid/first_pass.md): no level in the band
    "joint_blur_gaussian": "motion_blur keeps 85 % of the Navigate RGB expert's clean mIoU even at severity 5",
    "joint_brightness_shot": "brightness keeps 75-99 % on Navigate at every severity",
    "val_joint_defocus_quantization": "defocus_blur keeps 95 % on Navigate at severity 5",
}
COMPLEMENTARY = ("comp_blackout_lr", "comp_blackout_tb", "val_comp_signal_loss_lr", "val_comp_flatline_tb")
ENVS = {"Drive": "data/drive", "Navigate": "data/navigate"}


def expert_miou(front_end, val: dict, max_depth: float, condition: str, seed: int, batch: int = 64) -> float:
    """mIoU (%) of one front-end on the validation frames of one condition."""
    cond = cond_lib.resolve(condition)
    rgb, depth, seg = condition_frames(val, cond, max_depth, seed)
    conf = 0
    for i in range(0, len(seg), batch):
        probs, _ = front_end.predict(rgb[i:i + batch], depth[i:i + batch])
        conf = conf + confusion(probs.argmax(1), seg[i:i + batch], front_end.num_classes)
    return mean_iou(conf)


def choose(ratios: dict[str, dict[str, float]]) -> tuple[str | None, str]:
    """The ladder level inside the band in every environment, worst ratio nearest ``TARGET`` (None: none is)."""
    lo, hi = BAND
    levels = list(next(iter(ratios.values())))
    inside = [t for t in levels if all(lo <= r[t] <= hi for r in ratios.values())]
    if not inside:
        return None, f"no level keeps {lo:.0%}-{hi:.0%} of clean mIoU in every environment"
    best = min(inside, key=lambda t: max(abs(r[t] - TARGET) for r in ratios.values()))
    return best, "inside the band in every environment, worst ratio nearest the target"


def run(seed: int = 0, cache: dict | None = None) -> dict:
    """Evaluate every candidate; ``cache``: an earlier output of this script (same seed), whose mIoU values are
    reused (every evaluation is deterministic in the seed and the condition name)."""
    cache = cache if cache and cache.get("seed") == seed and cache.get("split") == "val" else {}
    parts = sorted({p for pair in (*STUDY_JOINT.values(), *VALIDATION_JOINT.values()) for p in pair})
    out: dict = {"band": list(BAND), "target": TARGET, "split": "val", "seed": seed, "experts": ["rgb", "depth"],
                 "ladder": [label("x", lv) for lv in LADDER],
                 "environments": {}, "parts": {}, "joint": {}, "complementary": {}}
    per_env: dict[str, dict] = {}
    for family, data in ENVS.items():
        val, meta = load_split(data, "val")
        experts = {m: load_front_end(m, env=family) for m in ("rgb", "depth")}
        old = cache.get("environments", {}).get(family, {})
        clean = old.get("clean_miou") or {m: expert_miou(fe, val, meta.max_depth, "fog_0", seed)
                                          for m, fe in experts.items()}
        table: dict[str, dict[str, float]] = {}
        for part in parts:
            m = "depth" if part.startswith("depth_") else "rgb"
            known = cache.get("parts", {}).get(part, {}).get("miou", {}).get(family) or {}
            table[part] = {label(part, lv): known[label(part, lv)] if label(part, lv) in known else
                           expert_miou(experts[m], val, meta.max_depth, label(part, lv), seed) for lv in LADDER}
            print(family, part, {t: round(v, 1) for t, v in table[part].items()}, file=sys.stderr, flush=True)
        comp = old.get("complementary_miou") or {
            c: {m: expert_miou(fe, val, meta.max_depth, c, seed) for m, fe in experts.items()} for c in COMPLEMENTARY}
        per_env[family] = {"clean": clean, "parts": table, "complementary": comp}
        out["environments"][family] = {"data": data, "frames": int(len(val["fog"])),
                                       "clean_miou": clean, "complementary_miou": comp}
    for part in parts:
        m = "depth" if part.startswith("depth_") else "rgb"
        ratios = {f: {t: v / per_env[f]["clean"][m] for t, v in per_env[f]["parts"][part].items()} for f in ENVS}
        chosen, why = choose(ratios)
        out["parts"][part] = {"expert": m, "chosen": chosen, "reason": why,
                              "miou": {f: per_env[f]["parts"][part] for f in ENVS}, "ratio": ratios}
    for grid, table in (("study", STUDY_JOINT), ("validation", VALIDATION_JOINT)):
        for name, pair in table.items():
            tokens = [out["parts"][p]["chosen"] for p in pair]
            ok = all(t is not None for t in tokens)
            out["joint"][name] = {"grid": grid, "parts": list(pair), "chosen": ok,
                                  "spec": "+".join(tokens) if ok else None}
    for c in COMPLEMENTARY:
        out["complementary"][c] = {"spec": catalog.COMPOSITE_CONDITIONS[c],
                                   "ratio": {f: {m: per_env[f]["complementary"][c][m] / per_env[f]["clean"][m]
                                                 for m in ("rgb", "depth")} for f in ENVS}}
    return out


def markdown(res: dict) -> str:
    lo, hi = res["band"]
    frames = ", ".join(f"{f}: {e['frames']} frames" for f, e in res["environments"].items())
    lines = [
        "# v1 grid: how the joint severities were chosen",
        "",
        f"Each part of a joint condition takes the severity at which its single expert (the shipped `rgb` or `depth` "
        f"network, alone) keeps {lo:.0%}-{hi:.0%} of its clean (fog 0) mIoU on the perception validation split "
        f"(`--split val --seed 0`, {frames}) "
        f"in every environment, the worst ratio nearest {res['target']:.0%}. No fusion's result enters the choice. "
        "Written by `python benchmarks/choose_joint_severities.py`.",
        "",
        "Clean mIoU (%): " + "; ".join(f"{f} rgb {e['clean_miou']['rgb']:.1f}, depth {e['clean_miou']['depth']:.1f}"
                                      for f, e in res["environments"].items()),
        "",
        "Share of clean mIoU per candidate level (severity 1 over a random 25 / 50 / 75 % patch, the whole frame "
        "at severities 1-5, severities 2 and 3 over 25 / 50 % patches):",
        "",
        "| part | expert | " + " | ".join(f"{f}: 1@p25 1@p50 1@p75 s1 s2 s3 s4 s5 2@p25 2@p50 3@p25 3@p50"
                                          for f in res["environments"]) + " | chosen |",
        "|---|---|" + "---|" * len(res["environments"]) + "---|",
    ]
    for part, p in res["parts"].items():
        cells = [" ".join(f"{v:.2f}" for v in p["ratio"][f].values()) for f in res["environments"]]
        lines.append(f"| `{part}` | {p['expert']} | " + " | ".join(cells) + f" | `{p['chosen'] or '-'}` |")
    lines += ["", "| joint condition | grid | parts | chosen |", "|---|---|---|---|"]
    for name, j in res["joint"].items():
        lines.append(f"| `{name}` | {j['grid']} | `{j['spec'] or '+'.join(j['parts'])}` | "
                     f"{'yes' if j['chosen'] else 'rejected: a part has no severity inside the band'} |")
    lines += ["", "Rejected in the first pass (`first_pass.md`, the same rule on a shorter list of levels): "
              + "; ".join(f"`{n}` ({why})" for n, why in FIRST_PASS_REJECTED.items()) + "."]
    lines += ["", "Complementary conditions (dead sensors by design, severity 5 in their regions; reported, not "
              "chosen on): share of clean mIoU per single expert.", "",
              "| condition | " + " | ".join(f"{f} rgb / depth" for f in res["environments"]) + " |",
              "|---|" + "---|" * len(res["environments"])]
    for c, v in res["complementary"].items():
        lines.append(f"| `{c}` | " + " | ".join(f"{v['ratio'][f]['rgb']:.2f} / {v['ratio'][f]['depth']:.2f}"
                                              for f in res["environments"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results/v1_grid")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", action="store_true", help="fail unless the catalogue holds this script's choice")
    ap.add_argument("--fresh", action="store_true", help="evaluate everything again (default: reuse the mIoU values "
                    "of OUT/severities.json, deterministic in the seed and condition)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    previous = out / "severities.json"
    cache = None if args.fresh or not previous.is_file() else json.loads(previous.read_text())
    res = run(args.seed, cache)
    out.mkdir(parents=True, exist_ok=True)
    (out / "severities.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / "severities.md").write_text(markdown(res))
    chosen = {n: j["spec"] for n, j in res["joint"].items() if j["chosen"]}
    differs = {n: (s, catalog.COMPOSITE_CONDITIONS.get(n)) for n, s in chosen.items()
               if catalog.COMPOSITE_CONDITIONS.get(n) != s}
    print(json.dumps(chosen, indent=1))
    if args.check and differs:
        print(f"the catalogue differs from the choice: {differs}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
