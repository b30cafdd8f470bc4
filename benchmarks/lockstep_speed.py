"""Would a study worker gain from running several episodes in lockstep with batched perception?

In one process (one core: a study worker), the same steps two ways, interleaved in rounds: (i) K episodes one
after another, each step perceiving one frame and asking the policy for one action (what a worker does now);
(ii) K episodes in lockstep, each step perceiving the K frames as one batch and asking the policy for K
actions at once (finished episodes restart, so the batch stays full). Prints ms per env step of each and
the ratio, for K = 2, 4, 8.

Run: ``python benchmarks/lockstep_speed.py [--env uno_gym/Drive-v0 --front-end uno++ --steps 120 --rounds 3]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    import gymnasium as gym
    import numpy as np
    import torch

    import uno_gym  # noqa: F401
    from uno_gym import catalog
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception import load_front_end
    from uno_gym.wrappers import area_downsample

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="uno_gym/Drive-v0")
    ap.add_argument("--front-end", default="uno++")
    ap.add_argument("--steps", type=int, default=120, help="env steps per episode slot and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batches", default="2,4,8")
    args = ap.parse_args()
    torch.set_num_threads(1)
    entry = catalog.env_entry(args.env)
    policy = load_policy(entry.policy_file)
    fe = load_front_end(args.front_end, env=entry.family)

    def semantic(probs: np.ndarray) -> np.ndarray:
        return area_downsample(probs, (32, 32))

    def obs_of(raw: dict, sem: np.ndarray, env) -> dict:
        state = raw["state"]
        if getattr(env.unwrapped, "uses_perceived_state", False):  # as PerceptionObservation does
            state = env.unwrapped.perceived_state(sem)
        return {"semantic": sem, "state": state}

    def sequential(envs, steps: int) -> float:
        t = time.perf_counter()
        for k, env in enumerate(envs):
            raw, _ = env.reset(seed=1000 + k)
            for _ in range(steps):
                probs, _ = fe.predict(raw["rgb"], raw["depth"])
                action, _ = policy.predict(obs_of(raw, semantic(probs)[0], env), deterministic=True)
                raw, _, term, trunc, _ = env.step(action)
                if term or trunc:
                    raw, _ = env.reset()
        return (time.perf_counter() - t) / (steps * len(envs))

    def lockstep(envs, steps: int) -> float:
        t = time.perf_counter()
        raws = [env.reset(seed=1000 + k)[0] for k, env in enumerate(envs)]
        for _ in range(steps):
            probs, _ = fe.predict(np.stack([r["rgb"] for r in raws]), np.stack([r["depth"] for r in raws]))
            sem = semantic(probs)
            obs = [obs_of(r, sem[k], env) for k, (r, env) in enumerate(zip(raws, envs))]
            batch = {key: np.stack([o[key] for o in obs]) for key in obs[0]}
            actions, _ = policy.predict(batch, deterministic=True)
            for k, env in enumerate(envs):
                raws[k], _, term, trunc, _ = env.step(actions[k])
                if term or trunc:
                    raws[k], _ = env.reset()
        return (time.perf_counter() - t) / (steps * len(envs))

    print(f"{args.env}, front-end {args.front_end} ({fe.backend}), {args.steps} steps x {args.rounds} rounds, "
          f"load avg {os.getloadavg()[0]:.1f}")
    print("| K | one at a time, ms/step | lockstep, ms/step | lockstep speed-up |")
    print("|---|---|---|---|")
    for b in (int(v) for v in args.batches.split(",")):
        envs = [gym.make(args.env, render_segmentation=False) for _ in range(b)]
        seq, lock = [], []
        for _ in range(args.rounds):
            seq.append(sequential(envs, args.steps))
            lock.append(lockstep(envs, args.steps))
        s, lk = statistics.median(seq), statistics.median(lock)
        print(f"| {b} | {1000 * s:.2f} | {1000 * lk:.2f} | {s / lk:.2f}x |", flush=True)
        for env in envs:
            env.close()


if __name__ == "__main__":
    main()
