"""The leaderboard of one environment, generated from a protocol run's results: a row per front-end, every figure
with its interval, the privileged references marked and never ranked.

Columns: clean success and pooled OOD success (each a seed-clustered Wilson interval, ``stats.pooled_success``),
success per family (same), the worst single-sensor ratio to the healthy expert (over the protocol's
non-inferiority conditions, the condition with the lowest ratio, with its one-sided 95 % lower bound from the
exact paired test of ``noninferiority``, the one the endpoints use) and perception mIoU in distribution / OOD with
ms per frame, read from ``docs/results/perception/<env>/results.json`` when present (blank otherwise). Ranked rows
are ordered by pooled OOD success. ``leaderboard_section`` is the README block (``uno_gym.readme.replace_block`` key
``leaderboard:<Env>``); ``plot_leaderboard`` draws the front-ends x families heatmap.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym.agents.benchmark.endpoints import Endpoint, analyse, check_protocol_record
from uno_gym.agents.benchmark.protocol import Protocol
from uno_gym.agents.report import stats
from uno_gym.project_files import docs_path, recorded_path
from uno_gym.provenance import write_json_atomic

PERCEPTION_ROOT = docs_path("docs/results/perception")
"""The committed perception evaluations (checkout or installed copy, ``uno_gym.project_files``)."""


def perception_figures(env_id: str, root: str | Path = PERCEPTION_ROOT) -> dict[str, dict[str, Any]]:
    """front-end -> {miou_ind, miou_ind_ci95, miou_ood, miou_ood_ci95, ms_per_frame} from the committed perception
    evaluation of ``env_id`` (empty if there is none)."""
    path = Path(root) / catalog.env_entry(env_id).folder / "results.json"
    if not path.is_file():
        return {}
    r = json.loads(path.read_text())
    from uno_gym import conditions as cond_lib

    conds = r.get("conditions") or []
    ind = [c for c in conds if cond_lib.resolve(c).in_distribution]
    ood = [c for c in conds if not cond_lib.resolve(c).in_distribution]
    iv = r.get("intervals") or {}
    out: dict[str, dict[str, Any]] = {}
    names = set(r.get("miou", {}).get(conds[0], {})) if conds else set()
    for fe in names:
        def mean(cs: list[str], fe: str = fe) -> float | None:
            vals = [r["miou"][c][fe] for c in cs if fe in r["miou"].get(c, {})]
            return float(np.mean(vals)) if vals and len(vals) == len(cs) else None

        out[fe] = {"miou_ind": mean(ind), "miou_ind_ci95": (iv.get("in_dist_average") or {}).get(fe),
                   "miou_ood": mean(ood), "miou_ood_ci95": (iv.get("ood_average") or {}).get(fe),
                   "ms_per_frame": ((r.get("cost") or {}).get(fe) or {}).get("ms_per_frame")}
    return out


def non_inferiority_conditions(proto: Protocol) -> dict[str, str]:
    """condition -> healthy single expert, from the protocol's declared non-inferiority endpoints against a single
    expert."""
    out = {}
    for e in proto.endpoints:
        if e.type == "non_inferiority" and e.scope.startswith("condition:") and e.b in catalog.MODALITIES:
            out[e.scope.split(":", 1)[1]] = e.b
    return out


def clean_conditions(proto: Protocol) -> tuple[str, ...]:
    """The clean scope: the protocol's conditions without any degradation (fog 0)."""
    return tuple(c for c in proto.conditions if stats.condition_kind(c) == "clean")


def leaderboard_row(results: dict, proto: Protocol, fe: str, perception: dict | None = None) -> dict[str, Any]:
    """One front-end's row on ``results`` (a run of ``proto``)."""
    row: dict[str, Any] = {"front_end": fe, "privileged": fe in proto.privileged}
    for key, conds in (("clean", clean_conditions(proto)), ("ood", proto.scope_conditions("ood"))):
        s = stats.pooled_success(results, fe, conds) if conds else None
        row[key] = None if s is None else {"rate": s["success_rate"], "ci95": s["success_ci95"]}
    row["families"] = {}
    for f in proto.families:
        s = stats.pooled_success(results, fe, f.conditions)
        row["families"][f.name] = None if s is None else {"rate": s["success_rate"], "ci95": s["success_ci95"]}
    row["resistance"] = resistance(row, proto)
    worst, worst_e = None, None
    for cond, healthy in non_inferiority_conditions(proto).items():
        e = Endpoint(f"lb-{cond}", "non_inferiority", fe, healthy, f"condition:{cond}", False, 0.9)
        r = analyse(results, e, healthy, (cond,), proto.n_boot, proto.n_perm, proto.bootstrap_seed, lower_bound=False)
        if worst is None or r["ratio"] < worst["ratio"]:
            worst, worst_e = {"condition": cond, "healthy": healthy, "ratio": r["ratio"], "ci95": r["ratio_ci95"]}, e
    if worst is not None:  # the bound (the slow inversion of the exact test) of the worst condition only
        r = analyse(results, worst_e, worst["healthy"], (worst["condition"],), proto.n_boot, proto.n_perm,
                    proto.bootstrap_seed)
        worst["lower95"] = r["ratio_lower95"]
    row["worst_single_sensor"] = worst
    row["perception"] = (perception or {}).get(fe)
    return row


