"""Env step throughput vs the bare render passes it needs, measured side by side in one run.

The bare loop renders the same scene with ``mujoco.Renderer`` three times per step (RGB, depth,
segmentation), which is what a naive environment would do; the environment renders RGB + depth in
one pass and segmentation in a second, plus physics, actors, reward and state. Target: env step at
most 1.3x the bare passes and at least 100 steps/s on one core at 64x64.

Run: ``python benchmarks/env_speed.py [--steps 400] [--env uno_gym/Drive-v0]``
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import uno_gym  # noqa: E402,F401


def time_env(env: gym.Env, steps: int) -> float:
    """Seconds per env.step with a fixed gentle action (resets excluded from the clock)."""
    env.reset(seed=0)
    total, n = 0.0, 0
    action = np.array([0.0, 0.3], np.float32)
    while n < steps:
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        total += time.perf_counter() - t
        n += 1
        if term or trunc:
            env.reset()
    return total / steps


def time_bare(env: gym.Env, steps: int) -> float:
    """Seconds per step of the bare loop: three mujoco.Renderer passes of the env's camera."""
    u = env.unwrapped
    env.reset(seed=0)
    r = mujoco.Renderer(u.model, u.height, u.width)
    cam = u.model.camera("ego_cam").id
    t = time.perf_counter()
    for _ in range(steps):
        r.update_scene(u.data, cam)
        r.render()
        r.enable_depth_rendering()
        r.render()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.render()
        r.disable_segmentation_rendering()
    dt = (time.perf_counter() - t) / steps
    r.close()
    return dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--env", default=None, help="one env id (default: all)")
    p.add_argument("--size", type=int, default=64)
    args = p.parse_args()
    ids = [args.env] if args.env else list(uno_gym.envs.ENV_IDS)
    print("| env | env step (ms) | bare 3 passes (ms) | ratio env/bare | env steps/s | seg-only steps/s |")
    print("|---|---|---|---|---|---|")
    for env_id in ids:
        env = gym.make(env_id, width=args.size, height=args.size)
        seg_env = gym.make(env_id, width=args.size, height=args.size, render_rgbd=False)
        rounds = []
        for _ in range(3):  # interleave to share machine noise
            rounds.append((time_env(env, args.steps), time_bare(env, args.steps), time_env(seg_env, args.steps)))
        e, b, s = (float(np.median(x)) for x in zip(*rounds))
        print(f"| {env_id} | {e * 1e3:.2f} | {b * 1e3:.2f} | {e / b:.2f} | {1 / e:.0f} | {1 / s:.0f} |")
        env.close()
        seg_env.close()


if __name__ == "__main__":
    main()
