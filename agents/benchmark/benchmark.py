"""Run your front-end on the current protocol and pair it with the committed reference episodes.

``uno-gym benchmark uno_gym/Drive-v0 --plugins my_fusion.py --front-ends mine`` reads the protocol
(``docs/protocols/v1.md`` unless ``--protocol``) and its run on the environment (the reference: results.json and
episodes.jsonl). First it re-runs a sample of the reference's measured episodes (at least ``SAMPLE_EPISODES``
over at least ``SAMPLE_FRONT_ENDS`` front-ends, drawn by a seeded rule) and refuses, naming the cells and the
versions / CPU / backend that differ (``uno_gym.provenance.environment_differences``), unless every one reproduces
exactly (same success, steps and return). Then it runs the named front-ends on the protocol's grid and seeds only,
joins them with the reference (``study merge``'s rules) and writes, in ``--out``: ``benchmark.md`` / ``.json`` with
the reproduction check, each front-end's leaderboard row and its paired comparisons with every reference row
(pooled OOD, each family, clean; seed sign-flip test, paired bootstrap), the merged results and the new episodes.

``--make-reference`` runs every front-end of the protocol into its reference directory instead (the protocol's one
run): first it checks that the code is the protocol's frozen code (``check_frozen_code``), then it records the
protocol (its file's sha256, its frozen commit, the commit that ran) in the results, and the evaluators refuse the
run against any other protocol file or frozen commit.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym.agents.benchmark.endpoints import _clean, protocol_record
from uno_gym.agents.benchmark.leaderboard import PERCEPTION_ROOT, leaderboard_row, perception_figures, render_table
from uno_gym.agents.benchmark.protocol import CURRENT, Protocol, check_runnable, load_protocol
from uno_gym.agents.report import stats
from uno_gym.options import add_env, add_out, comma_list
from uno_gym.provenance import (
    environment_differences,
    git_output,
    git_state,
    short_file_hash,
    source_root,
    write_json_atomic,
)

SAMPLE_EPISODES = 12
"""Reference episodes re-run before anything else (at least 10)."""
SAMPLE_FRONT_ENDS = 3
"""Front-ends they are drawn from (at least 3)."""
COMPARED = ("success", "steps", "return")
"""What a re-run episode must reproduce exactly."""


def _config(proto: Protocol, env_id: str, ref: dict, front_ends: tuple[str, ...], workers: int):
    from uno_gym.agents.engine.run import EvalConfig

    cfg = ref.get("config") or {}
    return EvalConfig(env_id=env_id, episodes=proto.episodes, conditions=proto.conditions, front_ends=front_ends,
                      seed=proto.seed_start, workers=workers, semantic_size=int(cfg.get("semantic_size", 32)),
                      video=False, env_kwargs=dict(proto.env_kwargs), weights=cfg.get("weights"),
                      perception_backend=cfg.get("perception_backend", "auto"))


def policy_for(ref: dict, env_id: str) -> Path:
    """The policy the reference ran (its recorded file, else the shipped one), checked by its hash."""
    from uno_gym.agents.engine.run import policy_path

    want = ref.get("policy_sha256")
    for cand in (ref.get("policy"), policy_path(env_id)):
        if cand and Path(cand).is_file() and short_file_hash(cand) == want:
            return Path(cand)
    raise ValueError(f"no policy with the reference's hash {want} (the reference ran {ref.get('policy')}; the shipped "
                     f"one is {policy_path(env_id)}): the reference episodes cannot be reproduced here")


def load_reference(proto: Protocol, env_id: str, reference: str | Path | None = None,
                   protocol_file: str | Path | None = None) -> tuple[Path, dict]:
    """The reference run's directory and results; ValueError unless it is a run of ``proto`` on ``env_id`` (with
    ``protocol_file``: a recorded run of that file, ``endpoints.check_protocol_record``)."""
    from uno_gym.agents.benchmark.endpoints import check_protocol_record, check_results

    ref_dir = Path(reference) if reference else proto.reference_run(env_id)
    path = ref_dir / "results.json"
    if not path.is_file():
        raise ValueError(f"no reference run at {ref_dir} (results.json missing): run `uno-gym benchmark {env_id} "
                         f"--make-reference` once, on the frozen commit")
    ref = json.loads(path.read_text())
    if (ref.get("config") or {}).get("env_id") != env_id:
        raise ValueError(f"the reference at {ref_dir} is of {ref.get('config', {}).get('env_id')!r}, not {env_id!r}")
    missing = [f for f in proto.front_ends if f not in (ref.get("config") or {}).get("front_ends", ())]
    if missing:
        raise ValueError(f"the reference at {ref_dir} lacks the protocol's front-ends {missing}")
    check_results(ref, proto, proto.front_ends)
    try:
        check_protocol_record(ref, proto, protocol_file)
    except ValueError as err:
        raise ValueError(f"the reference at {ref_dir}: {err}") from None
    return ref_dir, ref


def sample_cells(ref: dict, proto: Protocol, n_episodes: int = SAMPLE_EPISODES,
                 n_front_ends: int = SAMPLE_FRONT_ENDS) -> list[dict]:
    """The reference episodes to re-run: ``n_front_ends`` front-ends spread over the protocol's order of the ranked
    front-ends (perception arithmetic is what differs between machines; the privileged ones and the oracle only if
    too few), ``ceil(n_episodes / n_front_ends)`` measured episodes of each, drawn with a generator seeded by the
    protocol's first seed (so every user re-runs the same ones)."""
    _, fes, grid = stats.study_grid(ref)
    ranked = [f for f in proto.ranked if f in fes and f != catalog.ORACLE]
    order = ranked + [f for f in proto.front_ends if f in fes and f not in ranked and f != catalog.ORACLE] + \
        ([catalog.ORACLE] if catalog.ORACLE in fes else [])
    if len(ranked) >= n_front_ends:
        order = ranked
    if len(order) < n_front_ends:
        raise ValueError(f"the reference has {len(order)} front-ends; the check needs {n_front_ends}")
    picks = [order[round(i * (len(order) - 1) / max(n_front_ends - 1, 1))] for i in range(n_front_ends)]
    rng = np.random.default_rng(proto.seed_start)
    per = math.ceil(n_episodes / n_front_ends)
    out = []
    for fe in picks:
        measured = [ep for c in proto.conditions if (c, fe) in grid and not grid[(c, fe)].get("reused_from")
                    for ep in stats.pair_episodes(grid[(c, fe)])]
        for i in sorted(rng.choice(len(measured), size=min(per, len(measured)), replace=False)):
            out.append(measured[int(i)])
    return out


