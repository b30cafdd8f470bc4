"""Success rate of each environment's scripted experts on clean episodes (the reference policies).

Rows: the privileged ``autopilot`` (perception data collection, Drive's policy expert) and, for Navigate,
``policy_expert`` on the map built from ground-truth segmentation (``PerceptionObservation`` with the oracle:
what the shipped policy imitates under the oracle).
Run: ``python benchmarks/autopilot_success.py [--episodes 20] [--seed 10000] [--out FILE.md]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym

import uno_gym
from uno_gym.intervals import wilson_interval
from uno_gym.provenance import command_line
from uno_gym.wrappers import PerceptionObservation


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000, help="first episode seed")
    p.add_argument("--out", type=Path, default=None, help="also write the table (with its command) to this file")
    args = p.parse_args()
    lines = ["| env | expert | episodes | success | 95% Wilson | collisions |", "|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for env_id in uno_gym.envs.ENV_IDS:
        env = gym.make(env_id, render_rgbd=False)
        experts = {"autopilot": (env, uno_gym.envs.autopilot)}
        if hasattr(env.unwrapped, "policy_expert"):
            oracle_env = PerceptionObservation(env, "oracle")  # the expert's map is the one the wrapper builds
            experts["policy_expert (ground-truth map)"] = (oracle_env, uno_gym.envs.policy_expert)
        for name, (run_env, expert) in experts.items():
            succ = coll = 0
            for ep in range(args.episodes):
                run_env.reset(seed=args.seed + ep)
                while True:
                    _, _, term, trunc, info = run_env.step(expert(run_env))
                    if term or trunc:
                        succ += bool(info["is_success"])
                        coll += bool(info["collision"])
                        break
            lo, hi = wilson_interval(succ, args.episodes)
            lines.append(f"| {env_id} | {name} | {args.episodes} | {succ}/{args.episodes} = {succ / args.episodes:.2f} | "
                         f"[{lo:.2f}, {hi:.2f}] | {coll} |")
            print(lines[-1], flush=True)
        env.close()
    if args.out:
        cmd = command_line(prog="python benchmarks/autopilot_success.py")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(f"Scripted experts on clean episodes (`{cmd}`):\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
