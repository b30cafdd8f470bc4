"""Env step time of the fast render path against the reference path, side by side in one run.

Two copies of each env run the same episodes (same seeds, same fixed gentle action as
``env_speed.py``; resets off the clock): one renders with ``envs.render``'s fast path (the default:
one GL pass of only the geoms that can show, carrying RGB, depth and the classes), the other with
the reference path (MuJoCo's RGB-D pass and segmentation pass of the whole scene; made with
``envs.render.FAST_PATH = False``). Rounds alternate between the two so machine noise hits both;
each round's ratio is old/new, and the printed figures are medians over rounds. The observations of
the two copies are compared on every step (RGB, depth, segmentation must be identical), so a
speed-up that changes an image fails loudly.

Run: ``python benchmarks/render_speed.py [--steps 200] [--rounds 7] [--env uno_gym/Drive-v0]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import uno_gym  # noqa: E402,F401
from uno_gym.envs import render  # noqa: E402


def make_pair(env_id: str, size: int) -> tuple[gym.Env, gym.Env]:
    """(reference env, fast env), reset on the same seed; the first's renderer is put on the reference path."""
    render.FAST_PATH = False
    try:
        ref = gym.make(env_id, width=size, height=size)
        ref.reset(seed=0)
    finally:
        render.FAST_PATH = True
    fast = gym.make(env_id, width=size, height=size)
    fast.reset(seed=0)
    assert ref.unwrapped._renderer.fast is False and fast.unwrapped._renderer.fast is True
    return ref, fast


def run_round(env: gym.Env, steps: int, seed: int) -> tuple[float, list]:
    """Seconds per env.step over ``steps`` steps from ``reset(seed)`` (resets off the clock), and the frames."""
    env.reset(seed=seed)
    action = np.array([0.0, 0.3], np.float32)
    total, frames, episode = 0.0, [], 0
    for _ in range(steps):
        t = time.perf_counter()
        obs, _, term, trunc, info = env.step(action)
        total += time.perf_counter() - t
        frames.append((obs["rgb"], obs["depth"], info["segmentation"]))
        if term or trunc:
            episode += 1
            env.reset(seed=seed + 1000 * episode)
    return total / steps, frames


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--env", default=None, help="one env id (default: all)")
    p.add_argument("--size", type=int, default=64)
    args = p.parse_args()
    ids = [args.env] if args.env else list(uno_gym.envs.ENV_IDS)
    print(f"{args.rounds} rounds x {args.steps} steps per path, alternating; medians over rounds")
    print("| env | reference ms/step | fast ms/step | speed-up (old/new) | fast frames drawn twice | frames compared |")
    print("|---|---|---|---|---|---|")
    for env_id in ids:
        ref, fast = make_pair(env_id, args.size)
        t_ref, t_fast, ratios, compared = [], [], [], 0
        for k in range(args.rounds):
            seed = 100 + k
            a, fa = run_round(ref, args.steps, seed)
            b, fb = run_round(fast, args.steps, seed)
            for (r1, d1, s1), (r2, d2, s2) in zip(fa, fb):
                if not (np.array_equal(r1, r2) and np.array_equal(d1, d2) and np.array_equal(s1, s2)):
                    raise SystemExit(f"{env_id}: fast path frame differs from the reference (round {k})")
                compared += 1
            t_ref.append(a)
            t_fast.append(b)
            ratios.append(a / b)
        st = fast.unwrapped._renderer.stats
        redraw = st["redraws"] / max(st["fast"], 1)
        print(f"| {env_id} | {statistics.median(t_ref) * 1e3:.2f} | {statistics.median(t_fast) * 1e3:.2f} | "
              f"{statistics.median(ratios):.2f}x | {redraw:.0%} | {compared} |")
        ref.close()
        fast.close()


if __name__ == "__main__":
    main()