def reproduce(ref: dict, proto: Protocol, env_id: str, workers: int) -> dict[str, Any]:
    """Re-run ``sample_cells`` here; the per-episode comparison and the environment differences."""
    from uno_gym.agents.engine.backends import default_workers, run_tasks
    from uno_gym.agents.engine.plan import Task
    from uno_gym.agents.engine.run import study_environment
    from uno_gym.agents.engine.worker import WorkerSpec
    from uno_gym.plugins import loaded_modules

    cfg = _config(proto, env_id, ref, proto.front_ends, workers)
    cells = sample_cells(ref, proto)
    tasks = [Task(e["condition"], e["front_end"], int(e["seed"]), int(e["seed"]) - proto.seed_start) for e in cells]
    spec = WorkerSpec(env_id, str(policy_for(ref, env_id)), dict(cfg.env_kwargs), cfg.semantic_size, cfg.weights,
                      plugins=loaded_modules(), perception_backend=cfg.perception_backend)
    t0 = time.time()
    got = {(r["condition"], r["front_end"], r["seed"]): r
           for r in run_tasks(spec, tasks, min(workers or default_workers(), len(tasks)))}
    rows = []
    for e in cells:
        r = got[(e["condition"], e["front_end"], int(e["seed"]))]
        diff = [k for k in COMPARED if r[k] != e[k]]
        rows.append({"condition": e["condition"], "front_end": e["front_end"], "seed": int(e["seed"]),
                     "reference": {k: e[k] for k in COMPARED}, "here": {k: r[k] for k in COMPARED}, "differs": diff})
    env_here = study_environment(cfg)
    return {"episodes": rows, "front_ends": sorted({r["front_end"] for r in rows}),
            "reproduced": all(not r["differs"] for r in rows), "seconds": round(time.time() - t0, 1),
            "environment_differences": environment_differences(ref.get("environment"), env_here)}


