"""Policy inference per step: SB3's ``predict`` against the study workers' ``PolicyActor``, side by side.

One run, the shipped policy of an environment, observations recorded from an oracle-driven episode; each
repetition times every observation with both, interleaved, and checks the actions are bit-identical.

Run: ``python benchmarks/policy_speed.py [--env uno_gym/Drive-v0] [--steps 200] [--reps 5]``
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
    from uno_gym.agents.policy.actor import PolicyActor
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception.frontend import OracleFrontEnd
    from uno_gym.wrappers import PerceptionObservation

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="uno_gym/Drive-v0")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--reps", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    model = load_policy(catalog.env_entry(args.env).policy_file)
    actor = PolicyActor(model)
    env = gym.make(args.env)
    env = PerceptionObservation(env, OracleFrontEnd(len(env.unwrapped.class_names)), (32, 32))
    obs, _ = env.reset(seed=0)
    recorded = []
    while len(recorded) < args.steps:
        recorded.append(obs)
        obs, _, term, trunc, _ = env.step(actor.act(obs))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    t_pred, t_act = [], []
    for _ in range(args.reps):
        a_sum = b_sum = 0.0
        for o in recorded:
            t = time.perf_counter()
            a = model.predict(o, deterministic=True)[0]
            a_sum += time.perf_counter() - t
            t = time.perf_counter()
            b = actor.act(o)
            b_sum += time.perf_counter() - t
            if not np.array_equal(a, b):
                raise SystemExit("PolicyActor's action differs from predict's")
        t_pred.append(1000 * a_sum / len(recorded))
        t_act.append(1000 * b_sum / len(recorded))
    ratios = [x / y for x, y in zip(t_pred, t_act)]
    print(f"{args.env}: {len(recorded)} observations x {args.reps} reps, 1 torch thread, load avg "
          f"{os.getloadavg()[0]:.1f}; actions bit-identical")
    print(f"predict {statistics.median(t_pred):.3f} ms/step, PolicyActor {statistics.median(t_act):.3f} ms/step, "
          f"speed-up {statistics.median(ratios):.2f}x (range {min(ratios):.2f}-{max(ratios):.2f})")


if __name__ == "__main__":
    main()
