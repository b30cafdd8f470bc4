"""Evaluate the trained perception on the test split under every condition of the paper grid.

Writes (through ``tables``) the paper's three tables on this project's data (Markdown, CSV, JSON): the ablation of
deviation-ratio metrics, the comparison of fusion methods, and the sensitivity (mean deviation ratio
per metric, modality and condition), plus figures: mIoU bars per condition and method, a qualitative
grid (degraded RGB, ground truth, SSMA, UNO++) and TempNet temperature maps under fog.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.options import add_env, add_out, add_weights
from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor
from uno_gym.provenance import environment
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion

from . import bootstrap as boot
from .dataset import load_split, read_meta, scene_ids
from .frames import condition_frames_and_masks, condition_indices
from .loader import EXPERT_INPUTS, compose, load_loop_calibration
from .loader import available as _available
from .metrics import iou_per_class, mean_iou
from .tables import (
    ABLATION,
    COMPARISON,
    LEARNED_FUSIONS,
    SENSITIVITY_METRICS,
    best_learned,
    methods,
    readme_methods,
    readme_section,
    scenes_text,
    sensitivity_cells,
    table_intervals,
    table_rows,
    write_readme,
    write_tables,
)
from .weights import load_models, shipped_dir

__all__ = ["ABLATION", "COMPARISON", "COST_FRAMES", "LEARNED_FUSIONS", "SENSITIVITY_METRICS", "available", "best_learned",
           "bootstrap_intervals", "evaluate_perception", "front_end_costs", "methods", "readme_methods",
           "readme_section", "run", "scenes_text", "sensitivity_cells", "split_scenes", "table_intervals", "table_rows",
           "write_readme", "write_tables"]

COST_FRAMES = 30
"""Frames timed per front-end (batch 1, one thread) for the per-frame cost column."""


def available(spec, loop) -> bool:
    """Whether a front-end (a catalogue entry or its name) can be built from these weights: everything it reads from
    the loop calibration (the statistics, its link's k, the link's statistics) is there (``loader.available``)."""
    return _available(spec, loop)


class _Evaluator:
    """Runs every network once per batch and derives all methods from the cached outputs."""

    def __init__(self, models, stats: CalibrationStats, temperatures: dict, num_classes: int, mc_samples: int = 8,
                 plugins: dict | None = None, loop=None):
        self.models, self.stats, self.num_classes = models, stats, num_classes
        self.plugins = dict(plugins or {})
        """Registered front-ends (name -> object with ``predict(rgb uint8, depth metres)``), run on the raw frames."""
        self.collector = UNOFusion({k: models[k] for k in EXPERT_INPUTS}, EXPERT_INPUTS,
                                   tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]},
                                   metrics=(), mc_samples=mc_samples).eval()
        self.comparison = {n: compose(n, models, stats, temperatures, loop=loop) for n in catalog.composed_front_ends()
                           if available(n, loop)}  # what the weights' loop calibration provides for
        self.ablation = {n: compose("uno", models, stats, temperatures, metrics=m) for n, m in ABLATION.items()}

    @torch.no_grad()
    def batch(self, rgb: torch.Tensor, depth: torch.Tensor, raw: tuple[np.ndarray, np.ndarray] | None = None,
              degraded: dict[str, np.ndarray] | None = None) -> tuple[dict[str, torch.Tensor], dict]:
        """Predicted class maps for every method and δ per (metric, modality); ``raw`` (uint8 RGB, metric depth)
        feeds the registered plugins; ``degraded`` (per modality, bool (B, H, W): the pixels the condition degrades)
        adds the privileged switch."""
        logits, values, probs = self.collector.collect(rgb, depth, metrics=SENSITIVITY_METRICS)
        leak = self.models["ssma"](rgb, depth)
        preds = {}
        for name, module in self.comparison.items():
            spec = catalog.front_end(name)
            if spec.network:
                preds[name] = (leak if spec.network == "ssma" else
                               self.models["fusenet"](rgb, depth) if spec.network == "fusenet" else
                               logits[spec.network]).argmax(1)
            else:
                p, _ = module.fuse_logits(logits, values, leak if spec.leak else None, probs)
                preds[name] = p.argmax(1)
        for name, fe in self.plugins.items():
            if raw is None:
                raise ValueError(f"plugin front-end {name!r} needs the raw frames (batch(..., raw=(rgb, depth)))")
            preds[name] = torch.from_numpy(np.asarray(fe.predict(*raw)[0]).argmax(1))
        if degraded is not None:
            preds[PRIVILEGED_SWITCH] = privileged_switch(preds, degraded)
        for name, module in self.ablation.items():
            p, _ = module.fuse_logits(logits, values, None, probs)
            preds[f"ablation:{name}"] = p.argmax(1)
        ratios = {(m, e): self.stats.ratio(e, m, values[e][m]) for m in SENSITIVITY_METRICS for e in EXPERT_INPUTS}
        return preds, ratios


PRIVILEGED_SWITCH = "privileged-switch"
"""The reference told which sensor each condition degrades (``uno_gym.perception.reference``): tabled, marked
privileged, never the best model."""


def privileged_switch(preds: dict[str, torch.Tensor], degraded: dict[str, np.ndarray]) -> torch.Tensor:
    """The privileged switch's class map from the experts' and Noisy-Or's (δ = 1): the healthy expert where exactly
    one sensor is degraded, Noisy-Or elsewhere, as ``PrivilegedSwitch.predict`` (argmax commutes with the choice)."""
    rgb_bad, depth_bad = (torch.from_numpy(np.asarray(degraded[m], np.bool_)) for m in ("rgb", "depth"))
    return torch.where(depth_bad & ~rgb_bad, preds["rgb"],
                       torch.where(rgb_bad & ~depth_bad, preds["depth"], preds["noisyor"]))


def evaluate_perception(weights: str | Path, data_dir: str | Path, out_dir: str | Path,
                        condition_names: tuple[str, ...] | None = None, seed: int = 0, batch_size: int = 50,
                        max_frames: int | None = None, progress: bool = True, figures: bool = True,
                        threads: int = 1) -> dict:
    """Evaluate every method under every condition; write tables and figures to ``out_dir``; return results."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)  # MC-dropout masks
    conds = [cond_lib.resolve(n) for n in (condition_names or cond_lib.names())]
    models, manifest = load_models(weights)
    num_classes = len(manifest["class_names"])
    stats = CalibrationStats.load(Path(weights) / "calibration.json", experts=list(EXPERT_INPUTS),
                                  num_classes=num_classes)
    test, meta = load_split(data_dir, "test")
    if tuple(manifest["class_names"]) != tuple(meta.class_names):
        raise ValueError(f"the weights ({manifest['env_id']}) and the test data ({meta.env_id}) have different classes")
    from .loader import load_front_end

    plugins = {n: load_front_end(n, env=meta.env_id) for n in catalog.front_ends("plugin")}
    loop = load_loop_calibration(Path(weights), num_classes, required=False)
    ev = _Evaluator(models, stats, manifest["temperatures"], num_classes, plugins=plugins, loop=loop)
    results: dict = {"miou": {}, "class_iou": {}, "sensitivity": {}, "conditions": [c.name for c in conds],
                     "env_id": meta.env_id, "class_names": list(meta.class_names)}
    frame_units, num_units, unit_name = boot.scene_units(test["scene"], test["state_id"])
    unit_confs: dict[str, dict[str, np.ndarray]] = {}
    unit_ratios: dict[str, dict[tuple[str, str], np.ndarray]] = {}
    unit_frames = None
    for cond in tqdm(conds, desc="perception-eval", unit="condition", disable=not progress):
        rgb_np, depth_np, seg_np, masks = condition_frames_and_masks(test, cond, meta.max_depth, seed, max_frames)
        units = frame_units[condition_indices(test, cond, max_frames)]
        unit_frames = boot.unit_sums(np.ones(len(units)), units, num_units)
        confs: dict[str, np.ndarray] = {}
        ratio_sum: dict = {}
        for i in range(0, len(seg_np), batch_size):
            r = rgb_to_tensor(rgb_np[i : i + batch_size])
            d = depth_to_tensor(depth_np[i : i + batch_size], meta.max_depth)
            s = torch.from_numpy(seg_np[i : i + batch_size])
            u = units[i : i + batch_size]
            preds, ratios = ev.batch(r, d, raw=(rgb_np[i : i + batch_size], depth_np[i : i + batch_size]),
                                     degraded={m: v[i : i + batch_size] for m, v in masks.items()})
            for name, p in preds.items():
                confs[name] = confs.get(name, 0) + boot.unit_confusion(p, s, u, num_units, num_classes)
            for key, v in ratios.items():
                ratio_sum[key] = ratio_sum.get(key, 0.0) + boot.unit_sums(v.double().numpy(), u, num_units)
        unit_confs[cond.name], unit_ratios[cond.name] = confs, ratio_sum
        results["miou"][cond.name] = {name: mean_iou(c.sum(0)) for name, c in confs.items()}
        results["class_iou"][cond.name] = {name: [None if np.isnan(v) else float(v) * 100.0
                                                  for v in iou_per_class(c.sum(0))]
                                           for name, c in confs.items() if not name.startswith("ablation:")}
        results["sensitivity"][cond.name] = {f"{m}/{e}": float(ratio_sum[(m, e)].sum()) / len(seg_np)
                                             for (m, e) in ratio_sum}
    results["scenes"] = split_scenes(data_dir, test, manifest)
    results["weights"] = {"training_seed": manifest.get("seed"), "command": manifest.get("command")}
    results["bootstrap"] = {"unit": unit_name, "units": num_units, "draws": boot.DRAWS, "seed": seed,
                            "level": boot.LEVEL}
    results.update(bootstrap_intervals(results, unit_confs, unit_ratios, unit_frames,
                                       boot.resample_weights(num_units, boot.DRAWS, seed)))
    results["cost"] = front_end_costs(ev, test, meta.max_depth)
    results["environment"] = environment("eager", threads=torch.get_num_threads())
    if plugins:
        results["plugins"] = list(plugins)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_tables(results, out)
    if figures:
        from .figures import bar_chart, qualitative_grid, temperature_maps

        bar_chart(results, out / "miou_bars.png")
        qualitative_grid(ev, test, meta, out / "qualitative.png", seed=seed)
        temperature_maps(models, test, meta, out / "temperature_maps.png")
    return results


