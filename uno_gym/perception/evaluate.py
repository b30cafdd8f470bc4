"""Evaluate the trained perception on the test split under every condition of the paper grid.

Writes the paper's three tables on this project's data (Markdown, CSV, JSON): the ablation of
deviation-ratio metrics, the comparison of fusion methods, and the sensitivity (mean deviation ratio
per metric, modality and condition), plus figures: mIoU bars per condition and method, a qualitative
grid (degraded RGB, ground truth, SSMA, UNO++) and TempNet temperature maps under fog.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor
from uno_gym.provenance import environment, write_json_atomic
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion

from . import bootstrap as boot
from .dataset import load_split, read_meta, scene_ids
from .frames import condition_frames, condition_indices
from .loader import EXPERT_INPUTS, compose, load_loop_calibration
from .loader import available as _available
from .metrics import iou_per_class, mean_iou
from .weights import load_models, shipped_dir

ABLATION: dict[str, tuple[str, ...]] = {
    "Ave.Temp": ("temperature",),
    "Ave.En": ("entropy",),
    "Ave.PreEn": ("predictive_entropy",),
    "Ave.MI": ("mutual_information",),
    "min(Temp,En)": ("temperature", "entropy"),
    "min(Temp,PreEn,MI)": ("temperature", "predictive_entropy", "mutual_information"),
}
"""Table I rows: Noisy-Or (no leak) with δ from these metric subsets."""
COMPARISON: tuple[str, ...] = catalog.composed_front_ends()
"""Table II rows of the built-in front-ends (registered plugins are evaluated and tabled after them)."""
SENSITIVITY_METRICS = ("temperature", "entropy", "predictive_entropy", "mutual_information")
"""Table III rows."""
LEARNED_FUSIONS: tuple[str, ...] = catalog.learned_fusions()
"""The learned RGB-D fusions; UNO++ is reported against the best of them, never a chosen one."""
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
              ) -> tuple[dict[str, torch.Tensor], dict]:
        """Predicted class maps for every method and δ per (metric, modality); ``raw`` (uint8 RGB, metric depth)
        feeds the registered plugins."""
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
        for name, module in self.ablation.items():
            p, _ = module.fuse_logits(logits, values, None, probs)
            preds[f"ablation:{name}"] = p.argmax(1)
        ratios = {(m, e): self.stats.ratio(e, m, values[e][m]) for m in SENSITIVITY_METRICS for e in EXPERT_INPUTS}
        return preds, ratios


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
        rgb_np, depth_np, seg_np = condition_frames(test, cond, meta.max_depth, seed, max_frames)
        units = frame_units[condition_indices(test, cond, max_frames)]
        unit_frames = boot.unit_sums(np.ones(len(units)), units, num_units)
        confs: dict[str, np.ndarray] = {}
        ratio_sum: dict = {}
        for i in range(0, len(seg_np), batch_size):
            r = rgb_to_tensor(rgb_np[i : i + batch_size])
            d = depth_to_tensor(depth_np[i : i + batch_size], meta.max_depth)
            s = torch.from_numpy(seg_np[i : i + batch_size])
            u = units[i : i + batch_size]
            preds, ratios = ev.batch(r, d, raw=(rgb_np[i : i + batch_size], depth_np[i : i + batch_size]))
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
    comparison = [n for n in names if ":" not in n]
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


def methods(results: dict) -> list[str]:
    """Table II rows present in ``results``: the built-ins in table order, then any plugin it holds."""
    first = results["miou"][results["conditions"][0]]
    composed = catalog.composed_front_ends()
    return [*[n for n in composed if n in first], *[n for n in first if n not in composed and ":" not in n]]


def best_learned(results: dict, conds: list[str]) -> str:
    """The learned fusion with the higher mean mIoU over ``conds`` (the baseline UNO++ is compared with)."""
    return max(LEARNED_FUSIONS, key=lambda n: _avg([results["miou"][c][n] for c in conds]))


def _avg(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def table_rows(results: dict) -> dict[str, list[list]]:
    """The three tables as rows (header first): ablation, comparison, sensitivity."""
    conds = results["conditions"]
    ood = [c for c in conds if not cond_lib.resolve(c).in_distribution]
    header = ["method", *conds, "average", "ood_average"]
    tables = {}
    comparison = methods(results)
    for table, names in (("ablation", [f"ablation:{n}" for n in ABLATION]), ("comparison", comparison)):
        rows = [header]
        for n in names:
            vals = [results["miou"][c][n] for c in conds]
            rows.append([n.removeprefix("ablation:"), *vals, _avg(vals), _avg([results["miou"][c][n] for c in ood])])
        tables[table] = rows
    ind = [c for c in conds if cond_lib.resolve(c).in_distribution]
    rows = [["scope", *conds, "ood_average"]]
    best_ood = best_learned(results, ood)
    rows.append(["best learned fusion", *[max(LEARNED_FUSIONS, key=lambda n, c=c: results["miou"][c][n]) for c in conds],
                 best_ood])
    rows.append(["best learned mIoU", *[max(results["miou"][c][n] for n in LEARNED_FUSIONS) for c in conds],
                 _avg([results["miou"][c][best_ood] for c in ood])])
    h = catalog.HEADLINE
    rows.append([f"{h} mIoU", *[results["miou"][c][h] for c in conds],
                 _avg([results["miou"][c][h] for c in ood])])
    rows.append([f"{h} / best learned", *[results["miou"][c][h] / max(results["miou"][c][n] for n in LEARNED_FUSIONS)
                                          for c in conds],
                 _avg([results["miou"][c][h] for c in ood]) / _avg([results["miou"][c][best_ood] for c in ood])])
    best_model = {c: max(comparison, key=lambda n, c=c: results["miou"][c][n]) for c in conds}
    rows.append(["best model", *[best_model[c] for c in conds], ""])
    rows.append([f"{h} - best model (points)", *[results["miou"][c][h] - results["miou"][c][best_model[c]]
                                                  for c in conds], ""])
    tables["versus_best"] = rows
    if "class_iou" in results:
        for key, scope in (("class_iou_ind", ind), ("class_iou_ood", ood)):
            rows = [["class", *comparison]]
            for k, cls in enumerate(results["class_names"]):
                rows.append([cls, *[_avg([results["class_iou"][c][n][k] for c in scope
                                         if results["class_iou"][c][n][k] is not None]) for n in comparison]])
            tables[key] = rows
    if "cost" in results:
        rows = [["method", "parameters", "ms_per_frame", "in_dist_miou", "ood_miou"]]
        for n in comparison:
            rows.append([n, results["cost"][n]["params"], results["cost"][n]["ms_per_frame"],
                         _avg([results["miou"][c][n] for c in ind]), _avg([results["miou"][c][n] for c in ood])])
        tables["cost"] = rows
    rows = [["metric", *conds]]
    for m in SENSITIVITY_METRICS:
        rows.append([m, *[sensitivity_cells(results, c, m) for c in conds]])
    tables["sensitivity"] = rows
    return tables


def _ci_text(ci, digits: int = 2) -> str:
    return "" if ci is None else f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def scenes_text(scenes: dict) -> str:
    """Scenes per split in words (``val_fitted``: the earlier validation split the weights were fitted on)."""
    parts = [f"{k} {'unknown' if v is None else v}" for k, v in scenes.items() if k != "val_fitted"]
    if "val_fitted" in scenes:
        parts.append(f"the weights were selected and calibrated on an earlier val split of {scenes['val_fitted']}")
    return ", ".join(parts)


def table_intervals(results: dict, name: str, rows: list[list]) -> list[list] | None:
    """The 95 % intervals of ``rows`` of table ``name`` (same shape, None where a cell has none), from the
    results' scene bootstrap; None for results without one (evaluations before it was added)."""
    if "intervals" not in results:
        return None
    conds, iv = results["conditions"], results["intervals"]
    out: list[list] = [[None] * len(rows[0])]
    for r in rows[1:]:
        cis: list = [None] * len(r)
        if name in ("ablation", "comparison"):
            key = f"ablation:{r[0]}" if name == "ablation" else r[0]
            cis = [None, *[results["miou_ci95"][c].get(key) for c in conds], iv["average"].get(key),
                   iv["ood_average"].get(key)]
        elif name == "versus_best" and r[0].endswith("/ best learned") and "headline_ratio" in iv:
            cis = [None, *[iv["headline_ratio"][c] for c in conds], iv["headline_ratio"]["ood_average"]]
        elif name == "versus_best" and r[0].endswith("- best model (points)") and "headline_gap" in iv:
            cis = [None, *[iv["headline_gap"][c] for c in conds], None]
        elif name in ("class_iou_ind", "class_iou_ood"):
            k = results["class_names"].index(r[0])
            cis = [None, *[iv[name].get(m, [None] * (k + 1))[k] for m in rows[0][1:]]]
        elif name == "cost":
            cis = [None, None, None, iv["in_dist_average"].get(r[0]), iv["ood_average"].get(r[0])]
        out.append(cis)
    return out