def comparison_rows(merged: dict, proto: Protocol, fe: str, others: list[str]) -> list[dict]:
    """``fe`` against every reference front-end: pooled OOD, each family and clean (``stats.compare``)."""
    from uno_gym.agents.benchmark.leaderboard import clean_conditions

    scopes = {"ood": proto.scope_conditions("ood"), **{f"family:{f.name}": f.conditions for f in proto.families},
              "clean": clean_conditions(proto)}
    out = []
    for b in others:
        for scope, conds in scopes.items():
            r = stats.compare(merged, fe, b, conds, n_boot=proto.n_boot, seed=proto.bootstrap_seed, n_perm=proto.n_perm)
            if r is not None:
                out.append({"a": fe, "b": b, "privileged": b in proto.privileged, "scope": scope, **r})
    return out


def _f(x: Any, d: int = 2) -> str:
    return "n/a" if x is None or math.isnan(x) else "inf" if math.isinf(x) else f"{x:.{d}f}"


def render(report: dict) -> str:
    rep = report["reproduction"]
    lines = [f"# Benchmark of {', '.join(report['front_ends'])} on {report['env_id']}, protocol {report['protocol']}",
             "", f"Reference: `{report['reference']}`. Seeds {report['seeds'][0]}-{report['seeds'][1]}, "
             f"{len(report['conditions'])} conditions. Wall time {report['seconds']:.1f} s (reproduction "
             f"{rep['seconds']:.1f} s, new episodes {report['run_seconds']:.1f} s for {report['episodes_run']} "
             f"episodes on {report['workers']} worker(s)).", "",
             f"## Reproduction check: {'reproduced exactly' if rep['reproduced'] else 'FAILED'}", "",
             f"{len(rep['episodes'])} reference episodes over {len(rep['front_ends'])} front-ends "
             f"({', '.join(rep['front_ends'])}) re-run here; compared: success, steps, return.", "",
             "| condition | front-end | seed | reference (success, steps, return) | here | |", "|---|---|---|---|---|---|"]
    for r in rep["episodes"]:
        ref, here = r["reference"], r["here"]
        lines.append(f"| {r['condition']} | {r['front_end']} | {r['seed']} | {ref['success']}, {ref['steps']}, "
                     f"{ref['return']:.6f} | {here['success']}, {here['steps']}, {here['return']:.6f} | "
                     f"{'same' if not r['differs'] else 'differs: ' + ', '.join(r['differs'])} |")
    if rep["environment_differences"]:
        lines += ["", "Environment differences from the reference run (the episodes reproduced regardless): "
                  + "; ".join(rep["environment_differences"])]
    lines += ["", "## Leaderboard rows (with the reference rows)", "", *render_table(report["leaderboard"]), "",
              "## Paired comparisons with every reference row", "",
              "Seed = unit; pooled scopes: seed sign-flip permutation test (two-sided); one condition: exact McNemar; "
              "95 % paired-bootstrap intervals.", "",
              "| a | b | scope | seeds | success a / b | a - b [95% CI] | a / b [95% CI] | p |",
              "|---|---|---|---|---|---|---|---|"]
    for c in report["comparisons"]:
        b = c["b"] + (" (privileged)" if c["privileged"] else "")
        lines.append(f"| {c['a']} | {b} | {c['scope']} | {c['n']} | {_f(c['mean_a'])} / {_f(c['mean_b'])} | "
                     f"{_f(c['diff'])} [{_f(c['diff_ci95'][0])}, {_f(c['diff_ci95'][1])}] | {_f(c['ratio'])} "
                     f"[{_f(c['ratio_ci95'][0])}, {_f(c['ratio_ci95'][1])}] | {c['p']:.2g} |")
    return "\n".join(lines) + "\n"


