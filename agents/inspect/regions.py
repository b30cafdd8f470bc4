"""Where fusion goes wrong, region by region: accuracy split by which sensor is degraded at each pixel.

On the perception validation split under the validation grid (``catalog.VALIDATION_GRIDS``: single-sensor, joint and
complementary families; never a study condition), every front-end's map is scored separately on the pixels where
only RGB is degraded, only depth, both, or neither (the condition's degradation masks, frame by frame). A front-end
that fuses by region should keep the healthy sensor's accuracy in each region; one δ per frame cannot. For front-ends
with a δ map (the region front-ends) the mean δ of each expert inside and outside its degraded pixels is reported too.

``uno-gym inspect regions uno_gym/Drive-v0 --data DATA --weights W --plugins uno_gym.region_front_ends --out DIR``
writes ``regions.json``, ``regions.md`` and ``regions.png`` (accuracy by region, pooled over the joint and
complementary families, and one complementary frame with each expert's δ map).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.options import add_env, add_out, add_weights, comma_list
from uno_gym.provenance import command_line, environment, write_json_atomic

REGIONS: tuple[str, ...] = ("neither", "rgb only", "depth only", "both")
"""How the pixels of a frame are split: by which of the two sensors the condition degrades there."""
DEFAULT_FRONT_ENDS: tuple[str, ...] = ("rgb", "depth", "ssma", "fusenet", "noisyor", "uno", "uno++", "uno++-gdc",
                                       "delta-switch", "max-confidence", "uno-region", "uno++-region", "region-switch")
"""Compared by default (each skipped, with a line, where the weights cannot build it)."""
FUSED_FAMILIES: tuple[str, ...] = ("joint", "complementary")
"""The families whose pixels the figure pools: where both sensors carry part of the evidence."""


def region_of(masks: dict[str, np.ndarray]) -> np.ndarray:
    """Per pixel, the index into ``REGIONS`` of bool masks ``{"rgb": (N, H, W), "depth": (N, H, W)}``."""
    return masks["rgb"].astype(np.int8) + 2 * masks["depth"].astype(np.int8)


def region_scores(pred: np.ndarray, seg: np.ndarray, region: np.ndarray, num_classes: int) -> dict[str, dict]:
    """Per region: its pixel count, pixel accuracy and mIoU (over classes present there) of ``pred`` against
    ``seg`` (all ``(N, H, W)``)."""
    from uno_gym.perception.metrics import confusion, mean_iou

    out = {}
    for i, name in enumerate(REGIONS):
        sel = region == i
        n = int(sel.sum())
        if not n:
            out[name] = {"pixels": 0, "accuracy": None, "miou": None}
            continue
        conf = confusion(pred[sel], seg[sel], num_classes)
        out[name] = {"pixels": n, "accuracy": float(100.0 * (pred[sel] == seg[sel]).mean()),
                     "miou": float(mean_iou(conf))}
    return out


def delta_maps(front_end, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray | None:
    """Each expert's δ map ``(E, N, H, W)`` of a region front-end (None for any other)."""
    import torch

    from uno_gym.preprocess import to_tensors

    module = getattr(front_end, "module", None)
    if not hasattr(module, "delta_maps"):
        return None
    out = []
    with torch.no_grad():
        for i in range(0, len(rgb), 50):
            r, d = to_tensors(rgb[i : i + 50], depth[i : i + 50], front_end.max_depth)
            out.append(module.delta_maps(module.run_networks(r, d)).numpy())
    return np.concatenate(out, axis=1)


def _predict(fe, rgb: np.ndarray, depth: np.ndarray, masks: dict[str, np.ndarray], i: int) -> np.ndarray:
    """Probabilities of frames ``i .. i+50``; a privileged reference is told the degraded pixels, as in the loop."""
    sl = slice(i, i + 50)
    if getattr(fe, "reads_degraded", False):
        return fe.predict(rgb[sl], depth[sl], degraded={m: v[sl] for m, v in masks.items()})[0]
    return fe.predict(rgb[sl], depth[sl])[0]


def pooled(rows: dict[str, dict[str, dict]], conditions: list[str]) -> dict[str, dict]:
    """Pixel-weighted accuracy per region over ``conditions`` (``rows[condition][region]``)."""
    out = {}
    for name in REGIONS:
        n = sum(rows[c][name]["pixels"] for c in conditions)
        acc = sum(rows[c][name]["pixels"] * (rows[c][name]["accuracy"] or 0.0) for c in conditions)
        out[name] = {"pixels": n, "accuracy": acc / n if n else None}
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym inspect regions``."""
    add_env(p)
    p.add_argument("--data", required=True, help="perception dataset with the val split")
    p.add_argument("--front-ends", default=",".join(DEFAULT_FRONT_ENDS), help="comma-separated front-ends")
    p.add_argument("--conditions", default="all", help="validation conditions (default: the v1 validation grid)")
    add_weights(p)
    add_out(p, "output directory (default results/regions/<env>)")


def _figure(path: Path, table: dict, example: dict | None, front_ends: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 1 + (0 if example is None else len(example["panels"]))
    fig = plt.figure(figsize=(max(10, 2.2 * cols), 7.5))
    ax = fig.add_subplot(2, 1, 1)
    x = np.arange(len(front_ends))
    w = 0.8 / len(REGIONS)
    for j, name in enumerate(REGIONS):
        v = [table[fe][name]["accuracy"] or 0.0 for fe in front_ends]
        ax.bar(x - 0.4 + w * (j + 0.5), v, w, label=f"{name} degraded" if name != "neither" else "neither degraded")
    ax.set_xticks(x, front_ends, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("pixel accuracy (%)")
    ax.set_title("validation joint + complementary conditions: accuracy by which sensor is degraded there")
    ax.legend(fontsize=7, ncol=4)
    if example is not None:
        for k, (title, img, kw) in enumerate(example["panels"]):
            a = fig.add_subplot(2, len(example["panels"]), len(example["panels"]) + k + 1)
            a.imshow(img, **kw)
            a.set_title(title, fontsize=7)
            a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def frame_accuracy(cell: dict[str, dict]) -> float | None:
    """Whole-frame pixel accuracy (%) of one condition's region scores (pixel-weighted over the regions)."""
    n = sum(v["pixels"] for v in cell.values())
    return sum(v["pixels"] * (v["accuracy"] or 0.0) for v in cell.values()) / n if n else None


