"""The determinism page from its committed measurements: per env the agreement of every front-end across
arithmetic paths before and after the continuous pooling switches, the mIoU they cost, and the first layer
where the paths part (``backend_agreement.py``, ``switches_miou.py``, ``pooling_ties.py`` wrote the JSON).
Every figure in the prose comes from the JSON files or from the targets in ``uno_gym.perception.agreement``:

    python benchmarks/determinism_report.py docs/results/determinism
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uno_gym.perception.agreement import AGREEMENT_TARGET, MAX_DP_TARGET

ENVS = ("Drive-v0", "Navigate-v0")
LATER_JOBS = ("rest", "references")
"""Suffixes of agreement files from later jobs merged into an env's table (``references``: protocol v1's reference
front-ends, added after the first runs)."""
SAME_RUN_KEYS = ("paths", "frames", "fogs", "seed", "tie_tolerance", "tie_band")
"""What a later job must share with ``<env>.json`` to join its table."""
LAYER_DEFINITIONS = {"batch": 64, "flip_threshold": 0.5, "divergence_threshold": 1e-3}
"""``pooling_ties.layer_divergence``'s definitions (batch compared with batch 1, a flip, a divergent layer), used
where ``<env>-layers.json`` does not record them."""


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _num(x: float) -> str:
    """A figure in two significant digits; a power of ten as ``1e-3``."""
    mantissa, exponent = f"{x:.1e}".split("e")
    if mantissa == "1.0" and abs(int(exponent)) >= 3:
        return f"1e{int(exponent)}"
    text = f"{x:.2g}"
    return f"{text.split('e')[0]}e{int(text.split('e')[1])}" if "e" in text else text


def _ppm(agree: float) -> float:
    """Pixels per million whose class moves, from an agreement share."""
    return (1.0 - agree) * 1e6


def _target_text() -> str:
    return f">= {100 * AGREEMENT_TARGET:g} % of pixels and max |Δp| <= {_num(MAX_DP_TARGET)}"


def _jobs(data: dict) -> list[tuple[list[str], dict | None]]:
    """(front-ends, environment) per job that wrote an agreement file: its ``jobs`` list where several jobs were
    merged into it (each with its own ``environment`` or the file's), else one job for all its results."""
    jobs = data.get("jobs") or [{"front_ends": list(data["results"])}]
    return [(list(j["front_ends"]), j.get("environment", data.get("environment"))) for j in jobs]


def _env_text(env: dict | None) -> str:
    """Versions and CPU of a recorded ``provenance.environment()`` in one line."""
    if not env:
        return "an unrecorded environment"
    versions = ", ".join(f"{k} {v}" for k, v in (env.get("versions") or {}).items())
    cpu = env.get("cpu") or {}
    onednn = {True: "on", False: "off"}.get(cpu.get("onednn"), "unknown")
    return (f"{versions} on {cpu.get('model')} ({cpu.get('machine')}, torch kernels {cpu.get('torch_capability')}, "
            f"oneDNN {onednn})")


def _hardware(env: dict | None) -> tuple:
    """What of an environment decides the floats, without the thread count torch started with."""
    env = env or {}
    return json.dumps(env.get("versions"), sort_keys=True), json.dumps(env.get("cpu"), sort_keys=True)


def load_env(folder: Path, env: str) -> dict | None:
    """An env's files, the later jobs on the same frames and paths merged into ``after``."""
    after = _load(folder / f"{env}.json")
    if after is None:
        return None
    data = {"after": after, "jobs": [(f"{env}.json", names, e) for names, e in _jobs(after)], "later": [],
            "skipped": []}
    for k in ("before", "miou", "layers"):
        data[k] = _load(folder / f"{env}-{k}.json")
    for job in LATER_JOBS:
        name = f"{env}-{job}.json"
        extra = _load(folder / name)
        if extra is None:
            continue
        if any(extra.get(k) != after.get(k) for k in SAME_RUN_KEYS):
            data["skipped"].append(name)
            continue
        data["after"] = {**data["after"], "results": {**data["after"]["results"], **extra["results"]}}
        data["later"].append((name, list(extra["results"])))
        data["jobs"] += [(name, names, e) for names, e in _jobs(extra)]
    return data


def agreement_table(before: dict | None, after: dict) -> list[str]:
    """Front-end x (worst-pair argmax agreement, max |Δp|), before and after."""
    rows = ["| front-end | before: argmax agree | before: max abs dp | after: argmax agree | after: max abs dp "
            "| after: worst pair (argmax) | meets target |", "|---|---|---|---|---|---|---|"]
    for name, s in after["results"].items():
        b = (before or {}).get("results", {}).get(name)
        old = (f"{100 * b['argmax_agree_worst']:.4f} % | {b['max_dp_worst']:.2g}" if b else "- | -")
        pair = " / ".join(s["worst_agree_pair"]) if s["argmax_agree_worst"] < 1 else "every pixel agrees"
        rows.append(f"| {name} | {old} | {100 * s['argmax_agree_worst']:.4f} % | {s['max_dp_worst']:.2g} | "
                    f"{pair} | {'yes' if s['meets_target'] else 'no'} |")
    return rows


def miou_table(miou: dict) -> list[str]:
    """Front-end x (in distribution, OOD mean) mIoU with the plain argmax and with the switches."""
    rows = ["| front-end | in distribution: plain argmax | switches | OOD mean: plain argmax | switches |",
            "|---|---|---|---|---|"]
    for name, r in miou["results"].items():
        a, b = r["plain argmax"], r["switches"]
        rows.append(f"| {name} | {a['in_distribution']:.2f} | {b['in_distribution']:.2f} | {a['ood_mean']:.2f} | "
                    f"{b['ood_mean']:.2f} |")
    return rows


def layers_table(layers: dict) -> list[str]:
    """Network x (first layer where batch 1 and batch 64 part, worst relative difference, flips) per rule."""
    rows = ["| network | first divergent layer (plain argmax) | worst relative diff: plain | switches | "
            "unpooling flips: plain | switches |", "|---|---|---|---|---|---|"]
    for kind, r in layers["networks"].items():
        a, b = r["plain argmax"], r["switches"]
        rows.append(f"| {kind} | {a['first_divergent_layer'] or 'none'} | {max(a['relative_max_diff']):.2g} | "
                    f"{max(b['relative_max_diff']):.2g} | {max(a['index_flip_share'] or [0]):.2g} | "
                    f"{max(b['index_flip_share'] or [0]):.2g} |")
    return rows


def _names(items: list[str]) -> str:
    return ", ".join(items) if items else "none"


def layer_summary(all_layers: dict[str, dict]) -> str:
    """Where the plain argmax parts the paths, over every env's layer diagnosis (empty without one)."""
    if not all_layers:
        return ""
    unpooling, other, first, before_first, diverging, steady = [], [], set(), 0.0, [], []
    for layers in all_layers.values():
        for kind, r in layers["networks"].items():
            a = r["plain argmax"]
            (unpooling if a["index_flip_share"] else other).append(kind)
            cut = a["layers"].index(a["first_divergent_layer"]) if a["first_divergent_layer"] else len(a["layers"])
            before_first = max([before_first, *a["relative_max_diff"][:cut]])
            if a["first_divergent_layer"]:
                first.add(a["first_divergent_layer"])
                diverging.append(kind)
            else:
                steady.append(kind)
    unpooling, other = sorted(set(unpooling), key=unpooling.index), sorted(set(other), key=other.index)
    diverging, steady = sorted(set(diverging), key=diverging.index), sorted(set(steady), key=steady.index)
    envs = ", ".join(all_layers)
    text = (f"In the layer diagnosis ({envs}: batch {_layer_def(all_layers, 'batch')} against batch 1, plain argmax) "
            f"every layer before the first divergent one agrees to {_num(before_first)} (relative) or better; ")
    if set(diverging) == set(unpooling) and not set(steady) & set(unpooling):
        text += (f"the first that does not ({_names(sorted(first))}) is the first convolution after the deepest "
                 f"unpooling, in every network that unpools with indices ({_names(unpooling)}), never in "
                 f"{_names(other)} (no index unpooling).")
    else:
        text += (f"the paths part in {_names(diverging)} (first at {_names(sorted(first))}) and not in "
                 f"{_names(steady)}; networks that unpool with indices: {_names(unpooling)}.")
    return text


def _layer_def(all_layers: dict[str, dict], key: str) -> str:
    values = sorted({layers.get(key, LAYER_DEFINITIONS[key]) for layers in all_layers.values()})
    return " / ".join(_num(v) if isinstance(v, float) else str(v) for v in values)


def _is_switch(name: str) -> bool:
    """Whether front-end ``name`` selects one expert's distribution (a switch) rather than combining them."""
    from uno_gym import catalog
    from uno_gym.fusion import SELECTION_RULES

    try:
        return catalog.front_end(name).fusion in SELECTION_RULES
    except ValueError:
        return False


def agreement_summary(data: dict[str, dict]) -> str:
    """The worst argmax disagreement and |Δp| over every env and front-end, and how many meet the targets."""
    rows = [(env, name, s) for env, d in data.items() for name, s in d["after"]["results"].items()]
    if not rows:
        return ""
    env_a, name_a, s_a = min(rows, key=lambda r: r[2]["argmax_agree_worst"])
    env_p, name_p, s_p = max(rows, key=lambda r: r[2]["max_dp_worst"])
    others = [r[2]["max_dp_worst"] for r in rows if r[1] != name_p]
    text = (f"at most {_ppm(s_a['argmax_agree_worst']):.2f} pixels in a million change class between any two paths "
            f"({name_a} on {env_a}, {' / '.join(s_a['worst_agree_pair']) or 'no pair'}), and probabilities still "
            "move by up to ")
    worst = f"{_num(s_p['max_dp_worst'])} ({env_p}, {' / '.join(s_p['worst_dp_pair'])})"
    if others:
        text += f"{_num(max(others))} in every front-end but {name_p}, whose probabilities move by up to {worst}"
        if _is_switch(name_p):
            text += ": it switches, taking the other expert's distribution where the two nearly tie"
    else:
        text += f"{worst} ({name_p})"
    counts = "; ".join(f"{sum(s['meets_target'] for s in d['after']['results'].values())} of "
                       f"{len(d['after']['results'])} front-ends on {env}" for env, d in data.items())
    return text + f". Meeting both targets ({_target_text()}): {counts}."


def switch_text(data: dict[str, dict]) -> str:
    """The tie rule of the measured switches, from the agreement files' tolerance and band."""
    rules = {(tuple(d["after"].get("tie_tolerance") or ()), d["after"].get("tie_band")) for d in data.values()}
    parts = []
    for tol, band in sorted(rules, key=str):
        if len(tol) == 2 and band is not None:
            parts.append(f"the first value within {100 * tol[1]:g} % of the window's maximum plus "
                         f"{_num(tol[0])} takes the feature, blended over the last {100 * band:g} % of that tolerance")
        else:
            parts.append("tie rule not recorded")
    return "; ".join(parts) if parts else "tie rule not recorded"


def env_section(env: str, d: dict) -> list[str]:
    """One env's agreement table, the environments that measured it, its layer diagnosis and mIoU."""
    after, before, layers, miou = d["after"], d["before"], d["layers"], d["miou"]
    plain = (before or {}).get("tie_tolerance") in ([0, 0], [0.0, 0.0])
    rule = "the plain argmax" if plain else f"tie tolerance {(before or {}).get('tie_tolerance')}"
    met = sum(s["meets_target"] for s in after["results"].values())
    md = [f"## {env}", "",
          f"Agreement over {after['frames']} rendered frames (fog {', '.join(f'{f:g}' for f in after['fogs'])}, "
          f"first episode seed {after.get('seed', 'not recorded')}), worst pair of {len(after['paths'])} paths "
          f"({', '.join(after['paths'])}); target {_target_text()}; {met} of {len(after['results'])} front-ends "
          "meet it. " + (f"Before: {rule} on {len(before['paths'])} paths ({', '.join(before['paths'])})." if before
                          else f"No measurement before the switches (`{env}-before.json`)."),
          "", *agreement_table(before, after), ""]
    if d["later"]:
        md += ["Measured in a later job on the same frames and paths: "
               + "; ".join(f"{', '.join(names)} (`{name}`)" for name, names in d["later"]) + ".", ""]
    if d["skipped"]:
        md += [f"Not in the table (other frames, paths or tie rule than `{env}.json`): "
               + ", ".join(f"`{n}`" for n in d["skipped"]) + ".", ""]
    jobs = d["jobs"] + ([(f"{env}-before.json", list(before["results"]), before.get("environment"))] if before else [])
    grouped: dict[tuple, tuple[str, dict | None, list[str]]] = {}  # jobs of one file on one machine: one line
    for name, names, e in jobs[1:]:
        grouped.setdefault((name, *_hardware(e)), (name, e, []))[2].extend(names)
    main_env, later = jobs[0][2], dict(d["later"])
    lines = [f"`{jobs[0][0]}`: {_env_text(main_env)}."]
    for name, e, names in grouped.values():
        label = f"`{name}` ({', '.join(names)})" if name in later else f"`{name}`"
        same = _hardware(e) == _hardware(main_env)
        lines.append(f"{label}: " + ("the same versions and CPU." if same else f"another environment: {_env_text(e)}."))
    md += ["Measured with:", "", *(f"- {line}" for line in lines), ""]
    if layers:
        flip = _num(layers.get("flip_threshold", LAYER_DEFINITIONS["flip_threshold"]))
        div = _num(layers.get("divergence_threshold", LAYER_DEFINITIONS["divergence_threshold"]))
        md += [f"Where the paths part ({layers['frames']} rendered frames, "
               f"{(layers.get('environment') or {}).get('perception_backend') or 'eager'}, batch "
               f"{layers.get('batch', LAYER_DEFINITIONS['batch'])} against batch 1, every convolution's output; the "
               f"first divergent layer is the first whose relative difference exceeds {div}; a flip is an unpooling "
               f"weight that moved by more than {flip}; share of depth pixels clipped at the far limit "
               f"{100 * layers['clipped_depth_share']:.1f} %):",
               "", *layers_table(layers), "", f"![layer by layer]({env}-layers.png)", ""]
    if miou:
        md += [f"Test-split mIoU of the shipped weights ({miou['frames_per_condition']} frames per condition), "
               "plain argmax against the switches:", "", *miou_table(miou), ""]
    return md


def render(folder: Path) -> str:
    data = {env: d for env in ENVS if (d := load_env(folder, env)) is not None}
    layers = {env: d["layers"] for env, d in data.items() if d["layers"]}
    md = ["# Perception as a function of its input",
          "",
          "Generated by `python benchmarks/determinism_report.py docs/results/determinism` from the JSON files beside "
          "it; do not edit by hand. How each was measured: the docstrings of `benchmarks/backend_agreement.py`, "
          "`benchmarks/switches_miou.py` and `benchmarks/pooling_ties.py`; the mechanism and the fix: "
          "`uno_gym/models/switches.py`.", "",
          " ".join(filter(None, [
              "The mechanism: SegNet's max-unpooling puts each decoded feature where its 2x2 window's maximum was. "
              "Clipped depth (sky, far field) and flat colour make whole windows equal up to float rounding, so with "
              "a plain argmax the place, and the decoded map after it, jumped with the batch size, the backend and "
              "oneDNN.", layer_summary(layers),
              f"The fix: continuous pooling switches ({switch_text(data)}), the same in training, the eager modules "
              "and the ONNX export.",
              f"What is left is rounding, amplified by a bounded factor where front-ends combine and by a jump where they "
              f"switch: {agreement_summary(data)}" if data else ""])),
          ""]
    for env, d in data.items():
        md += env_section(env, d)
    md += tolerance_section(_load(folder / SWEEP_FILE))
    return "\n".join(md) + "\n"


SWEEP_FILE = "tie_tolerance_sweep.json"
"""The tie-tolerance sweep (``benchmarks/tie_tolerance_sweep.py``), on validation data."""


def tolerance_section(sweep: dict | None) -> list[str]:
    """How the tie tolerance was chosen: the declared rule, every candidate's figures, and the pick (or how far the
    sweep has got)."""
    if not sweep:
        return []
    from uno_gym.perception.agreement import AGREEMENT_TARGET
    from uno_gym.perception.tie_rule import MIOU_TIE_POINTS, TIE_CANDIDATES, summarise_candidate

    md = ["## How the tie tolerance is chosen", "",
          f"By the rule declared before the sweep ({sweep['rule']}), on validation data only: a candidate is eligible "
          f"when its worst pair of the paths {sweep['paths']} agrees on at least {100 * AGREEMENT_TARGET:g} % "
          f"of argmax pixels for every network of both environments ({sweep['frames_per_fog']} frames per fog level "
          f"rendered from seed {sweep['frame_seed']} of the perception_val block); among the eligible the best mean "
          f"validation-split mIoU of the two experts wins, a tie within {MIOU_TIE_POINTS:g} point going to the smaller "
          "tolerance. "
          "Written by `python benchmarks/tie_tolerance_sweep.py --data data --out "
          f"docs/results/determinism/{SWEEP_FILE}`.", "",
          "| relative tolerance | worst agreement | where | mean expert mIoU | eligible |", "|---|---|---|---|---|"]
    envs = sorted({e for cells in sweep["cells"].values() for e in cells})
    for rel in TIE_CANDIDATES:
        cells = sweep["cells"].get(f"{rel:g}", {})
        if sorted(cells) != envs or not envs:
            md.append(f"| {100 * rel:g} % | not measured yet | | | |")
            continue
        row = summarise_candidate(cells)
        md.append(f"| {100 * rel:g} % | {100 * row['worst_agreement']:.4f} % | {row['worst_at']} | "
                  f"{row['expert_miou_mean']:.2f} | {'yes' if row['eligible'] else 'no'} |")
    choice = sweep.get("choice")
    md += ["", f"Pick: {100 * choice['pick']:g} % ({choice['reason']})." if choice else
           "The sweep has not finished: no pick yet.", ""]
    return md


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="folder with <env>.json (and <env>-rest.json, <env>-references.json), "
                   "<env>-before.json, <env>-miou.json, <env>-layers.json")
    args = p.parse_args(argv)
    text = render(Path(args.folder))
    (Path(args.folder) / "README.md").write_text(text)
    print(f"wrote {args.folder}/README.md")
    return text


if __name__ == "__main__":
    main()
