"""The retraining of issue 33 as one resumable plan: data, three training seeds, the policy, the refits, the tables.

Run it in a separate worktree of main (it installs the new seed-0 weights and policy into the package's shipped
folders, as the products that will be committed): every step is a command a user types (``uno-gym ...``) or an
install, done once; a step whose product exists is skipped, so rerunning the same command resumes. The rules it
follows were declared before it ran (``docs/protocols/declarations.md``, retraining): today's recipe (read from the
shipped manifests), training seeds 0, 1 and 2 with seed 0 shipped, the tie-tolerance sweep repeated once on the
installed seed-0 networks (its pick applied before any policy learns their maps), the refits by their existing
rules, and the policy's acceptance (the oracle on >= 95 of 100 clean validation episodes, seeds 500-599).

    python benchmarks/retrain.py --dry-run                 # the plan, one line a step
    python benchmarks/retrain.py --envs Drive --jobs 2     # run (or resume) it; logs in runs/retrain/logs/
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's package, not an editable install of another one
SEEDS = (0, 1, 2)
"""Training seeds; seed 0 ships, seeds 1 and 2 measure training variance (declared before training)."""
ACCEPT_ORACLE = 95
"""Clean validation episodes (of 100, seeds 500-599) the oracle must succeed on with the new policy."""


@dataclass(frozen=True)
class Recipe:
    """Today's recipe of one environment, as its shipped manifests record it."""

    family: str
    epochs: int
    """Epochs per segmentation model (best epoch on validation)."""
    max_train_frames: int | None
    dagger: tuple[str, ...]
    """The DAgger flags of the shipped policy, as typed today."""
    warm_start: bool
    """DAgger starts from the shipped policy (``--init-policy``), as the shipped one did."""
    frames: dict[str, int] = field(default_factory=lambda: {"train": 6000, "val": 480, "test": 600})


RECIPES: dict[str, Recipe] = {
    "Drive": Recipe("Drive", 12, None, ("--iterations", "4", "--steps-per-iteration", "3000", "--val-seeds", "500-509",
                                        "--val-front-ends", "oracle,uno++,ssma"), True),
    "Navigate": Recipe("Navigate", 15, 4000, ("--seed", "1", "--iterations", "5", "--steps-per-iteration", "3000",
                                              "--epochs", "8", "--val-seeds", "500-519", "--val-front-ends", "oracle"),
                         False),
}
"""Per environment (``uno_gym/weights/<env>/manifest.json``, ``agents/weights/<env>/manifest.json``)."""


@dataclass(frozen=True)
class Step:
    """One step: ``uno-gym`` arguments (``argv``) or a Python ``action``, done when ``product`` exists."""

    name: str
    product: str
    after: tuple[str, ...] = ()
    argv: tuple[str, ...] = ()
    action: Callable[[], None] | None = None
    script: bool = False
    """``argv`` is a script of this checkout run by Python (``python benchmarks/...``), not ``uno-gym`` arguments."""

    @property
    def command(self) -> str:
        if self.argv:
            return ("python " if self.script else "uno-gym ") + " ".join(self.argv)
        return f"(install) {self.name}"