def render(result: dict) -> str:
    """regions.md from regions.json: accuracy by region pooled over the joint and complementary conditions, then
    whole-frame accuracy per condition."""
    table = result["pooled_joint_complementary"]
    lines = [f"# Accuracy by region: {result['env_id']}, validation grid", "",
             "Pixel accuracy (%) pooled over the validation joint and complementary conditions, by which sensor the "
             "condition degrades at the pixel.", "", "| front-end | " + " | ".join(REGIONS) + " |",
             "|---|" + "---|" * len(REGIONS)]
    for fe in table:
        cells = [f"{table[fe][r]['accuracy']:.1f}" if table[fe][r]["accuracy"] is not None else "-" for r in REGIONS]
        lines.append(f"| {fe} | " + " | ".join(cells) + " |")
    conds = result["conditions"]
    lines += ["", "Whole-frame pixel accuracy (%) per condition.", "",
              "| front-end | " + " | ".join(f"`{c}`" for c in conds) + " |", "|---|" + "---|" * len(conds)]
    for fe, rows in result["by_condition"].items():
        cells = [frame_accuracy(rows[c]) if c in rows else None for c in conds]
        lines.append(f"| {fe} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in cells) + " |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym inspect regions``."""
    from uno_gym import conditions as cond_lib
    from uno_gym.perception.dataset import load_split
    from uno_gym.perception.frames import condition_frames_and_masks
    from uno_gym.perception.loader import load_front_end

    entry = catalog.env_entry(args.env_id)
    grid = catalog.VALIDATION_GRIDS["v1"]
    conds = list(catalog.protocol_grid("v1", validation=True)) if args.conditions == "all" else [
        cond_lib.check_name(c) for c in comma_list(args.conditions, ())]
    val, meta = load_split(args.data, "val")
    out = Path(args.out or f"results/regions/{entry.id.split('/')[-1]}")
    out.mkdir(parents=True, exist_ok=True)
    front_ends, skipped = {}, {}
    for name in comma_list(args.front_ends, DEFAULT_FRONT_ENDS):
        try:
            front_ends[name] = load_front_end(name, entry.id, weights=args.weights)
        except ValueError as err:  # e.g. the region front-ends without `calibrate local`, or not registered
            skipped[name] = str(err)
            print(f"skipped {name}: {err}")
    rows: dict[str, dict[str, dict]] = {fe: {} for fe in front_ends}
    deltas: dict[str, dict[str, dict]] = {}
    example = None
    c = len(meta.class_names)
    for cname in tqdm(conds, desc="conditions"):
        rgb, depth, seg, masks = condition_frames_and_masks(val, cond_lib.resolve(cname), meta.max_depth, seed=0)
        region = region_of(masks)
        for name, fe in front_ends.items():
            probs = np.concatenate([_predict(fe, rgb, depth, masks, i) for i in range(0, len(rgb), 50)])
            pred = probs.argmax(1)
            rows[name][cname] = region_scores(pred, seg, region, c)
            maps = delta_maps(fe, rgb, depth)
            if maps is not None:
                deltas.setdefault(name, {})[cname] = {
                    expert: {"inside": float(maps[k][masks[expert]].mean()) if masks[expert].any() else None,
                             "outside": float(maps[k][~masks[expert]].mean()) if (~masks[expert]).any() else None}
                    for k, expert in enumerate(fe.module.inputs)}
                if example is None and cname in grid["complementary"]:
                    i = int(np.argmax(masks["rgb"].mean(axis=(1, 2)) * masks["depth"].mean(axis=(1, 2))))
                    colors = np.asarray(meta.class_colors, np.uint8)
                    example = {"condition": cname, "front_end": name, "panels": [
                        ("degraded RGB", rgb[i], {}), ("degraded depth", depth[i, ..., 0], {"cmap": "gray"}),
                        ("ground truth", colors[seg[i]], {}), (f"{name}", colors[pred[i]], {}),
                        *[(f"δ {expert}", maps[k][i], {"vmin": 0, "vmax": 1, "cmap": "viridis"})
                          for k, expert in enumerate(fe.module.inputs)]]}
    fused = [cn for fam in FUSED_FAMILIES for cn in grid[fam] if cn in conds]
    table = {fe: pooled(rows[fe], fused) for fe in front_ends} if fused else {}
    result = {"env_id": entry.id, "conditions": conds, "front_ends": list(front_ends), "skipped": skipped,
              "regions": list(REGIONS), "by_condition": rows, "pooled_joint_complementary": table, "deltas": deltas,
              "command": command_line(), "environment": environment()}
    write_json_atomic(out / "regions.json", result)
    text = render(result)
    (out / "regions.md").write_text(text)
    if table:
        _figure(out / "regions.png", table, example, list(table))
    print(text, end="")
    print(f"wrote {out}/regions.json, regions.md" + (", regions.png" if table else ""))
    return 0
