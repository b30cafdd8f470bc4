"""Protocol v2's selection run and the rule's pick: ``python -m uno_gym.agents.benchmark.select_subject``.

Per environment it runs (or resumes) ``subject_rule.selection_argv``: every candidate, comparator and the privileged
reference on the v1 validation grid, seeds 600-629, in one paired run. Then it applies the declared rule
(``subject_rule.choose_subject``) and measures issue 34's closed-loop targets for the pick
(``subject_rule.validation_targets``), and writes ``choice.json`` / ``choice.md`` beside the runs, with the commit that
declared the rule. ``python -m uno_gym.agents.benchmark.protocol write-v2 OUT/choice.json`` then writes v2's draft
with that pick as subject.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

from uno_gym import catalog
from uno_gym.agents.benchmark import subject_rule as rule
from uno_gym.agents.report import stats
from uno_gym.provenance import git_output, git_state, source_root, write_json_atomic

DECLARATION = "docs/protocols/declarations.md"
"""Where the rule was declared; its last commit is recorded with the pick."""


def outcomes_from_results(results: dict, front_ends: tuple[str, ...], conditions: tuple[str, ...]) -> dict:
    """``{front_end: {condition: [success per seed, in seed order]}}`` from one environment's results; ValueError
    naming the pairs that are missing or not on the rule's seeds."""
    _, _, grid = stats.study_grid(results)
    out: dict = {}
    problems = []
    for fe in front_ends:
        for c in conditions:
            pair = grid.get((c, fe))
            if pair is None:
                problems.append(f"{c}|{fe} is missing")
                continue
            by_seed = {int(ep["seed"]): bool(ep["success"]) for ep in stats.pair_episodes(pair)}
            if sorted(by_seed) != list(rule.SEEDS):
                problems.append(f"{c}|{fe} ran seeds {sorted(by_seed)[:3]}..., not {rule.SEEDS.start}-"
                                f"{rule.SEEDS.stop - 1}")
                continue
            out.setdefault(fe, {})[c] = [by_seed[s] for s in rule.SEEDS]
    if problems:
        raise ValueError("the selection run is incomplete: " + "; ".join(problems[:6])
                         + (f" and {len(problems) - 6} more" if len(problems) > 6 else ""))
    return out


def render(choice: dict) -> str:
    """choice.md: the rule's table (pooled validation success, eligibility), the pick and its targets."""
    lines = ["# Protocol v2's subject, chosen on validation", "",
             f"Rule declared in `{DECLARATION}` (commit `{choice['rule_commit']}`); selection run on seeds "
             f"{rule.SEEDS.start}-{rule.SEEDS.stop - 1}, environments {', '.join(choice['envs'])}. "
             f"**Pick: `{choice['pick']}`**" + (f" ({choice['note']})" if choice.get("note") else "") + ".", "",
             "| front-end | candidate | pooled validation success | eligible (>= 0.9x healthy expert) | free "
             "parameters | granularity |", "|---|---|---|---|---|---|"]
    for name, row in sorted(choice["table"].items(), key=lambda kv: -kv[1]["pooled"]):
        lines.append(f"| `{name}` | {'yes' if row['candidate'] else ''} | {row['pooled']:.3f} | "
                     f"{'yes' if row['eligible'] else 'no: ' + '; '.join(row['short_of_healthy'][:2])} | "
                     f"{row['free_parameters']} | {row['granularity']} |")
    t = choice["targets"]
    f = t["fusion_vs_switches"]
    lines += ["", "## Issue 34's closed-loop targets for the pick", "",
              f"- Against the best switch (`{f['best_switch']}`) over the validation joint and complementary "
              f"conditions: {f['ratio']:.3f}x [{f['ratio_ci95'][0]:.3f}, {f['ratio_ci95'][1]:.3f}] (target >= 1.1x, "
              f"lower bound > 1): **{'met' if f['met'] else 'not met'}**.",
              f"- >= 0.9x the healthy expert on every validation single-sensor failure (one-sided exact test, "
              f"p <= 0.05 each): **{'met' if t['single_sensor_met'] else 'not met'}**"
              + ("" if t["single_sensor_met"] else " (" + ", ".join(
                  k for k, v in t["single_sensor"].items() if not v["met"]) + ")") + ".", ""]
    return "\n".join(lines)


def select(out: str | Path, envs: tuple[str, ...] = catalog.ENV_IDS, workers: int = 0, run: bool = True) -> dict:
    """Run (resume) the selection per environment into ``out/<Env>``, apply the rule, write ``out/choice.json``."""
    out = Path(out)
    names = (*rule.CANDIDATES, *rule.COMPARATORS, rule.REFERENCE)
    conds = tuple(c for fam in rule.validation_families().values() for c in fam)
    outcomes = {}
    for env_id in envs:
        folder = out / env_id.split("/")[-1]
        if run:
            argv = rule.selection_argv(env_id, str(folder)) + (["--workers", str(workers)] if workers else [])
            exe = shutil.which("uno-gym") or "uno-gym"  # the command as a user runs it (resumes a killed run)
            if subprocess.run([exe, *argv]).returncode != 0:
                raise ValueError(f"the selection run of {env_id} failed: uno-gym {' '.join(argv)}")
        results_file = folder / "results.json"
        if not results_file.is_file():
            raise ValueError(f"no selection results at {results_file}; run without --no-run first")
        outcomes[env_id] = outcomes_from_results(json.loads(results_file.read_text()), names, conds)
    choice = rule.choose_subject(outcomes)
    choice["targets"] = rule.validation_targets(outcomes, choice["pick"])
    choice["rule_commit"] = git_output(source_root(), "log", "-1", "--format=%H", "--", DECLARATION) or "unknown"
    choice["git"] = git_state(source_root(), exclude=(out,))
    choice["command"] = {env: "uno-gym " + " ".join(rule.selection_argv(env, str(out / env.split("/")[-1])))
                         for env in envs}
    write_json_atomic(out / "choice.json", choice)
    (out / "choice.md").write_text(render(choice))
    return choice


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="docs/results/selection/v2", help="folder of the runs and choice.json")
    p.add_argument("--envs", default=",".join(catalog.ENV_IDS), help="comma-separated environment ids")
    p.add_argument("--workers", type=int, default=0, help="episode workers (default: every core)")
    p.add_argument("--no-run", action="store_true", help="only apply the rule to runs already in --out")
    args = p.parse_args(argv)
    envs = tuple(catalog.env_entry(e.strip()).id for e in args.envs.split(",") if e.strip())
    choice = select(args.out, envs, args.workers, run=not args.no_run)
    print(f"pick: {choice['pick']}" + (f" ({choice['note']})" if choice.get("note") else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