def _install_folder(src: Path, dst: Path, marker: Path) -> Callable[[], None]:
    """The files of ``src`` replace those of ``dst`` (weights into the package, tables into docs; what they replace
    stays in git history, tied to the commit that made it)."""
    def install() -> None:
        dst.mkdir(parents=True, exist_ok=True)
        for old in dst.iterdir():
            if old.is_file():
                old.unlink()
        for f in src.iterdir():
            if f.is_file():
                shutil.copy2(f, dst / f.name)
        marker.write_text(json.dumps({"from": str(src), "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}))
    return install


def _install_policy(src: Path, dst: Path, marker: Path) -> Callable[[], None]:
    def install() -> None:
        for name in ("policy.zip", "manifest.json"):
            shutil.copy2(src / name, dst / name)
        marker.write_text(json.dumps({"from": str(src)}))
    return install


def _accept(results: Path, marker: Path) -> Callable[[], None]:
    def check() -> None:
        data = json.loads((results / "results.json").read_text())
        eps = [e for p in data["pairs"].values() for e in p["episodes"] if e["front_end"] == "oracle"]
        wins = sum(bool(e["success"]) for e in eps)
        verdict = {"oracle_successes": wins, "episodes": len(eps), "target": ACCEPT_ORACLE,
                   "accepted": wins >= ACCEPT_ORACLE and len(eps) == 100}
        marker.write_text(json.dumps(verdict))
        if not verdict["accepted"]:
            raise SystemExit(f"policy not accepted: the oracle succeeds on {wins}/{len(eps)} clean validation "
                             f"episodes (target {ACCEPT_ORACLE}/100); change the policy and say why (issue 33 item 4)")
    return check


def plan(family: str, runs: Path) -> list[Step]:
    """Every step for one environment, in order."""
    r = RECIPES[family]
    env, f = f"uno_gym/{family}-v0", family.lower()
    data, out = f"data/{f}", runs / f
    weights, policy = ROOT / "uno_gym" / "weights" / f, ROOT / "agents" / "weights" / f
    steps = [Step(f"{f}:collect-{split}", f"{out}/done/collect-{split}",
                  argv=("perception", "collect", env, "--out", data, "--frames", str(n), "--split", split, "--seed", "0"))
             for split, n in r.frames.items()]
    collected = tuple(s.name for s in steps)
    for seed in SEEDS:
        train = ("perception", "train", env, "--data", data, "--out", f"{out}/seed{seed}", "--seed", str(seed),
                 "--epochs", str(r.epochs), "--tempnet-epochs", "4", "--batch-size", "16", "--threads", "1")
        if r.max_train_frames:
            train += ("--max-train-frames", str(r.max_train_frames))
        steps.append(Step(f"{f}:train-seed{seed}", f"{out}/seed{seed}/manifest.json", collected, train))
        steps.append(Step(f"{f}:eval-seed{seed}", f"{out}/seed{seed}/eval/results.json", (f"{f}:train-seed{seed}",),
                          ("perception", "eval", env, "--data", data, "--weights", f"{out}/seed{seed}",
                           "--out", f"{out}/seed{seed}/eval")))
    installed = out / "installed_weights.json"
    steps.append(Step(f"{f}:install-weights", str(installed), (f"{f}:train-seed0",),
                      action=_install_folder(out / "seed0", weights, installed)))
    steps.append(Step(f"{f}:dagger", f"{out}/dagger/policy.zip", (f"{f}:install-weights", APPLY_TOLERANCE),
                      ("policy", "dagger", env, "--out", f"{out}/dagger",
                       *(("--init-policy", f"agents/weights/{f}/policy.zip") if r.warm_start else ()), *r.dagger)))
    installed_policy = out / "installed_policy.json"
    steps.append(Step(f"{f}:install-policy", str(installed_policy), (f"{f}:dagger",),
                      action=_install_policy(out / "dagger", policy, installed_policy)))
    steps.append(Step(f"{f}:acceptance-episodes", f"{out}/acceptance/results.json", (f"{f}:install-policy",),
                      ("evaluate", env, "--front-ends", "oracle", "--conditions", "fog_0", "--seeds", "500-599",
                       "--no-video", "--out", f"{out}/acceptance")))
    accepted = out / "acceptance.json"
    steps.append(Step(f"{f}:accept", str(accepted), (f"{f}:acceptance-episodes",),
                      action=_accept(out / "acceptance", accepted)))
    refits = [("calibrate-loop", ("calibrate", "loop", env, "--data", data, "--out", str(weights.relative_to(ROOT)))),
              ("calibrate-consistency", ("calibrate", "consistency", env, "--out", str(weights.relative_to(ROOT)))),
              ("calibrate-link-gd", ("calibrate", "link", env, "--out", str(weights.relative_to(ROOT)))),
              ("calibrate-link-gdc", ("calibrate", "link", env, "--front-end", "uno++-gdc", "--out",
                                      str(weights.relative_to(ROOT)))),
              ("calibrate-local", ("calibrate", "local", env, "--data", data, "--out", str(weights.relative_to(ROOT))))]
    previous = f"{f}:accept"
    for name, argv in refits:
        steps.append(Step(f"{f}:{name}", f"{out}/done/{name}", (previous,), argv))
        previous = f"{f}:{name}"
    shipped_eval = f"{out}/shipped_eval"  # the installed seed-0 networks with every refit: every front-end
    steps.append(Step(f"{f}:eval-shipped", f"{shipped_eval}/results.json", (previous,),
                      ("perception", "eval", env, "--data", data, "--weights", str(weights.relative_to(ROOT)),
                       "--out", shipped_eval)))
    steps.append(Step(f"{f}:spread", f"{shipped_eval}/spread.json",
                      (f"{f}:eval-shipped", *(f"{f}:eval-seed{s}" for s in SEEDS[1:])),
                      ("perception", "report", shipped_eval, "--seed-runs",
                       ",".join(f"{out}/seed{s}/eval" for s in SEEDS[1:]))))
    tables = out / "installed_tables.json"
    steps.append(Step(f"{f}:install-tables", str(tables), (f"{f}:spread",),
                      action=_install_folder(ROOT / shipped_eval, ROOT / "docs" / "results" / "perception" / f,
                                             ROOT / tables)))
    return steps


SWEEP_SEED0 = "tie-sweep-seed0"
APPLY_TOLERANCE = "apply-tie-tolerance"


def _apply_tolerance(sweep: Path, families: list[str], marker: Path) -> Callable[[], None]:
    """Declared rule 1's last clause: the sweep repeated on the seed-0 networks; if its pick differs from the
    tolerance they were trained with, the installed networks run with the new pick (their manifests record it)."""
    def apply() -> None:
        pick = [float(v) for v in json.loads(sweep.read_text())["choice"]["tolerance"]]
        changed = {}
        for fam in families:
            manifest_file = ROOT / "uno_gym" / "weights" / fam.lower() / "manifest.json"
            manifest = json.loads(manifest_file.read_text())
            trained = manifest["model_config"].get("tie_tolerance")
            if trained != pick:
                manifest["model_config"]["tie_tolerance"] = pick
                manifest["tie_tolerance_note"] = (f"trained with {trained}; the sweep repeated on these networks "
                                                  f"picked {pick} ({sweep.name}), which they run with")
                manifest_file.write_text(json.dumps(manifest, indent=2) + "\n")
                changed[fam] = {"trained": trained, "runs_with": pick}
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"pick": pick, "changed": changed}))
    return apply