def sensitivity_cells(results: dict, cond: str, metric: str) -> str:
    """One Table III cell: mean RGB / depth deviation ratio, each with its interval when the results have one."""
    ci = results.get("sensitivity_ci95", {}).get(cond, {})
    return " / ".join(f"{results['sensitivity'][cond][f'{metric}/{e}']:.2f}{_ci_text(ci.get(f'{metric}/{e}'))}"
                      for e in ("rgb", "depth"))


def write_tables(results: dict, out: Path) -> None:
    """results.json, <table>.csv and tables.md (every table in Markdown, each figure with its 95 % interval)."""
    write_json_atomic(out / "results.json", results)
    md = [f"# Perception on {results['env_id']} test split (mIoU %, RGB/depth deviation ratios)\n"]
    titles = {"ablation": "Table I - ablation: Noisy-Or with deviation ratios from each metric",
              "comparison": "Table II - comparison of fusion methods",
              "sensitivity": "Table III - sensitivity: mean deviation ratio (RGB/depth)",
              "versus_best": "UNO++ against the best learned fusion (max of FuseNet, SSMA) and the best model",
              "class_iou_ind": "Per-class IoU (%), mean over the in-distribution conditions (fog 0, fog 50)",
              "class_iou_ood": "Per-class IoU (%), mean over the out-of-distribution conditions",
              "cost": "Cost: parameters and forward time per frame (batch 1, one thread) beside mIoU"}
    if "bootstrap" in results:
        b, sc = results["bootstrap"], results.get("scenes", {})
        md.append(f"Brackets: 95 % percentile intervals of a {b['unit']}-level bootstrap ({b['draws']} draws over the "
                  f"{b['units']} test {b['unit']}s, one set of draws for every method and condition, so ratios and "
                  f"gaps stay paired). Scenes per split: {scenes_text(sc)}.\n")
    for name, rows in table_rows(results).items():
        with open(out / f"{name}.csv", "w", newline="") as f:
            csv.writer(f).writerows(rows)
        cis = table_intervals(results, name, rows)
        md.append(f"\n## {titles[name]}\n")
        md.append("| " + " | ".join(str(h) for h in rows[0]) + " |")
        md.append("|" + "---|" * len(rows[0]))
        for i, r in enumerate(rows[1:], start=1):
            md.append("| " + " | ".join((f"{v:.2f}" + _ci_text(cis[i][j] if cis else None)) if isinstance(v, float)
                                        else str(v) for j, v in enumerate(r)) + " |")
    (out / "tables.md").write_text("\n".join(md) + "\n")


