"""Median env step time of one code tree, to compare a pinned copy of old code with today's in alternating runs.

``PKG`` is a directory holding an ``uno_gym`` package laid out as the editable install maps it (``envs`` and
``agents`` inside ``uno_gym``; for today's tree pass the repository root). Prints one JSON line: the package
file and the median ms per ``env.step`` of each round (fixed gentle action, resets off the clock).

Run, alternating old and new so machine noise hits both::

    git worktree add --detach /tmp/pin 394a32c && mkdir /tmp/pinpkg && cp -r /tmp/pin/uno_gym /tmp/pinpkg/ \\
      && cp -r /tmp/pin/envs /tmp/pinpkg/uno_gym/envs && cp -r /tmp/pin/agents /tmp/pinpkg/uno_gym/agents
    for i in 1 2; do python benchmarks/step_time.py /tmp/pinpkg; python benchmarks/step_time.py .; done
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("pkg", help="directory containing the uno_gym package to time")
    p.add_argument("--env", default="uno_gym/Drive-v0")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("LP_NUM_THREADS", "0")
    sys.path.insert(0, os.path.abspath(args.pkg))
    import gymnasium as gym
    import numpy as np

    import uno_gym

    env = gym.make(args.env, width=64, height=64)
    action = np.array([0.0, 0.3], np.float32)
    env.reset(seed=0)
    for _ in range(20):  # warm-up: first frames build the render state
        env.step(action)
    medians = []
    for r in range(args.rounds):
        env.reset(seed=r)
        times = []
        for _ in range(args.steps):
            t = time.perf_counter()
            _, _, term, trunc, _ = env.step(action)
            times.append(time.perf_counter() - t)
            if term or trunc:
                env.reset()
        medians.append(1000 * float(np.median(times)))
    print(json.dumps({"package": uno_gym.__file__, "env": args.env, "median_ms": [round(m, 3) for m in medians]}))


if __name__ == "__main__":
    main()