def split_scenes(data_dir: str | Path, test: dict[str, np.ndarray], manifest: dict) -> dict[str, int | None]:
    """Distinct scenes per split: test and val counted from their frames, train (and ``val_fitted``, the split
    the weights were selected and calibrated on, when it differs) from the weights' manifest; None where a split
    predates scene ids or is not on disk."""
    from .dataset import LEGACY_SCENE

    def count(frames: dict) -> int | None:
        ids = np.unique(frames["scene"])
        return None if LEGACY_SCENE in ids else int(len(ids))

    out: dict[str, int | None] = {"train": None, "val": None, "test": count(test)}
    data = manifest.get("data")
    if isinstance(data, dict):
        out["train"] = data.get("train_scenes")
        if "val_scenes" in data:  # the validation split the weights were selected and calibrated on
            out["val_fitted"] = data["val_scenes"]
    try:
        read_meta(data_dir, "val")
    except ValueError:
        return out
    out["val"] = count({"scene": scene_ids(data_dir, "val")})
    return out


def bootstrap_intervals(results: dict, unit_confs: dict, unit_ratios: dict, unit_frames: np.ndarray,
                        weights: np.ndarray) -> dict:
    """95 % scene-bootstrap intervals of every figure the tables show, all from one set of resample ``weights``
    (paired across methods and conditions): ``miou_ci95`` and ``class_iou_ci95`` shaped like ``miou`` and
    ``class_iou``, ``sensitivity_ci95`` like ``sensitivity``, and ``intervals`` for the averages, UNO++'s ratio
    to the best learned fusion (the max over them within each draw) and its gap to the best model."""
    conds = results["conditions"]
    ood = [c for c in conds if not cond_lib.resolve(c).in_distribution]
    ind = [c for c in conds if cond_lib.resolve(c).in_distribution]
    samples = {c: {n: boot.miou_samples(boot.resampled_confusions(conf, weights)) for n, conf in unit_confs[c].items()}
               for c in conds}
    out: dict = {"miou_ci95": {c: {n: boot.interval(v) for n, v in samples[c].items()} for c in conds}}
    class_samples = {c: {n: 100.0 * boot.iou_samples(boot.resampled_confusions(conf, weights))
                         for n, conf in unit_confs[c].items() if not n.startswith("ablation:")} for c in conds}
    out["class_iou_ci95"] = {c: {n: [boot.interval(col) for col in v.T] for n, v in class_samples[c].items()}
                             for c in conds}
    out["sensitivity_ci95"] = {c: {f"{m}/{e}": boot.interval(boot.ratio_of_sums(v, unit_frames, weights))
                                   for (m, e), v in unit_ratios[c].items()} for c in conds}
    names = list(samples[conds[0]])

    def mean_over(scope: list[str], name: str) -> np.ndarray:
        return np.mean([samples[c][name] for c in scope], axis=0) if scope else np.full(len(weights), np.nan)

    intervals: dict = {scope: {n: boot.interval(mean_over(cs, n)) for n in names}
                       for scope, cs in (("average", conds), ("ood_average", ood), ("in_dist_average", ind))}
    for scope, cs in (("class_iou_ind", ind), ("class_iou_ood", ood)):
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a class absent from every condition of a draw
            intervals[scope] = {n: [boot.interval(col) for col in
                                    np.nanmean([class_samples[c][n] for c in cs], axis=0).T] for n in class_samples[cs[0]]
                                } if cs else {}
    h = catalog.HEADLINE
    learned = [n for n in LEARNED_FUSIONS if n in samples[conds[0]]]
    comparison = [n for n in names if ":" not in n and n not in catalog.privileged_front_ends()]
    if h in samples[conds[0]] and learned:
        best_learned_per_cond = {c: np.max([samples[c][n] for n in learned], axis=0) for c in conds}
        best_model_per_cond = {c: np.max([samples[c][n] for n in comparison], axis=0) for c in conds}
        ratio = {c: boot.interval(samples[c][h] / best_learned_per_cond[c]) for c in conds}
        ratio["ood_average"] = boot.interval(mean_over(ood, h) / np.max([mean_over(ood, n) for n in learned], axis=0))
        intervals["headline_ratio"] = ratio
        intervals["headline_gap"] = {c: boot.interval(samples[c][h] - best_model_per_cond[c]) for c in conds}
    out["intervals"] = intervals
    return out


