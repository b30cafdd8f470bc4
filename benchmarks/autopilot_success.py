"""Success rate of each environment's scripted experts on clean episodes (the reference policies).

Rows: the privileged ``autopilot`` (perception data collection, Drive's policy expert) and, for Navigate,
``policy_expert`` on the map built from ground-truth segmentation (``PerceptionObservation`` with the oracle:
what the shipped policy imitates under the oracle). With ``--policy`` a last row per environment gives the shipped
policy itself under the oracle, on the same seeds: the gap between it and its expert is what imitation lost.
Run: ``python benchmarks/autopilot_success.py [--episodes 20] [--seed 10000] [--policy] [--out FILE.md]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym

import uno_gym
from uno_gym.intervals import wilson_interval
from uno_gym.provenance import command_line
from uno_gym.wrappers import PerceptionObservation


def _policy_actor(env_id: str):
    """The shipped policy as an actor of its observation (deterministic actions)."""
    from uno_gym.agents.policy.load import load_policy

    model = load_policy(env_id)

    def act(obs):
        return model.predict(obs, deterministic=True)[0]
    act.takes_observation = True
    return act


def expert_takes_env(actor) -> bool:
    """Scripted experts read the environment; the policy reads its observation."""
    return not getattr(actor, "takes_observation", False)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000, help="first episode seed")
    p.add_argument("--policy", action="store_true", help="add the shipped policy under the oracle front-end")
    p.add_argument("--out", type=Path, default=None, help="also write the table (with its command) to this file")
    args = p.parse_args()
    lines = ["| env | expert | episodes | success | 95% Wilson | collisions | time-outs |", "|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for env_id in uno_gym.envs.ENV_IDS:
        env = gym.make(env_id, render_rgbd=False)
        experts = {"autopilot": (env, uno_gym.envs.autopilot)}
        if hasattr(env.unwrapped, "policy_expert"):
            oracle_env = PerceptionObservation(env, "oracle")  # the expert's map is the one the wrapper builds
            experts["policy_expert (ground-truth map)"] = (oracle_env, uno_gym.envs.policy_expert)
        if args.policy:
            experts["shipped policy (oracle maps)"] = (PerceptionObservation(gym.make(env_id), "oracle"),
                                                       _policy_actor(env_id))
        for name, (run_env, expert) in experts.items():
            succ = coll = late = 0
            for ep in range(args.episodes):
                obs, _ = run_env.reset(seed=args.seed + ep)
                while True:
                    obs, _, term, trunc, info = run_env.step(expert(run_env) if expert_takes_env(expert) else expert(obs))
                    if term or trunc:
                        succ += bool(info["is_success"])
                        coll += bool(info["collision"])
                        late += bool(trunc and not term)
                        break
            lo, hi = wilson_interval(succ, args.episodes)
            lines.append(f"| {env_id} | {name} | {args.episodes} | {succ}/{args.episodes} = {succ / args.episodes:.2f} | "
                         f"[{lo:.2f}, {hi:.2f}] | {coll} | {late} |")
            print(lines[-1], flush=True)
        env.close()
    if args.out:
        cmd = command_line(prog="python benchmarks/autopilot_success.py")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(f"Scripted experts on clean episodes (`{cmd}`):\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