def readme_methods(results: dict) -> list[str]:
    """Rows of the README's perception table: the catalogue's summary front-ends, then plugins (all of Table II
    is in tables.md)."""
    return [n for n in methods(results) if n not in catalog.front_ends() or catalog.front_end(n).summary]


def readme_section(results: dict, results_dir: str | Path, readme: str | Path) -> str:
    """The generated README block of one environment's perception study, from its ``results.json``."""
    import os

    rel = Path(os.path.relpath(Path(results_dir).resolve(), Path(readme).resolve().parent)).as_posix()
    conds = results["conditions"]
    ind = [c for c in conds if cond_lib.resolve(c).in_distribution]
    tables = table_rows(results)
    comparison = {r[0]: r[1:] for r in tables["comparison"][1:]}
    cols = len(conds) + 1  # conditions and the OOD average
    shown = readme_methods(results)
    vals = {m: [*comparison[m][: len(conds)], comparison[m][-1]] for m in shown}
    best = [max(vals[m][i] for m in shown) for i in range(cols)]
    lines = [f"<!-- generated by `uno-gym perception report {rel} --readme {Path(readme).name}`; do not edit by hand -->",
             f"**{results['env_id']}**, test split, mIoU % ([all tables]({rel}/tables.md)):", "",
             "| method | " + " | ".join(conds) + " | OOD avg |", "|---|" + "---|" * cols]
    iv = results.get("intervals")
    for m in shown:
        cells = [f"**{v:.1f}**" if v == best[i] else f"{v:.1f}" for i, v in enumerate(vals[m])]
        if iv:
            cells[-1] += _ci_text(iv["ood_average"].get(m), 1)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    vs = {r[0]: r[1:] for r in tables["versus_best"][1:]}
    best_ood = vs["best learned fusion"][-1]
    gap, ratio = vs[f"{catalog.HEADLINE} - best model (points)"], vs[f"{catalog.HEADLINE} / best learned"][-1]
    gap_ci = (iv or {}).get("headline_gap", {})
    ratio_ci = _ci_text((iv or {}).get("headline_ratio", {}).get("ood_average"))
    gaps = ", ".join(f"{c} {gap[conds.index(c)]:+.1f}{_ci_text(gap_ci.get(c), 1)} vs {vs['best model'][conds.index(c)]}"
                     for c in ind)
    lines += ["", f"UNO++ / best learned fusion ({best_ood}) on the OOD mean: **{ratio:.2f}x**{ratio_ci}; "
                  f"in distribution, UNO++ minus the best model: {gaps} (points)."]
    if "bootstrap" in results:
        b, sc = results["bootstrap"], results.get("scenes", {})
        lines += ["", f"Brackets: 95 % {b['unit']}-bootstrap intervals ({b['draws']} paired draws over the "
                      f"{b['units']} test {b['unit']}s); scenes: {scenes_text(sc)}; every cell's interval is in "
                      f"[tables.md]({rel}/tables.md)."]
    if "cost" in tables:
        lines += ["", "| method | parameters | ms / frame (batch 1, 1 thread) | in-dist mIoU | OOD mIoU |",
                  "|---|---|---|---|---|"]
        lines += [f"| {r[0]} | {r[1] / 1000:.1f} k | {r[2]:.2f} | {r[3]:.1f} | {r[4]:.1f} |" for r in tables["cost"][1:]]
    return "\n".join(lines) + "\n"


def write_readme(results_dir: str | Path, readme: str | Path) -> None:
    """Rewrite README's ``perception:<Env>`` block from ``results_dir/results.json``."""
    from uno_gym.readme import replace_block

    path = Path(results_dir) / "results.json"
    if not path.is_file():
        raise ValueError(f"no results.json in {results_dir}; give the directory `uno-gym perception eval --out` wrote")
    results = json.loads(path.read_text())
    if "miou" not in results:
        raise ValueError(f"{path} is not a perception study's results (no 'miou')")
    env = catalog.env_entry(results["env_id"]).id.split("/")[-1]
    replace_block(readme, f"perception:{env}", readme_section(results, results_dir, readme))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("env_id", help="environment id (selects the shipped weights unless --weights is given)")
    p.add_argument("--data", required=True, help="dataset directory with a test/ split")
    p.add_argument("--weights", default=None, help="weights directory (default: the shipped ones)")
    p.add_argument("--out", default="results/perception", help="output directory")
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
