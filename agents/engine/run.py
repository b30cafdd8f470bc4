"""Robustness episodes: the shipped policy driven by each perception front-end under each condition.

Every (condition, front-end) pair runs the same episode seeds (seed + k), so scenes and sensor noise are
identical across front-ends and only perception differs. Episodes run on a pool of workers (``--workers``,
default all cores; ``--backend ray`` for a cluster) and are logged one by one, so rerunning the same command
continues a killed run (``--no-resume`` starts over). Reports success rate with 95% Wilson intervals,
collision rate, mean return and mean deviation ratio per expert; writes Markdown, CSV and JSON, a plot of
success per condition and front-end, and (``--video``) a side-by-side GIF of one episode per front-end. The terminal gets a
short summary (the success table and where the report is); the full report is ``results.md``.

The default run is the main job, a quick look: the project's ``uno++-gdc``, the paper's ``uno++``, the learned
fusions, the single experts and the oracle, clean and under two faults of each sensor, on two seeds (small
enough for a laptop; what it costs: ``benchmarks/study_speed.py``). Full study:
``uno-gym evaluate uno_gym/Drive-v0 --seeds 1000-1029 --conditions all --front-ends all``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.agents.engine.backends import BACKENDS, default_workers, run_tasks
from uno_gym.agents.engine.plan import plan
from uno_gym.agents.engine.store import EpisodeLog, OutputLock, assemble
from uno_gym.agents.engine.video import VIDEO_CONDITION, record_video
from uno_gym.agents.engine.worker import WorkerSpec
from uno_gym.catalog import ORACLE
from uno_gym.intervals import wilson_interval
from uno_gym.options import add_env, add_out, add_resume, add_seeds, add_weights, comma_list
from uno_gym.plugins import loaded_modules, plugin_hashes, recorded_refs
from uno_gym.provenance import (
    config_hash,
    environment,
    environment_differences,
    git_state,
    short_file_hash,
    source_root,
    write_json_atomic,
)

__all__ = ["EvalConfig", "VIDEO_CONDITION", "record_video", "run_study", "summarize", "validate"]

STUDY_SCHEDULES: tuple[str, ...] = ("fog_rolling_in", "rgb_camera_failing")
"""Mid-episode schedules evaluated after the paper grid."""
DEFAULT_CONDITIONS: tuple[str, ...] = ("fog_0", "snow", "blackout", "depth_shot_noise", "depth_impulse_noise")
"""The main job's conditions: clean, two RGB faults and two depth faults (out of distribution);
``--conditions all`` runs the whole grid."""
DEFAULT_FRONT_ENDS: tuple[str, ...] = (ORACLE, "uno++-gdc", catalog.HEADLINE, "ssma", "fusenet", "rgb", "depth")
"""The main job's front-ends: the oracle, the project's method, the paper's UNO++, the learned fusions (SSMA, FuseNet)
and the single experts; ``--front-ends all`` adds every other one (the paper's grid of rule fusions included)."""


@dataclass
class EvalConfig:
    """What the robustness study runs (saved next to its results)."""

    env_id: str = "uno_gym/Drive-v0"
    """Environment id."""
    episodes: int = 2
    """Episodes per (condition, front-end); the full study uses at least 30."""
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS
    """Condition or schedule names."""
    front_ends: tuple[str, ...] = DEFAULT_FRONT_ENDS
    """Perception front-ends (each drives the same policy)."""
    seed: int = catalog.seed_block("development_study").start
    """Base episode seed, shared by every front-end: episode k has seed + k."""
    workers: int = 0
    """Worker processes (0: all cores); results do not depend on it."""
    semantic_size: int = 32
    """Side of the semantic map fed to the policy."""
    video: bool = False
    """Write the side-by-side GIF (``--video``; it runs one more episode per front-end, in one process)."""
    video_steps: int = 80
    """Length cap of the GIF episode."""
    env_kwargs: dict = field(default_factory=dict)
    """Extra ``gym.make`` arguments (e.g. a smaller frame for quick tests)."""
    weights: str | None = None
    """Perception weights directory (None: the shipped weights of the environment)."""
    perception_backend: str = "auto"
    """How learned front-ends run (``load_front_end(backend=...)``): ``"auto"`` the fast path (ONNX Runtime),
    ``"eager"`` the torch modules as trained. The closed loop amplifies their float differences (≤ 5e-6 in
    probabilities) into different episodes, so a study joined to one run before the fast path uses ``eager``."""


def policy_path(env_id: str) -> Path:
    """Where the shipped policy for ``env_id`` lives."""
    return catalog.env_entry(env_id).policy_file


def validate(cfg: EvalConfig) -> None:
    """Fail fast, before any episode runs, on unknown environments, front-ends or conditions."""
    if cfg.env_id not in catalog.ENV_IDS:
        raise ValueError(f"unknown environment {cfg.env_id!r}; valid: {list(catalog.ENV_IDS)}")
    bad = [f for f in cfg.front_ends if f not in catalog.front_ends()]
    if bad:
        raise ValueError(f"unknown front-end(s) {bad}; valid: {list(catalog.front_ends())}")
    for name in cfg.conditions:
        cond_lib.check_name(name)
    if cfg.episodes < 1 or cfg.workers < 0:
        raise ValueError(f"episodes must be positive and workers non-negative, got {cfg.episodes}, {cfg.workers}")
    from uno_gym.models.inference import BACKENDS as PERCEPTION_BACKENDS

    if cfg.perception_backend not in PERCEPTION_BACKENDS:
        raise ValueError(f"unknown perception backend {cfg.perception_backend!r}; valid: {list(PERCEPTION_BACKENDS)}")


RUN_ONLY_FIELDS = ("workers", "video", "video_steps")
"""Config fields that change how a run goes, not its results: left out of the config hash."""


def study_config(cfg: EvalConfig, policy_file: Path, plugins: tuple[str, ...] | None = None,
                 protocol: dict | None = None) -> dict:
    """What decides the results (hashed for ``--resume``): the config less run-only fields, plus the policy's hash;
    with plugins loaded (``plugins``, default ``loaded_modules()``) the SHA-256 of each one's source file
    (``plugins_sha256``, so an edited plugin never resumes into its old episodes); for a protocol's run the
    ``protocol`` it runs (its file's ``sha256`` and ``frozen_commit``). The code's git state is recorded with the
    results, not hashed: a plain study resumes across commits."""
    out = {k: v for k, v in asdict(cfg).items() if k not in RUN_ONLY_FIELDS}
    out["conditions"], out["front_ends"] = list(cfg.conditions), list(cfg.front_ends)
    out["policy_sha256"] = short_file_hash(policy_file)
    plugins = loaded_modules() if plugins is None else tuple(plugins)
    if plugins:  # absent without plugins: the hashes of plugin-free runs are unchanged
        out["plugins_sha256"] = plugin_hashes(plugins)
    if protocol is not None:
        out["protocol"] = {"sha256": protocol["sha256"], "frozen_commit": protocol["frozen_commit"]}
    return out


def summarize(episodes: list[dict]) -> dict:
    """Success rate (+ Wilson 95%), collision rate, mean return/steps and mean deviation per expert."""
    n = len(episodes)
    s = sum(e["success"] for e in episodes)
    lo, hi = wilson_interval(s, n)
    dev: dict[str, list[float]] = {}
    for e in episodes:
        for k, v in e["deviation"].items():
            dev.setdefault(k, []).append(v)
    mean_steps = float(np.mean([e["steps"] for e in episodes])) if n else float("nan")
    return {
        "n_episodes": n, "success_rate": s / n if n else float("nan"), "success_ci95": [lo, hi],
        "collision_rate": sum(e["collision"] for e in episodes) / n if n else float("nan"),
        "mean_return": float(np.mean([e["return"] for e in episodes])) if n else float("nan"),
        "mean_steps": mean_steps, "mean_length": mean_steps,
        "mean_deviation": {k: float(np.mean(v)) for k, v in dev.items()},
    }


def study_environment(cfg: EvalConfig) -> dict:
    """What decides the episodes' floats besides the config: versions, CPU, the resolved perception backend and
    the workers' thread count (one each, ``worker.py``)."""
    import torch

    from uno_gym.models.inference import resolve_backend

    return environment(resolve_backend(cfg.perception_backend, torch.device("cpu")), threads=1)


def _open_log(out: Path, study: dict, digest: str, resume: bool, env: dict) -> tuple[EpisodeLog, dict]:
    """The run's episode log and its finished episodes; refuses to resume under a different config or under
    different versions, CPU, perception backend or threads (the episodes would mix two arithmetics)."""
    log, meta_path = EpisodeLog(out / "episodes.jsonl"), out / "run.json"
    if resume and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("config_hash") != digest:
            old = meta.get("config", {})
            diff = sorted(k for k in set(old) | set(study) if old.get(k) != study.get(k))
            shown = "".join(f"; {k}: recorded {old.get(k)!r}, now {study.get(k)!r}" for k in diff
                            if k in ("protocol", "plugins_sha256"))
            raise ValueError(f"--resume: {out} holds a run with a different config (differs in {diff}){shown}; "
                             "use another --out, or rerun with --no-resume to start over")
        differs = environment_differences(meta.get("environment"), env)
        if differs:
            raise ValueError(f"--resume: {out} was run under another environment ({'; '.join(differs)}); its "
                             "episodes would not pair with new ones. Resume on the recorded one, or use another "
                             "--out / --no-resume")
        return log, log.load()
    log.reset()
    write_json_atomic(meta_path, {"config_hash": digest, "config": study, "environment": env})
    return log, {}


def _results(cfg: EvalConfig, study: dict, digest: str, policy_file: Path, records, reuse) -> dict:
    pairs = assemble(records, cfg.conditions, cfg.front_ends, reuse, summarize)
    return {"config": {**asdict(cfg), "conditions": list(cfg.conditions), "front_ends": list(cfg.front_ends)},
            "config_hash": digest, "policy": str(policy_file), "policy_sha256": study["policy_sha256"],
            "reused": {f"{c}|{fe}": src for (c, fe), src in reuse.items()}, "pairs": pairs}


def run_study(cfg: EvalConfig, out_dir: str | Path, policy_file: str | Path | None = None, progress: bool = True,
              resume: bool = False, backend: str = "local", ray_address: str | None = None,
              protocol: dict | None = None) -> dict:
    """The whole study: every episode (resumable), then tables, plot and video in ``out_dir``; returns the results.

    The results record the code's git state (``"git"``: ``provenance.git_state`` of the source root, the run's own
    ``out_dir`` left out), taken before any episode. ``protocol`` (``endpoints.protocol_record``'s ``sha256`` and
    ``frozen_commit``), given by a protocol's run, enters the resume config: a resumed run of another protocol file
    or frozen commit is refused."""
    validate(cfg)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")
    policy_file = Path(policy_file) if policy_file else policy_path(cfg.env_id)
    if not policy_file.exists():
        raise ValueError(f"no policy at {policy_file}; train one with `uno-gym policy train` or pass --policy")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        return _run_study_locked(cfg, out, policy_file, progress, resume, backend, ray_address, protocol)


def _run_study_locked(cfg: EvalConfig, out: Path, policy_file: Path, progress: bool, resume: bool, backend: str,
                      ray_address: str | None, protocol: dict | None = None) -> dict:
    """``run_study`` once it holds ``out``'s lock."""
    code = git_state(source_root(), exclude=(out,))
    study = study_config(cfg, policy_file, protocol=protocol)
    digest = config_hash(study)
    env = study_environment(cfg)
    log, done = _open_log(out, study, digest, resume, env)
    base_fog = float(cfg.env_kwargs.get("fog", 0.0))
    tasks, reuse = plan(cfg.conditions, cfg.front_ends, cfg.episodes, cfg.seed, base_fog)
    wanted = {t.key for t in tasks}
    records = {k: r for k, r in done.items() if k in wanted}
    todo = [t for t in tasks if t.key not in records]
    spec = WorkerSpec(cfg.env_id, str(policy_file), dict(cfg.env_kwargs), cfg.semantic_size, cfg.weights,
                      plugins=loaded_modules(), perception_backend=cfg.perception_backend)
    workers = cfg.workers or default_workers()
    t0 = last_write = time.time()
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="episode", desc="evaluate",
               disable=not progress)
    episodes = run_tasks(spec, todo, workers, backend, ray_address)
    try:
        for rec in episodes:
            log.append(rec)
            records[(rec["condition"], rec["front_end"], rec["seed"])] = rec
            bar.update(1)
            bar.set_postfix(condition=rec["condition"], front_end=rec["front_end"])
            if time.time() - last_write > 30:  # a readable partial results.json (the log is the durable record)
                write_json_atomic(out / "results.json",
                                         _results(cfg, study, digest, policy_file, records.values(), reuse))
                last_write = time.time()
    except KeyboardInterrupt:  # Ctrl-C / SIGINT: stop the workers now; the log holds every finished episode
        episodes.close()
        bar.close()
        print(f"\ninterrupted: {len(records)} of {len(tasks)} episodes logged in {log.path}; rerun with --resume "
              "to finish", file=sys.stderr, flush=True)
        raise
    finally:
        episodes.close()  # closed early (an error): the backend stops its workers
        bar.close()
    results = _results(cfg, study, digest, policy_file, records.values(), reuse)
    results["run"] = {"seconds": round(time.time() - t0, 1), "workers": workers, "backend": backend,
                      "episodes_run": len(todo), "episodes_resumed": len(tasks) - len(todo),
                      "episodes_reused": sum(p["n_episodes"] for p in results["pairs"].values() if p["reused_from"])}
    results["seconds"] = results["run"]["seconds"]
    results["environment"] = env
    results["git"] = code
    if spec.plugins:  # so `uno-gym study report` imports them again (paths under the working directory kept relative)
        results["plugins"] = recorded_refs(spec.plugins)
    write_json_atomic(out / "results.json", results)
    from uno_gym.agents.report.report import write_report

    write_report(results, out)
    if cfg.video:
        _video(cfg, policy_file, out / "episode.gif")
    return results


