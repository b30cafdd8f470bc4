"""Success rate of each environment's scripted experts on clean episodes (the reference policies).

Rows: the privileged ``autopilot`` (perception data collection, Drive's policy expert) and, for Navigate,
``policy_expert`` on the ground-truth map (what the shipped policy imitates under the oracle).
Run: ``python benchmarks/autopilot_success.py [--episodes 20] [--seed 10000]``
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import uno_gym
from uno_gym.agents.stats import wilson_interval


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000, help="first episode seed")
    args = p.parse_args()
    print("| env | expert | episodes | success | 95% Wilson | collisions |")
    print("|---|---|---|---|---|---|")
    for env_id in uno_gym.envs.ENV_IDS:
        env = gym.make(env_id, render_rgbd=False)
        experts = {"autopilot": uno_gym.envs.autopilot}
        if hasattr(env.unwrapped, "policy_expert"):
            experts["policy_expert (ground-truth map)"] = uno_gym.envs.policy_expert
        for name, expert in experts.items():
            succ = coll = 0
            for ep in range(args.episodes):
                env.reset(seed=args.seed + ep)
                while True:
                    _, _, term, trunc, info = env.step(expert(env))
                    if term or trunc:
                        succ += bool(info["is_success"])
                        coll += bool(info["collision"])
                        break
            lo, hi = wilson_interval(succ, args.episodes)
            print(f"| {env_id} | {name} | {args.episodes} | {succ / args.episodes:.2f} | [{lo:.2f}, {hi:.2f}] | {coll} |")
        env.close()


if __name__ == "__main__":
    main()