def shared_steps(families: list[str], runs: Path) -> list[Step]:
    """The steps over every environment at once: the tie-tolerance sweep repeated on the installed seed-0 networks
    (declared rule 1) and its pick applied, before any policy is trained on their maps."""
    sweep = runs / "tie_tolerance_sweep_seed0.json"
    envs = ",".join(f"uno_gym/{fam}-v0" for fam in families)
    return [Step(SWEEP_SEED0, f"{runs}/done/{SWEEP_SEED0}", tuple(f"{fam.lower()}:install-weights" for fam in families),
                 ("benchmarks/tie_tolerance_sweep.py", "--data", "data", "--envs", envs, "--out", str(sweep)),
                 script=True),
            Step(APPLY_TOLERANCE, f"{runs}/tie_tolerance_applied.json", (SWEEP_SEED0,),
                 action=_apply_tolerance(ROOT / sweep, families, ROOT / runs / "tie_tolerance_applied.json"))]


def ordered(families: list[str], runs: Path) -> list[Step]:
    """Every step of the plan, each after what it needs, in the order a free job takes them: the shipped chain
    (data, seed 0, the sweep, the policy, the refits) first, the variance seeds 1-2 where a job is spare (they feed
    only the spread, so they never hold up the chain), then the spread and the tables."""
    per = [s for fam in families for s in plan(fam, runs)]
    def phase(step: Step) -> int:
        kind = step.name.split(":")[1]
        return 0 if kind in _UP_TO_INSTALL else 2 if kind in _VARIANCE else 3 if kind in _REPORT else 1
    shared = shared_steps(families, runs)
    return [*(s for s in per if phase(s) == 0), *shared, *sorted((s for s in per if phase(s) > 0), key=phase)]


_UP_TO_INSTALL = ("collect-train", "collect-val", "collect-test", "train-seed0", "eval-seed0", "install-weights")
"""Per-environment steps listed before the shared ones (the rest need the tolerance applied, or come after it)."""
_VARIANCE = tuple(f"{k}-seed{s}" for s in SEEDS[1:] for k in ("train", "eval"))
"""The training-variance seeds: listed after the shipped chain, so a free job takes them only when it has none."""
_REPORT = ("spread", "install-tables")
"""The last steps: they need every seed's evaluation."""


