"""Episodes per second of the robustness study: the naive loop a user would write against the study engine.

In one run, on the same grid and the same seeds: (i) the naive loop: ``gym.make`` + ``PerceptionObservation`` +
``policy.predict``, one episode after another in one process, every (condition, front-end, seed) simulated;
(ii) the engine (``uno-gym evaluate``): an episode queue on ``--workers`` processes, each holding env +
front-end + policy, pairs whose input does not depend on the condition run once (``reused``), the oracle
without RGB-D and learned front-ends without the ground-truth pass. Prints episodes/s (episodes delivered,
reused ones included) and the ratio; with ``--check`` also that both produced the same episodes.

Run: ``python benchmarks/study_speed.py [--episodes 1 --max-steps 120 --workers 2 --conditions default]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def naive(env_id: str, conditions, front_ends, episodes: int, seed: int, env_kwargs: dict) -> dict:
    """The loop a user would write; returns {(condition, front-end, seed): (success, steps, return)}."""
    import gymnasium as gym
    import torch

    import uno_gym  # noqa: F401
    from uno_gym.agents.engine.run import policy_path
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.wrappers import PerceptionObservation

    torch.set_num_threads(1)
    policy = load_policy(policy_path(env_id))
    out = {}
    for fe in front_ends:
        env = PerceptionObservation(gym.make(env_id, **env_kwargs), fe, (32, 32))
        for cond in conditions:
            for k in range(episodes):
                obs, _ = env.reset(seed=seed + k, options={"condition": cond})
                ret, steps, info = 0.0, 0, {}
                while True:
                    action, _ = policy.predict(obs, deterministic=True)
                    obs, reward, term, trunc, info = env.step(action)
                    ret, steps = ret + float(reward), steps + 1
                    if term or trunc:
                        break
                out[(cond, fe, seed + k)] = (bool(info.get("is_success", False)), steps, round(ret, 6))
        env.close()
    return out


def engine(env_id: str, conditions, front_ends, episodes: int, seed: int, workers: int, env_kwargs: dict,
           out: Path) -> tuple[dict, dict]:
    """The study engine; returns (episodes keyed like ``naive``, the run record)."""
    from uno_gym.agents.engine.run import EvalConfig, run_study

    cfg = EvalConfig(env_id=env_id, episodes=episodes, conditions=tuple(conditions), front_ends=tuple(front_ends),
                     seed=seed, workers=workers, env_kwargs=env_kwargs, video=False)
    res = run_study(cfg, out, progress=False)
    eps = {(e["condition"], e["front_end"], e["seed"]): (e["success"], e["steps"], round(e["return"], 6))
           for p in res["pairs"].values() for e in p["episodes"]}
    return eps, res["run"]


def main() -> None:
    from uno_gym import catalog
    from uno_gym.agents.engine.backends import default_workers
    from uno_gym.agents.engine.run import DEFAULT_CONDITIONS, STUDY_SCHEDULES
    from uno_gym.conditions import names
    from uno_gym.options import comma_list

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="uno_gym/Drive-v0")
    ap.add_argument("--episodes", type=int, default=1, help="episodes per pair")
    ap.add_argument("--max-steps", type=int, default=120, help="cap episode length (0: the env's own limit)")
    ap.add_argument("--workers", type=int, default=0, help="engine workers (0: all cores)")
    ap.add_argument("--conditions", default="default", help="'default' (the main job's 7), 'all' (14) or a comma list")
    ap.add_argument("--front-ends", default="all", help="'all' (11) or a comma list")
    ap.add_argument("--seed", type=int, default=catalog.seed_block("development_study").start)
    ap.add_argument("--check", action="store_true", help="also check that both ran the same episodes")
    args = ap.parse_args()
    conditions = DEFAULT_CONDITIONS if args.conditions == "default" else comma_list(
        args.conditions, (*names(), *STUDY_SCHEDULES))
    front_ends = comma_list(args.front_ends, catalog.all_study_front_ends())
    workers = args.workers or default_workers()
    kw = {"max_episode_steps": args.max_steps} if args.max_steps else {}
    print(f"{args.env}: {len(conditions)} conditions x {len(front_ends)} front-ends x {args.episodes} episodes "
          f"(max {args.max_steps or 'env'} steps), engine on {workers} workers, {os.cpu_count()} CPUs, "
          f"load avg {os.getloadavg()[0]:.1f}", flush=True)
    t = time.perf_counter()
    slow = naive(args.env, conditions, front_ends, args.episodes, args.seed, kw)
    t_naive = time.perf_counter() - t
    print(f"naive loop: {len(slow)} episodes in {t_naive:.1f} s", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        fast, run = engine(args.env, conditions, front_ends, args.episodes, args.seed, workers, kw, Path(tmp))
        t_engine = time.perf_counter() - t
    print(f"engine:     {len(fast)} episodes ({run['episodes_run']} simulated, {run['episodes_reused']} reused) in "
          f"{t_engine:.1f} s")
    print(f"engine / naive loop: {(len(fast) / t_engine) / (len(slow) / t_naive):.2f}x episodes/s")
    if args.check:
        diff = [k for k in slow if slow[k] != fast.get(k)]
        print(f"same episodes: {not diff} ({len(diff)} of {len(slow)} differ{': ' + str(diff[:5]) if diff else ''})")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
