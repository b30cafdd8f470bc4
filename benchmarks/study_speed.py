"""Episodes per second of the robustness study: the naive loop, the old lockstep engine and the new engine.

In one run, on the same small grid (default 3 conditions x 3 front-ends x N episodes, the same seeds):
(i) the naive loop a user would write: ``gym.make`` + ``PerceptionObservation`` + ``policy.predict``, one
episode after another in one process; (ii) the previous engine (lockstep ``AsyncVectorEnv`` sub-envs,
perception batched in the main process; from git, if ``--old-commit`` is given); (iii) the new engine
(episode queue on ``--workers`` processes, each with env + front-end + policy, reused pairs run once).
Prints episodes/s of each (episodes delivered, reused ones included, and episodes simulated) and the ratios.

Run: ``python benchmarks/study_speed.py [--episodes 2 --max-steps 80 --workers 2 --old-commit ca07a06~1]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

CONDITIONS = ("fog_0", "snow", "depth_shot_noise")
FRONT_ENDS = ("oracle", "rgb", "uno++")


def naive(env_id: str, episodes: int, seed: int, env_kwargs: dict) -> int:
    """The loop a user would write; returns the number of episodes simulated."""
    import gymnasium as gym
    import torch

    import uno_gym  # noqa: F401
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.agents.study.run import policy_path
    from uno_gym.wrappers import PerceptionObservation

    torch.set_num_threads(1)
    policy = load_policy(policy_path(env_id))
    n = 0
    for cond in CONDITIONS:
        for fe in FRONT_ENDS:
            env = PerceptionObservation(gym.make(env_id, **env_kwargs), fe, (32, 32))
            for k in range(episodes):
                obs, _ = env.reset(seed=seed + k, options={"condition": cond})
                done = False
                while not done:
                    action, _ = policy.predict(obs, deterministic=True)
                    obs, _, term, trunc, _ = env.step(action)
                    done = term or trunc
                n += 1
            env.close()
    return n


def old_engine(commit: str, env_id: str, episodes: int, workers: int, env_kwargs: dict, out: Path) -> int:
    """The previous ``agents/evaluate.py`` (from git), loaded as a module; returns episodes simulated."""
    src = subprocess.run(["git", "show", f"{commit}:agents/evaluate.py"], capture_output=True, text=True, check=True).stdout
    src = src.replace("from .stats import", "from uno_gym.agents.study.stats import").replace(
        "from .policy import", "from uno_gym.agents.policy.load import")
    (out / "old_evaluate.py").write_text(src)
    sys.path.insert(0, str(out))  # importable by name, also in the forkserver workers (they get sys.path)
    mod = importlib.import_module("old_evaluate")
    cfg = mod.EvalConfig(env_id=env_id, episodes=episodes, conditions=CONDITIONS, front_ends=FRONT_ENDS, n_envs=workers,
                         env_kwargs=env_kwargs, video=False)
    from uno_gym.agents.study.run import policy_path

    res = mod.run_study(cfg, out / "old", policy_path(env_id), progress=False)
    return sum(p["episodes"] for p in res["pairs"].values())


def new_engine(env_id: str, episodes: int, workers: int, env_kwargs: dict, out: Path) -> tuple[int, int]:
    """The engine; returns (episodes delivered, episodes simulated)."""
    from uno_gym.agents.study.run import EvalConfig, run_study

    cfg = EvalConfig(env_id=env_id, episodes=episodes, conditions=CONDITIONS, front_ends=FRONT_ENDS, workers=workers,
                     env_kwargs=env_kwargs, video=False)
    res = run_study(cfg, out / "new", progress=False)
    return sum(p["n_episodes"] for p in res["pairs"].values()), res["run"]["episodes_run"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="uno_gym/Drive-v0")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per pair")
    ap.add_argument("--max-steps", type=int, default=0, help="cap episode length (0: the env's own limit)")
    ap.add_argument("--workers", type=int, default=0, help="engine workers (0: all cores)")
    ap.add_argument("--old-commit", default=None, help="git commit of the previous engine to compare (optional)")
    args = ap.parse_args()
    from uno_gym.agents.study.engine import default_workers

    workers = args.workers or default_workers()
    kw = {"max_episode_steps": args.max_steps} if args.max_steps else {}
    print(f"{args.env}: {len(CONDITIONS)} conditions x {len(FRONT_ENDS)} front-ends x {args.episodes} episodes, "
          f"{workers} workers, {os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        t = time.perf_counter()
        n = naive(args.env, args.episodes, 1000, kw)
        rows["naive loop"] = (n, n, time.perf_counter() - t)
        print(f"naive loop: {rows['naive loop'][2]:.1f} s", flush=True)
        if args.old_commit:
            t = time.perf_counter()
            n = old_engine(args.old_commit, args.env, args.episodes, workers, kw, out)
            rows["old engine"] = (n, n, time.perf_counter() - t)
            print(f"old engine: {rows['old engine'][2]:.1f} s", flush=True)
        t = time.perf_counter()
        delivered, simulated = new_engine(args.env, args.episodes, workers, kw, out)
        rows["new engine"] = (delivered, simulated, time.perf_counter() - t)
    base = rows["naive loop"][0] / rows["naive loop"][2]
    print(f"{'':>11} | {'episodes':>8} | {'simulated':>9} | {'seconds':>8} | {'episodes/s':>10} | {'x naive':>7}")
    for name, (d, s, sec) in rows.items():
        print(f"{name:>11} | {d:>8} | {s:>9} | {sec:>8.1f} | {d / sec:>10.3f} | {d / sec / base:>6.2f}x")
    if "old engine" in rows:
        o, nn = rows["old engine"], rows["new engine"]
        print(f"new / old engine: {(nn[0] / nn[2]) / (o[0] / o[2]):.2f}x episodes/s")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