def check_tie_tolerance(sweep: Path = ROOT / "docs" / "results" / "determinism" / "tie_tolerance_sweep.json") -> str | None:
    """Why training may not start yet (None: it may): the networks train with the pooling tie tolerance the declared
    rule picked (``benchmarks/tie_tolerance_sweep.py``), so the sweep must be finished and its pick in force."""
    from uno_gym.models import switches

    if not sweep.is_file() or "choice" not in json.loads(sweep.read_text()):
        return f"the tie-tolerance sweep has not finished ({sweep}); run benchmarks/tie_tolerance_sweep.py first"
    picked = tuple(json.loads(sweep.read_text())["choice"]["tolerance"])
    if tuple(switches.TIE_TOLERANCE) != picked:
        return (f"uno_gym.models.switches.TIE_TOLERANCE is {switches.TIE_TOLERANCE}, the sweep picked {picked}: set it "
                "before training")
    return None


def _done(step: Step) -> bool:
    return (ROOT / step.product).exists()


def _run(step: Step, logs: Path) -> subprocess.Popen | None:
    """Start ``step`` (a subprocess for a command; an action runs at once and returns None)."""
    if step.action is not None:
        step.action()
        return None
    logs.mkdir(parents=True, exist_ok=True)
    log = open(logs / f"{step.name.replace(':', '_')}.log", "a")
    exe = [sys.executable] if step.script else [shutil.which("uno-gym") or "uno-gym"]
    return subprocess.Popen([*exe, *step.argv], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=checkout_env())


def checkout_env() -> dict[str, str]:
    """The environment of every step: this checkout first on ``PYTHONPATH``, so that a worktree's run imports the
    worktree's code even where ``uno-gym`` is an editable install of another checkout (work there cannot leak in)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def check_isolation() -> str | None:
    """Why the steps would not run this checkout's code (None: they would), asked of a fresh interpreter from ``/``."""
    exe = shutil.which("uno-gym")
    if exe is None:
        return "uno-gym is not installed: pip install -e . in this checkout first"
    probe = subprocess.run([sys.executable, "-c", "import uno_gym; print(uno_gym.__file__)"], cwd="/",
                           env=checkout_env(), capture_output=True, text=True)
    where = Path(probe.stdout.strip() or "?").resolve()
    if probe.returncode != 0 or ROOT not in where.parents:
        return f"the steps would import uno_gym from {where}, not from this checkout {ROOT}"
    return None


def _mark(step: Step) -> None:
    """Steps without a file of their own (the in-place refits) record that they finished."""
    if "/done/" in step.product:
        path = ROOT / step.product
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(step.command + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="Drive,Navigate", help=f"comma-separated, of {list(RECIPES)}")
    p.add_argument("--runs", default="runs/retrain", help="folder of the runs (relative to the checkout)")
    p.add_argument("--jobs", type=int, default=2, help="steps run at once (one core each)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and what is done, run nothing")
    args = p.parse_args(argv)
    families = [e.strip() for e in args.envs.split(",") if e.strip()]
    bad = [e for e in families if e not in RECIPES]
    if bad:
        raise ValueError(f"unknown environment(s) {bad}; valid: {list(RECIPES)}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be positive, got {args.jobs}")
    steps = ordered(families, Path(args.runs))
    tolerance_problem = check_tie_tolerance() or check_isolation()
    if args.dry_run:
        if tolerance_problem:
            print(f"before running: {tolerance_problem}")
        for s in steps:
            print(f"{'done ' if _done(s) else 'to do'} {s.name}: {s.command}")
        return 0
    if tolerance_problem:
        raise SystemExit(tolerance_problem)
    logs = ROOT / args.runs / "logs"
    running: dict[str, subprocess.Popen] = {}
    finished = {s.name for s in steps if _done(s)}
    while len(finished) < len(steps):
        for name, proc in list(running.items()):
            if proc.poll() is not None:
                del running[name]
                if proc.returncode != 0:
                    print(f"step {name} failed (exit {proc.returncode}); see {logs}", file=sys.stderr)
                    return proc.returncode
                step = next(s for s in steps if s.name == name)
                _mark(step)
                finished.add(name)
                print(f"done {name}", flush=True)
        ready = [s for s in steps if s.name not in finished and s.name not in running
                 and all(a in finished for a in s.after)]
        for step in ready[: max(0, args.jobs - len(running))]:
            print(f"start {step.name}: {step.command}", flush=True)
            proc = _run(step, logs)
            if proc is None:
                finished.add(step.name)
                print(f"done {step.name}", flush=True)
            else:
                running[step.name] = proc
        if not running and not ready:
            print("nothing can run: a step's inputs are missing", file=sys.stderr)
            return 1
        time.sleep(2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