def _video(cfg: EvalConfig, policy_file: Path, path: Path) -> None:
    """The side-by-side GIF, in this process (after the workers are gone)."""
    import gymnasium as gym
    import torch

    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception import load_front_end
    from uno_gym.perception.frontend import OracleFrontEnd

    torch.set_num_threads(1)
    env_short = catalog.env_family(cfg.env_id)
    probe = gym.make(cfg.env_id)
    num_classes = len(probe.unwrapped.class_names)
    probe.close()
    front_ends = {f: OracleFrontEnd(num_classes) if f == ORACLE else load_front_end(f, env=env_short, weights=cfg.weights,
                                                                                   backend=cfg.perception_backend)
                  for f in cfg.front_ends}
    record_video(cfg, load_policy(policy_file), front_ends, path)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_env(p)
    p.add_argument("--conditions", default=",".join(DEFAULT_CONDITIONS),
                   help="comma-separated conditions/schedules, or 'all' (paper grid + schedules)")
    p.add_argument("--front-ends", default=",".join(DEFAULT_FRONT_ENDS),
                   help="comma-separated front-ends (plugins included), or 'all'")
    add_seeds(p, range(EvalConfig.seed, EvalConfig.seed + EvalConfig.episodes),
              "episode seeds A-B (inclusive): one episode per seed and (condition, front-end)")
    p.add_argument("--workers", type=int, default=EvalConfig.workers, help="worker processes (0: all cores)")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local multiprocessing, or ray (pip install 'uno-gym[ray]')")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local Ray)")
    add_resume(p, "skip episodes already logged in --out (same config only; --no-resume starts over)")
    p.add_argument("--policy", default=None, help="policy zip (default: the shipped one)")
    add_out(p, "results directory (default results/evaluate/<env>)")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=EvalConfig.video,
                   help="also write the side-by-side GIF episode.gif (one more episode per front-end)")
    add_weights(p)
    p.add_argument("--perception-backend", default=EvalConfig.perception_backend,
                   choices=("auto", "eager", "onnxruntime", "torch"),
                   help="how learned front-ends run: auto (fast path) or eager (the torch modules as trained)")


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """EvalConfig from CLI arguments (validated)."""
    cfg = EvalConfig(env_id=args.env_id, episodes=len(args.seeds),
                     conditions=comma_list(args.conditions, (*cond_lib.names(), *STUDY_SCHEDULES)),
                     front_ends=comma_list(args.front_ends, catalog.all_study_front_ends()), seed=args.seeds.start,
                     workers=args.workers,
                     video=args.video, weights=args.weights, perception_backend=args.perception_backend)
    validate(cfg)
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    out = Path(args.out or f"results/evaluate/{cfg.env_id.split('/')[-1]}")
    try:
        results = run_study(cfg, out, args.policy, resume=args.resume, backend=args.backend,
                            ray_address=args.ray_address)
    except KeyboardInterrupt:  # already reported by the run loop; no traceback
        import gc

        gc.freeze()  # exit at once: spares the interpreter's final collections over torch's/SB3's many objects
        return 130
    print_summary(out)
    return 0 if results["pairs"] else 1


def print_summary(out: Path) -> None:
    """The study's short summary (``report.summary_lines``: at most 40 lines) from the results.json the report
    wrote; the full report stays in ``out/results.md``."""
    from uno_gym.agents.report.report import summary_lines

    try:
        report = json.loads((out / "results.json").read_text())
    except (OSError, ValueError) as err:
        print(f"no summary ({err}); the episodes are in {out / 'episodes.jsonl'}", file=sys.stderr)
        return
    print("\n".join(summary_lines(report, out)))