def benchmark(env_id: str, front_ends: tuple[str, ...], out: str | Path, protocol: str | Path = CURRENT,
              reference: str | Path | None = None, workers: int = 0, progress: bool = True,
              perception_root: str | Path = PERCEPTION_ROOT) -> dict:
    """The whole benchmark (see the module docstring); returns the report written to ``out``."""
    from uno_gym.agents.engine.merge import merge_results
    from uno_gym.agents.engine.run import run_study

    t0 = time.time()
    proto = load_protocol(protocol)
    check_runnable(proto, str(protocol))
    if env_id not in proto.envs:
        raise ValueError(f"protocol {proto.version} covers {list(proto.envs)}, not {env_id!r}")
    unknown = [f for f in front_ends if f not in catalog.front_ends()]
    if unknown or not front_ends:
        raise ValueError(f"unknown front-ends {unknown or '(none given)'}; register them with --plugins; valid: "
                         f"{list(catalog.front_ends())}")
    ref_dir, ref = load_reference(proto, env_id, reference, protocol)
    taken = [f for f in front_ends if f in ref["config"]["front_ends"]]
    if taken:
        raise ValueError(f"{taken} are reference rows of protocol {proto.version} already")
    rep = reproduce(ref, proto, env_id, workers)
    if not rep["reproduced"]:
        bad = [f"{r['condition']}|{r['front_end']}|{r['seed']} ({', '.join(r['differs'])}: reference "
               f"{[r['reference'][k] for k in r['differs']]}, here {[r['here'][k] for k in r['differs']]})"
               for r in rep["episodes"] if r["differs"]]
        env = "; ".join(rep["environment_differences"]) or "none recorded (same versions, CPU, backend, threads)"
        raise ValueError(f"the reference episodes of protocol {proto.version} do not reproduce here: {len(bad)} of "
                         f"{len(rep['episodes'])} differ ({'; '.join(bad[:4])}). Environment differences from the "
                         f"reference run: {env}. Run on the recorded environment (or a new protocol version's run)")
    out = Path(out)
    cfg = _config(proto, env_id, ref, tuple(front_ends), workers)
    new = run_study(cfg, out / "run", policy_for(ref, env_id), progress=progress, resume=True)  # a rerun continues
    merged = merge_results(ref, new)
    merged["protocol"] = protocol_record(protocol, proto, new.get("git"))
    write_json_atomic(out / "merged_results.json", merged)
    perception = perception_figures(env_id, perception_root)
    rows = [leaderboard_row(merged, proto, fe, perception) for fe in
            (*front_ends, *[f for f in proto.front_ends if f in ref["config"]["front_ends"]])]
    ranked = sorted((r for r in rows if not r["privileged"]), key=lambda r: -(r["ood"] or {"rate": -1})["rate"])
    for i, r in enumerate(ranked):
        r["rank"] = i + 1
    for r in rows:
        r.setdefault("rank", None)
    board = {"env_id": env_id, "protocol": proto.version, "families": [f.name for f in proto.families],
             "rows": ranked + [r for r in rows if r["privileged"]], "seeds": [proto.seeds.start, proto.seeds.stop - 1],
             "episodes": proto.episodes}
    comps = [c for fe in front_ends for c in comparison_rows(merged, proto, fe, list(ref["config"]["front_ends"]))]
    run = new.get("run") or {}
    report = {"env_id": env_id, "protocol": proto.version, "protocol_file": str(protocol), "reference": str(ref_dir),
              "front_ends": list(front_ends), "conditions": list(proto.conditions),
              "seeds": [proto.seeds.start, proto.seeds.stop - 1], "reproduction": rep, "leaderboard": board,
              "rows": [r for r in rows if r["front_end"] in front_ends], "comparisons": comps,
              "episodes_run": int(run.get("episodes_run", 0)), "run_seconds": float(run.get("seconds", 0.0)),
              "workers": int(run.get("workers", workers)), "seconds": round(time.time() - t0, 1),
              "plugins": new.get("plugins"), "code": new.get("git")}
    write_json_atomic(out / "benchmark.json", _clean(report))
    (out / "benchmark.md").write_text(render(report))
    (out / "rows").mkdir(parents=True, exist_ok=True)
    for r in report["rows"]:  # one leaderboard entry per benchmarked front-end, to submit beside the reference rows
        write_json_atomic(out / "rows" / f"{r['front_end']}.json", _clean(entry_file(report, r)), newline=True)
    return report


