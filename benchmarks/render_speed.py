"""Env step time of the fast render path against the reference path, side by side in one run.

Two copies of each env run the same episodes (same seeds, same fixed gentle action as
``env_speed.py``; resets off the clock): one renders with ``envs.render``'s fast path (the default:
one GL pass of only the geoms that can show, carrying RGB, depth and the classes), the other with
the reference path (MuJoCo's RGB-D pass and segmentation pass of the whole scene; made with
``envs.render.FAST_PATH = False``). The two are stepped alternately, step by step, so machine noise hits
both; each round's ratio is old/new of its median step times. The observations of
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


def run_round(ref: gym.Env, fast: gym.Env, steps: int, seed: int) -> tuple[list[float], list[float]]:
    """Step both envs alternately (same seed, same action; resets off the clock), comparing every frame;
    returns the seconds of each env.step, reference then fast."""
    action = np.array([0.0, 0.3], np.float32)
    t_ref, t_fast, episode = [], [], 0
    ref.reset(seed=seed)
    fast.reset(seed=seed)
    for _ in range(steps):
        t = time.perf_counter()
        o1, _, term, trunc, i1 = ref.step(action)
        t_ref.append(time.perf_counter() - t)
        t = time.perf_counter()
        o2, _, term2, trunc2, i2 = fast.step(action)
        t_fast.append(time.perf_counter() - t)
        if not (np.array_equal(o1["rgb"], o2["rgb"]) and np.array_equal(o1["depth"], o2["depth"])
                and np.array_equal(i1["segmentation"], i2["segmentation"]) and (term, trunc) == (term2, trunc2)):
            raise SystemExit(f"fast path frame differs from the reference (seed {seed})")
        if term or trunc:
            episode += 1
            ref.reset(seed=seed + 1000 * episode)
            fast.reset(seed=seed + 1000 * episode)
    return t_ref, t_fast


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--env", default=None, help="one env id (default: all)")
    p.add_argument("--size", type=int, default=64)
    args = p.parse_args()
    ids = [args.env] if args.env else list(uno_gym.envs.ENV_IDS)
    print(f"{args.rounds} rounds x {args.steps} steps per path, the two paths stepped alternately; ms/step: medians "
          "over all steps; speed-up: median (range) over rounds of the rounds' median ratios")
    print("| env | reference ms/step | fast ms/step | speed-up (old/new) | fast frames drawn twice | frames compared |")
    print("|---|---|---|---|---|---|")
    for env_id in ids:
        ref, fast = make_pair(env_id, args.size)
        t_ref, t_fast, ratios = [], [], []
        for k in range(args.rounds):
            a, b = run_round(ref, fast, args.steps, 100 + k)
            t_ref += a
            t_fast += b
            ratios.append(statistics.median(a) / statistics.median(b))
        compared = len(t_ref)
        st = fast.unwrapped._renderer.stats
        redraw = st["redraws"] / max(st["fast"], 1)
        print(f"| {env_id} | {statistics.median(t_ref) * 1e3:.2f} | {statistics.median(t_fast) * 1e3:.2f} | "
              f"{statistics.median(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f}) | {redraw:.0%} | {compared} |")
        ref.close()
        fast.close()


if __name__ == "__main__":
    main()