def build_leaderboard(results: dict, proto: Protocol, perception_root: str | Path = PERCEPTION_ROOT,
                      front_ends: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Every front-end's row (``front_ends``: default the results'), ranked by pooled OOD success; privileged rows
    after the ranked ones, with rank None."""
    _, fes, _ = stats.study_grid(results)
    env = (results.get("config") or {}).get("env_id")
    perception = perception_figures(env, perception_root) if env else {}
    rows = [leaderboard_row(results, proto, fe, perception) for fe in (front_ends or fes)]
    ranked = sorted((r for r in rows if not r["privileged"]), key=lambda r: -(r["ood"] or {"rate": -1})["rate"])
    for i, r in enumerate(ranked):
        r["rank"] = i + 1
    priv = [r for r in rows if r["privileged"]]
    for r in priv:
        r["rank"] = None
    source = Path(perception_root) / catalog.env_entry(env).folder / "results.json" if env else None
    return {"env_id": env, "protocol": proto.version, "families": [f.name for f in proto.families],
            "rows": ranked + priv, "seeds": [proto.seeds.start, proto.seeds.stop - 1], "episodes": proto.episodes,
            "perception_source": recorded_path(source) if source is not None and source.is_file() else None}


def resistance(row: dict, proto: Protocol) -> dict[str, float | None]:
    """Each OOD family's success relative to the row's own clean success (MultiCorrupt's resistance ability): how
    much of what a front-end achieves in distribution it keeps under each family; None without clean success."""
    clean = (row.get("clean") or {}).get("rate")
    out: dict[str, float | None] = {}
    for f in proto.families:
        fam = row["families"].get(f.name)
        if f.ood:
            out[f.name] = None if not clean or fam is None else fam["rate"] / clean
    return out


def render_resistance(board: dict) -> list[str]:
    """The resistance table: one row per front-end (board order), one column per OOD family."""
    fams = [f for f in board["families"] if any(f in (r.get("resistance") or {}) for r in board["rows"])]
    lines = ["| front-end | " + " | ".join(fams) + " |", "|" + "---|" * (len(fams) + 1)]
    for r in board["rows"]:
        res = r.get("resistance") or {}
        name = f"{r['front_end']} (privileged)" if r["privileged"] else r["front_end"]
        lines.append(f"| {name} | " + " | ".join(_num(res.get(f), 2) for f in fams) + " |")
    return lines


def _v(x: dict | None, digits: int = 2) -> str:
    if not x:
        return ""
    lo, hi = x["ci95"]
    return f"{x['rate']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _num(x: Any, digits: int = 1) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


COLUMNS = ("rank", "front-end", "clean (fog 0)", "pooled OOD", "<families>", "worst single-sensor / healthy [lower 95%]",
           "mIoU ID", "mIoU OOD", "ms/frame")
"""The leaderboard's columns, in order (``<families>``: one column per protocol family)."""


def row_cells(r: dict, families: list[str]) -> list[str]:
    """A row's Markdown cells."""
    w = r["worst_single_sensor"]
    worst = "" if w is None else (f"{_num(w['ratio'], 2)} [>= {_num(w['lower95'], 2)}] ({w['condition']} vs "
                                  f"{w['healthy']})")
    p = r.get("perception") or {}

    def miou(key: str) -> str:
        v, ci = p.get(key), p.get(f"{key}_ci95")
        return "" if v is None else f"{v:.1f}" + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")

    name = f"{r['front_end']} (privileged, not ranked)" if r["privileged"] else r["front_end"]
    return [str(r["rank"] or "-"), name, _v(r["clean"]), _v(r["ood"]), *[_v(r["families"].get(f)) for f in families],
            worst, miou("miou_ind"), miou("miou_ood"), _num(p.get("ms_per_frame"))]


def render_table(board: dict) -> list[str]:
    fams = board["families"]
    head = [c for c in COLUMNS if c != "<families>"]
    head = [*head[:4], *fams, *head[4:]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row_cells(r, fams)) + " |" for r in board["rows"]]
    return lines


def leaderboard_section(board: dict, figure: str | None = None, command: str | None = None) -> str:
    """The README block: the table with what its figures are; ``figure``: the heatmap's path relative to the page;
    ``command``: the command that regenerates the block (its first line)."""
    env = str(board["env_id"]).split("/")[-1]
    lines = [f"<!-- generated by `{command or 'python -m uno_gym.agents.benchmark.leaderboard RESULTS_DIR'}`; do not edit "
             "by hand -->",
             f"**{env}**, protocol {board['protocol']} (seeds {board['seeds'][0]}-{board['seeds'][1]}, "
             f"{board['episodes']} paired episodes per pair). Success rates with seed-clustered 95 % Wilson intervals; "
             "worst single-sensor ratio: the lowest success ratio to the healthy single expert over the one-sensor "
             "conditions, with its one-sided 95 % lower bound (exact paired test); mIoU (95 % scene-bootstrap interval) "
             "and ms per frame from the perception evaluation"
             + (f" `{board['perception_source']}`" if board.get("perception_source") else "")
             + ". Privileged references are shown, never ranked.", "",
             *render_table(board), "",
             "Resistance: each OOD family's success relative to the row's own clean success (fog 0), "
             "how much of its in-distribution success a front-end keeps:", "", *render_resistance(board), ""]
    if figure:
        lines += [f"![{env} leaderboard]({figure})", ""]
    return "\n".join(lines)