@torch.no_grad()
def front_end_costs(ev: _Evaluator, test: dict[str, np.ndarray], max_depth: float,
                    frames: int = COST_FRAMES) -> dict[str, dict[str, float]]:
    """Per front-end: parameters of the networks it runs and its forward time per frame (ms, batch 1, the
    current torch thread count), every front-end timed on the same fog-0 frames, interleaved."""
    from uno_gym.models.blocks import count_parameters

    sel = np.flatnonzero(test["fog"] == 0.0)[:frames]
    rgb, depth = rgb_to_tensor(test["rgb"][sel]), depth_to_tensor(test["depth"][sel], max_depth)
    seconds = dict.fromkeys([*ev.comparison, *ev.plugins], 0.0)
    for i in range(len(sel)):
        for name, module in ev.comparison.items():  # interleaved: machine noise hits every front-end alike
            t0 = time.perf_counter()
            module(rgb[i : i + 1], depth[i : i + 1])
            seconds[name] += time.perf_counter() - t0
        for name, fe in ev.plugins.items():
            t0 = time.perf_counter()
            fe.predict(test["rgb"][sel[i] : sel[i] + 1], test["depth"][sel[i] : sel[i] + 1])
            seconds[name] += time.perf_counter() - t0
    out = {name: {"params": count_parameters(module), "ms_per_frame": 1000.0 * seconds[name] / max(len(sel), 1)}
           for name, module in ev.comparison.items()}
    for name, fe in ev.plugins.items():
        module = getattr(fe, "module", None)
        out[name] = {"params": count_parameters(module) if isinstance(module, torch.nn.Module) else 0,
                     "ms_per_frame": 1000.0 * seconds[name] / max(len(sel), 1)}
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_env(p, "environment (selects the shipped weights unless --weights is given): an id or its family")
    p.add_argument("--data", required=True, help="dataset directory with a test/ split")
    add_weights(p)
    add_out(p, "output directory", default="results/perception")
    p.add_argument("--conditions", default=None, help="comma-separated condition names (default: the paper grid)")
    p.add_argument("--seed", type=int, default=0, help="seed of the corruptions")
    p.add_argument("--max-frames", type=int, default=None, help="cap on frames per condition")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--readme", default=None, help="also rewrite this README's generated perception block")


def run(args: argparse.Namespace) -> int:
    names = tuple(s.strip() for s in args.conditions.split(",")) if args.conditions else None
    if names:
        for n in names:
            cond_lib.resolve(n)  # fail fast on unknown names
    weights = args.weights or shipped_dir(args.env_id)
    results = evaluate_perception(weights, args.data, args.out, names, args.seed, max_frames=args.max_frames,
                                  threads=args.threads)
    print((Path(args.out) / "tables.md").read_text())
    if args.readme:
        write_readme(args.out, args.readme)
    return 0 if results else 1