def entry_file(report: dict, row: dict) -> dict:
    """A leaderboard entry: the front-end's row, the protocol it ran, the reproduction check it passed and the
    plugins and code that produced it (``rows/<front-end>.json`` in the benchmark's output)."""
    return {"format": "uno-gym leaderboard entry", "protocol": report["protocol"], "env_id": report["env_id"],
            "front_end": row["front_end"], "row": row, "seeds": report["seeds"],
            "reproduction": {"reproduced": report["reproduction"]["reproduced"],
                             "episodes": len(report["reproduction"]["episodes"]),
                             "front_ends": report["reproduction"]["front_ends"]},
            "plugins": report.get("plugins"), "code": report.get("code"), "seconds": report["seconds"]}


def check_frozen_code(proto: Protocol, protocol_file: str | Path, exclude: tuple[str | Path, ...] = (),
                      root: str | Path | None = None) -> dict:
    """ValueError unless the code at ``root`` (default ``provenance.source_root()``, the checkout the imported
    ``uno_gym`` comes from, not the working directory) is the protocol's frozen code; returns its ``git_state``.

    Same code means: HEAD is ``proto.frozen_commit``, or HEAD descends from it and ``git diff --name-only
    <frozen> HEAD`` names only the protocol file itself (the freeze is commit X, the frozen code, then commit Y = X
    plus the protocol file with ``frozen_commit: X``); and ``git status --porcelain`` lists nothing (untracked files
    included) outside ``exclude`` (the run's own output folder). The error names the commits, the paths that differ
    from the frozen commit and the uncommitted paths."""
    root = source_root() if root is None else Path(root)
    state = git_state(root, exclude)
    head, frozen_name = state["commit"], proto.frozen_commit
    where = f"{protocol_file} (protocol {proto.version}, frozen_commit {frozen_name})"
    if head is None:
        raise ValueError(f"{where}: the code at {root} is not a git checkout (or git is missing), so it cannot be "
                         "checked against the frozen commit; run from a clone at that commit")
    problems = []
    frozen = git_output(root, "rev-parse", "--verify", "--quiet", f"{frozen_name}^{{commit}}")
    if frozen is None:
        problems.append(f"the frozen commit {frozen_name} is not a commit of the checkout at {root} (HEAD {head})")
    elif frozen != head:
        if git_output(root, "merge-base", "--is-ancestor", frozen, head) is None:
            problems.append(f"HEAD {head} is neither the frozen commit {frozen} nor a descendant of it")
        else:
            top = Path(git_output(root, "rev-parse", "--show-toplevel") or root).resolve()
            own = Path(protocol_file).resolve()
            own_rel = own.relative_to(top).as_posix() if own.is_relative_to(top) else None
            changed = (git_output(root, "diff", "--name-only", "--no-renames", frozen, head) or "").splitlines()
            extra = [c for c in changed if c and c != own_rel]
            if extra:
                problems.append(f"HEAD {head} differs from the frozen commit {frozen} in {len(extra)} path(s) besides "
                                f"the protocol file ({own_rel or 'not in the checkout'}): {extra[:20]}")
    if not state["clean"]:
        problems.append(f"the working tree at {root} has uncommitted changes (untracked files included; the output "
                        f"folder aside): {state['dirty']}")
    if problems:
        raise ValueError(f"{where}: the code is not the frozen code: " + "; ".join(problems)
                         + ". Run the protocol on a clean checkout of the frozen commit (or of the commit that adds "
                         "only the protocol file to it)")
    return state