def plot_leaderboard(board: dict, path: str | Path) -> None:
    """Front-ends x families heatmap of pooled success (interval in each cell)."""
    from uno_gym.plots import heatmap

    cols = [*board["families"], "pooled OOD"]
    rows, values, labels = [], [], []
    for r in board["rows"]:
        cells = [r["families"].get(f) for f in board["families"]] + [r["ood"]]
        rows.append(r["front_end"] + (" *" if r["privileged"] else ""))
        values.append([c["rate"] if c else np.nan for c in cells])
        labels.append([f"{c['rate']:.2f}\n{c['ci95'][0]:.2f}-{c['ci95'][1]:.2f}" if c else "" for c in cells])
    ranked = sum(not r["privileged"] for r in board["rows"])
    heatmap(rows, cols, np.array(values, float), path,
            f"{str(board['env_id']).split('/')[-1]}, protocol {board['protocol']}: success per family",
            labels=labels, separators=[ranked] if ranked < len(rows) else [],
            footnote="cells: pooled success, seed-clustered Wilson 95% interval below; * privileged, not ranked")


def write_leaderboard(results: dict, proto: Protocol, out_dir: str | Path,
                      perception_root: str | Path = PERCEPTION_ROOT, protocol_file: str | Path | None = None) -> dict:
    """leaderboard.json, leaderboard.md and leaderboard.png in ``out_dir``. With ``protocol_file`` (the file
    ``proto`` was read from) the results must be its recorded run (``endpoints.check_protocol_record``: same sha256
    and frozen commit), else a ValueError naming what differs."""
    from uno_gym.agents.benchmark.endpoints import _clean

    check_protocol_record(results, proto, protocol_file)
    board = build_leaderboard(results, proto, perception_root)
    out = Path(out_dir)
    write_json_atomic(out / "leaderboard.json", _clean(board), newline=True, allow_nan=False)
    plot_leaderboard(board, out / "leaderboard.png")
    section = leaderboard_section(board, "leaderboard.png")
    (out / "leaderboard.md").write_text(f"# Leaderboard, {board['env_id']}\n\n{section}")
    return board


def _main(argv: list[str] | None = None) -> int:
    """``python -m uno_gym.agents.benchmark.leaderboard RESULTS_DIR [--protocol FILE] [--readme README.md]
    [--perception-root DIR]``: write the leaderboard of a protocol run (the protocol recorded in its results unless
    given) beside its results, its mIoU columns from the perception evaluations under ``DIR``, and with ``--readme``
    rewrite that page's ``leaderboard:<Env>`` block."""
    import argparse
    import os
    import sys

    from uno_gym.agents.benchmark.endpoints import protocol_path
    from uno_gym.agents.benchmark.protocol import load_protocol
    from uno_gym.plugins import load_recorded_plugins
    from uno_gym.readme import replace_block

    p = argparse.ArgumentParser(prog="python -m uno_gym.agents.benchmark.leaderboard", description=_main.__doc__)
    p.add_argument("results_dir", type=Path)
    p.add_argument("--protocol", type=Path, default=None)
    p.add_argument("--readme", type=Path, default=None)
    p.add_argument("--perception-root", type=Path, default=None,
                   help=f"folder of the perception evaluations the mIoU columns read, one sub-folder per environment "
                        f"(default: {PERCEPTION_ROOT})")
    args = p.parse_args(argv)
    try:
        results = json.loads((args.results_dir / "results.json").read_text())
        load_recorded_plugins(results.get("plugins"))
        path = protocol_path(results, args.protocol)
        if path is None:
            raise ValueError(f"{args.results_dir} records no protocol; pass --protocol FILE")
        proto = load_protocol(path)
        from uno_gym.agents.benchmark.endpoints import check_results

        check_results(results, proto, proto.front_ends)
        root = args.perception_root or PERCEPTION_ROOT
        board = write_leaderboard(results, proto, args.results_dir, perception_root=root, protocol_file=path)
        if args.readme is not None:
            rel = os.path.relpath(args.results_dir.resolve(), args.readme.resolve().parent)
            rel = Path(rel).as_posix()
            command = f"python -m uno_gym.agents.benchmark.leaderboard {rel} --readme {args.readme.name}"
            if args.perception_root is not None:
                proot = Path(os.path.relpath(root.resolve(), args.readme.resolve().parent)).as_posix()
                command += f" --perception-root {proot}"
            replace_block(args.readme, f"leaderboard:{str(board['env_id']).split('/')[-1]}",
                          leaderboard_section(board, f"{rel}/leaderboard.png", command))
    except (ValueError, OSError) as err:
        print(f"leaderboard: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.results_dir}/leaderboard.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
