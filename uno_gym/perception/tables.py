"""The perception study's tables: the paper's Table I (ablation of deviation-ratio metrics), Table II (comparison of
fusion methods), Table III (sensitivity), UNO++ against the best learned fusion, per-class IoU and cost, as rows, as
Markdown with their 95 % intervals (``tables.md``) and CSV, and the generated README block.

``evaluate.py`` runs the networks and hands its results here; ``uno-gym perception report`` rebuilds the tables from a
committed ``results.json``. The names are importable from ``uno_gym.perception.evaluate`` too.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.provenance import write_json_atomic

__all__ = ["ABLATION", "COMPARISON", "LEARNED_FUSIONS", "SENSITIVITY_METRICS", "best_learned", "methods",
           "readme_methods", "readme_section", "scenes_text", "sensitivity_cells", "table_intervals", "table_rows",
           "write_readme", "write_tables"]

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


def methods(results: dict) -> list[str]:
    """Table II rows present in ``results``: the built-ins in table order, then any plugin it holds, then the
    privileged references (marked, never the best model)."""
    first = results["miou"][results["conditions"][0]]
    composed, privileged = catalog.composed_front_ends(), catalog.privileged_front_ends()
    return [*[n for n in composed if n in first],
            *[n for n in first if n not in composed and n not in privileged and ":" not in n],
            *[n for n in privileged if n in first]]


def label(name: str) -> str:
    """A method's name as the tables print it: privileged references say so."""
    return f"{name} (privileged)" if name in catalog.privileged_front_ends() else name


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
    ranked = [n for n in comparison if n not in catalog.privileged_front_ends()]
    best_model = {c: max(ranked, key=lambda n, c=c: results["miou"][c][n]) for c in conds}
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
        for n in (n for n in comparison if n in results["cost"]):  # the privileged switch is not timed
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
        md.append("| " + " | ".join(label(str(h)) for h in rows[0]) + " |")
        md.append("|" + "---|" * len(rows[0]))
        for i, r in enumerate(rows[1:], start=1):
            md.append("| " + " | ".join((f"{v:.2f}" + _ci_text(cis[i][j] if cis else None)) if isinstance(v, float)
                                        else label(str(v)) if j == 0 else str(v) for j, v in enumerate(r)) + " |")
    (out / "tables.md").write_text("\n".join(md) + "\n")


def readme_methods(results: dict) -> list[str]:
    """Rows of the README's perception table: the catalogue's summary front-ends, then plugins (all of Table II
    is in tables.md)."""
    return [n for n in methods(results) if n not in catalog.front_ends() or catalog.front_end(n).summary]


def readme_section(results: dict, results_dir: str | Path, readme: str | Path) -> str:
    """The generated README block of one environment's perception study, from its ``results.json``."""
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