def make_reference(env_id: str, protocol: str | Path = CURRENT, workers: int = 0, progress: bool = True,
                   policy: str | Path | None = None) -> dict:
    """The protocol's one run on ``env_id``: every front-end, the grid and seeds, into its reference directory, with
    the protocol recorded in the results (so ``uno-gym study report`` evaluates its endpoints).

    Before any episode the code must be the frozen code (``check_frozen_code``, the reference folder aside); the one
    exemption is a protocol of status ``test`` (tests and smoke runs: never a confirmatory run), whose run is not
    checked but records its git state all the same. There is no argument that skips the check. The results'
    ``protocol`` entry holds the protocol file, version, sha256 and frozen commit and the run's ``head_commit`` and
    ``clean``; the file's sha256 and the frozen commit enter the resume config, so resuming the run under an edited
    protocol file or another frozen commit is refused."""
    from uno_gym.agents.benchmark.endpoints import write_endpoints
    from uno_gym.agents.benchmark.leaderboard import write_leaderboard
    from uno_gym.agents.engine.run import run_study

    proto = load_protocol(protocol)
    check_runnable(proto, str(protocol))
    out = proto.reference_run(env_id)
    if proto.status != "test":  # every environment's run folder aside: the first run's output is in the tree
        check_frozen_code(proto, protocol, exclude=tuple(proto.reference_run(e) for e in proto.envs))
    cfg = _config(proto, env_id, {}, proto.front_ends, workers)
    declared = protocol_record(protocol, proto)
    results = run_study(cfg, out, policy, progress=progress, resume=True, protocol=declared)
    code = results.get("git") or {}
    results["protocol"] = {**declared, "head_commit": code.get("commit"), "clean": code.get("clean")}  # as declared
    write_json_atomic(out / "results.json", results)
    write_endpoints(results, out, protocol)
    write_leaderboard(results, proto, out, protocol_file=protocol)
    return results


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym benchmark``."""
    add_env(p)
    p.add_argument("--front-ends", default=None, help="comma-separated front-ends to benchmark (plugins: --plugins)")
    p.add_argument("--protocol", type=Path, default=CURRENT, help="the protocol file")
    p.add_argument("--reference", type=Path, default=None,
                   help="the protocol's run on this environment (default: the directory the protocol names)")
    add_out(p, "output directory (default results/benchmark/<env>)", type=Path, default=None)
    p.add_argument("--workers", type=int, default=0, help="worker processes (0: all cores)")
    p.add_argument("--make-reference", action="store_true",
                   help="run every front-end of the protocol into its reference directory (the protocol's one run)")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym benchmark``."""
    if args.make_reference:
        make_reference(args.env_id, args.protocol, args.workers)
        print(f"wrote {load_protocol(args.protocol).reference_run(args.env_id)}")
        return 0
    names = comma_list(args.front_ends, ())
    out = args.out or Path("results/benchmark") / args.env_id.split("/")[-1]
    report = benchmark(args.env_id, names, out, args.protocol, args.reference, args.workers)
    print((Path(out) / "benchmark.md").read_text())
    print(f"wrote {out}/benchmark.md ({report['seconds']:.1f} s)")
    return 0
