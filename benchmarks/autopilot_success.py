"""Success rate of each environment's scripted autopilot on clean episodes (the reference policy).

Run: ``python benchmarks/autopilot_success.py [--episodes 20]``
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import uno_gym
from uno_gym.agents.stats import wilson_interval


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    print("| env | episodes | success | 95% Wilson | collisions |")
    print("|---|---|---|---|---|")
    for env_id in uno_gym.envs.ENV_IDS:
        env = gym.make(env_id, render_rgbd=False)
        succ = coll = 0
        for ep in range(args.episodes):
            env.reset(seed=10_000 + ep)
            while True:
                _, _, term, trunc, info = env.step(uno_gym.envs.autopilot(env))
                if term or trunc:
                    succ += bool(info["is_success"])
                    coll += bool(info["collision"])
                    break
        lo, hi = wilson_interval(succ, args.episodes)
        print(f"| {env_id} | {args.episodes} | {succ / args.episodes:.2f} | [{lo:.2f}, {hi:.2f}] | {coll} |")
        env.close()


if __name__ == "__main__":
    main()
