"""Fuzz every uno-gym environment: random steps under random conditions, schedules, severities, fog levels,
frame sizes, make arguments, reset options and actions (in range, out of range, numpy/list types).

Checks at every reset and step: no exception, no NaN/inf anywhere in the observation or the reward, every
observation inside its observation space, ``info["segmentation"]`` a (H, W) integer map of valid class ids.
It also probes bad input now and then (a NaN action, an unknown reset option, fog under a pure fog
condition) and requires a ValueError. Prints a summary per environment; ``--out`` writes it as JSON
(``{}`` in the path is replaced by the environment's short name, e.g. ``results/fuzz_{}.json``).

Run: ``python benchmarks/fuzz.py [--steps 2000] [--seed 0] [--env uno_gym/Drive-v0] [--out results/fuzz_{}.json]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import uno_gym  # noqa: E402,F401
from uno_gym import conditions as cond_lib  # noqa: E402
from uno_gym import degrade  # noqa: E402
from uno_gym.envs import ENV_IDS  # noqa: E402
from uno_gym.provenance import command_line, write_json_atomic  # noqa: E402

SIDES = (16, 24, 32, 48)
"""Frame sides drawn (small, divisible by 8: fast to render and to corrupt)."""
EPISODES_PER_ENV = 4
"""Episodes run on one environment instance before a new one is made with new arguments."""
MAX_EPISODE = 150
"""Longest episode the harness runs before resetting on its own (each episode draws a cap in 1..MAX_EPISODE:
more episodes, so more conditions and reset options, per run)."""
PROBE_RATE = 0.01
"""Chance per step of a bad-input probe (must raise ValueError) instead of a step."""


def _scalar(rng: np.random.Generator, value: float, integer: bool = False) -> Any:
    """``value`` as a Python or NumPy scalar of a random type (the envs must accept all of them)."""
    types = (int, np.int64, np.int32, np.uint8) if integer else (float, np.float64, np.float32, int)
    t = types[int(rng.integers(len(types)))]
    if t is np.uint8 and not 0 <= value <= 255:
        t = np.int64
    if t is int and not integer:
        return int(round(value))
    return t(value)


def random_fog(rng: np.random.Generator) -> Any:
    """A fog level in 0..100: edge values, tiny/huge-exponent floats, or uniform, as a random scalar type."""
    r = rng.random()
    if r < 0.15:
        v = float(rng.choice([0.0, 100.0, 1e-5, 99.99999, 50.0]))
    else:
        v = float(rng.uniform(0, 100))
    return _scalar(rng, v)


def random_severity(rng: np.random.Generator) -> Any:
    """A severity 1..5 as a Python or NumPy integer."""
    return _scalar(rng, int(rng.integers(1, 6)), integer=True)


def random_condition(rng: np.random.Generator, corruption_only: bool = False) -> str:
    """A condition name: paper grid, any RGB corruption, ``depth_`` + any depth corruption, or ``fog_N``."""
    r = rng.random()
    if r < 0.3 and not corruption_only:
        names = cond_lib.names()
        return str(names[int(rng.integers(len(names)))])
    if r < 0.5 and not corruption_only:
        return f"fog_{float(rng.uniform(0, 100)):g}" if rng.random() < 0.7 else f"fog_{int(rng.integers(0, 101))}"
    if r < 0.75:
        names = degrade.names("rgb")
        return str(names[int(rng.integers(len(names)))])
    names = degrade.names("depth")
    return "depth_" + str(names[int(rng.integers(len(names)))])


def random_schedule(rng: np.random.Generator, with_corruption: bool = False) -> Any:
    """A schedule: a name of ``SCHEDULES`` or 1-4 (step, condition) pairs (list or mapping) with distinct steps."""
    if not with_corruption and rng.random() < 0.3:
        names = list(cond_lib.SCHEDULES)
        return names[int(rng.integers(len(names)))]
    n = int(rng.integers(1, 5))
    steps = sorted({0 if rng.random() < 0.5 else int(rng.integers(0, 40)), *rng.integers(1, 80, n - 1).tolist()})
    conds = [random_condition(rng) for _ in steps]
    if with_corruption:
        conds[-1] = random_condition(rng, corruption_only=True)
    pairs = [(_scalar(rng, s, integer=True) if s < 128 else s, c) for s, c in zip(steps, conds)]
    return dict(pairs) if rng.random() < 0.3 else pairs


def random_task_kwargs(rng: np.random.Generator, env_id: str) -> dict[str, Any]:
    """Random valid task arguments of ``env_id`` (scene sizes and item counts, absurdly crowded ones included)."""
    kw: dict[str, Any] = {}
    if rng.random() < 0.7:
        return kw
    if env_id == "uno_gym/Drive-v0":
        kw["route_length"] = _scalar(rng, float(rng.uniform(40, 250)))
        for name, hi in (("num_obstacles", 8), ("num_oncoming", 6), ("num_pedestrians", 10)):
            kw[name] = _scalar(rng, int(rng.integers(0, 51 if rng.random() < 0.1 else hi)), integer=True)
    elif env_id == "uno_gym/Navigate-v0":
        kw["arena_size"] = _scalar(rng, float(rng.uniform(6, 40)))
        for name, hi in (("num_furniture", 12), ("num_clutter", 20)):
            kw[name] = _scalar(rng, int(rng.integers(0, 501 if rng.random() < 0.15 else hi)), integer=True)
    return kw


def random_make_kwargs(rng: np.random.Generator, env_id: str = "") -> dict[str, Any]:
    """Random valid ``gym.make`` arguments (frame size, fog, condition or schedule, severity, task sizes, ...)."""
    kw: dict[str, Any] = {
        **random_task_kwargs(rng, env_id),
        "width": _scalar(rng, int(rng.choice(SIDES)), integer=True),
        "height": _scalar(rng, int(rng.choice(SIDES)), integer=True),
        "observe_segmentation": bool(rng.random() < 0.5),
        "render_rgbd": bool(rng.random() < 0.9),
    }
    if rng.random() < 0.4:
        kw["max_depth"] = _scalar(rng, float(rng.uniform(1.0, 100.0)))
    r = rng.random()
    if r < 0.3:  # follows the fog level
        kw["fog"] = random_fog(rng)
    elif r < 0.65:
        kw["condition"] = random_condition(rng)
        if cond_lib.resolve(kw["condition"]).corruption is not None and rng.random() < 0.5:
            kw["fog"] = random_fog(rng)
    elif r < 0.9:
        kw["schedule"] = random_schedule(rng, with_corruption=rng.random() < 0.5)
    if rng.random() < 0.6:
        kw["severity"] = random_severity(rng)
    if rng.random() < 0.1:
        kw["render_mode"] = "rgb_array"
        side = (int(rng.choice(SIDES)), int(rng.choice(SIDES)))
        kw["render_size"] = side[0] if rng.random() < 0.5 else side
    return kw


def random_reset_options(rng: np.random.Generator, follows_fog: bool) -> dict[str, Any] | None:
    """Random valid reset options; ``fog`` only where some step of the episode would use it."""
    r = rng.random()
    if r < 0.35:
        return None
    opts: dict[str, Any] = {}
    r = rng.random()
    with_fog = rng.random() < 0.35
    if r < 0.35:
        opts["condition"] = random_condition(rng, corruption_only=with_fog)
    elif r < 0.55:
        opts["schedule"] = random_schedule(rng, with_corruption=with_fog)
    elif with_fog and not follows_fog:
        opts["condition"] = random_condition(rng, corruption_only=True)
    if with_fog:
        opts["fog"] = random_fog(rng)
    if rng.random() < 0.4:
        opts["severity"] = random_severity(rng)
    if rng.random() < 0.05:  # None: leave that setting unchanged
        opts["severity"] = None
    if "condition" in opts and rng.random() < 0.05:
        opts["schedule"] = None
    return opts


def random_action(rng: np.random.Generator, env: gym.Env) -> Any:
    """Mostly uniform in [-1, 1]; sometimes out of range (clipped), the autopilot, a list or float64."""
    r = rng.random()
    if r < 0.2:
        return env.unwrapped.autopilot()
    if r < 0.3:
        return rng.uniform(-5, 5, 2)  # out of range: clipped by the env
    if r < 0.35:
        return [float(x) for x in rng.uniform(-1, 1, 2)]
    if r < 0.4:
        return np.array(rng.choice([-1.0, 1.0], 2), np.float32)  # the box's edges
    return rng.uniform(-1, 1, 2).astype(np.float32)


def _all_finite(x: Any) -> bool:
    if isinstance(x, dict):
        return all(_all_finite(v) for v in x.values())
    a = np.asarray(x)
    return not np.issubdtype(a.dtype, np.floating) or bool(np.isfinite(a).all())


class Stats:
    """Counters for one environment's fuzz run."""

    def __init__(self) -> None:
        self.steps = self.episodes = self.instances = 0
        self.crashes = self.nans = self.out_of_space = self.bad_segmentation = self.missed_rejections = 0
        self.rejected = 0
        self.conditions: set[str] = set()
        self.failures: list[str] = []

    def fail(self, kind: str, msg: str) -> None:
        setattr(self, kind, getattr(self, kind) + 1)
        if len(self.failures) < 20:
            self.failures.append(f"{kind}: {msg}")


def _check(env: gym.Env, obs: dict, info: dict, reward: float | None, stats: Stats, where: str) -> None:
    u = env.unwrapped
    if not _all_finite(obs) or (reward is not None and not np.isfinite(reward)):
        stats.fail("nans", f"{where}: NaN/inf in observation or reward")
    if not env.observation_space.contains(obs):
        bad = [k for k, s in env.observation_space.spaces.items() if not s.contains(obs[k])]
        stats.fail("out_of_space", f"{where}: keys {bad} outside the observation space")
    seg = info.get("segmentation")
    if (not isinstance(seg, np.ndarray) or seg.shape != (u.height, u.width) or not np.issubdtype(seg.dtype, np.integer)
            or seg.min() < 0 or seg.max() >= len(u.class_names)):
        stats.fail("bad_segmentation", f"{where}: segmentation not (H, W) ints in 0..{len(u.class_names) - 1}")
    stats.conditions.add(str(info.get("condition")).split("@")[0])


def _probe(env: gym.Env, rng: np.random.Generator, stats: Stats) -> None:
    """One bad input that must raise ValueError and leave the env usable."""
    k = int(rng.integers(3))
    try:
        if k == 0:
            env.step(np.array([np.nan, 0.0], np.float32))
        elif k == 1:
            env.reset(options={"colour": "red"})
        else:
            env.reset(options={"condition": "fog_30", "fog": 20.0})
    except ValueError:
        stats.rejected += 1
        return
    stats.fail("missed_rejections", f"probe {k} was accepted")


def fuzz_env(env_id: str, steps: int, seed: int = 0, max_crashes: int = 50,
             progress: Callable[[dict[str, Any]], None] | None = None, progress_every: int = 5000) -> dict[str, Any]:
    """Run ``steps`` random steps of ``env_id`` (stopping early after ``max_crashes`` crashes); returns the
    summary (counts, failures, steps/s). ``progress`` gets the summary so far every ``progress_every`` steps."""
    rng = np.random.default_rng([seed, ENV_IDS.index(env_id) if env_id in ENV_IDS else 99])
    stats = Stats()
    t0 = time.perf_counter()
    env = None
    next_report = progress_every

    def summary(complete: bool) -> dict[str, Any]:
        wall = time.perf_counter() - t0
        return {
            "env_id": env_id, "complete": complete, "steps": stats.steps, "episodes": stats.episodes,
            "instances": stats.instances, "crashes": stats.crashes, "nans": stats.nans,
            "out_of_space": stats.out_of_space, "bad_segmentation": stats.bad_segmentation,
            "rejected_bad_inputs": stats.rejected, "missed_rejections": stats.missed_rejections,
            "conditions_seen": len(stats.conditions), "wall_s": round(wall, 2),
            "steps_per_s": round(stats.steps / wall, 1) if wall > 0 else None, "seed": seed,
            "failures": list(stats.failures),
        }

    while stats.steps < steps and stats.crashes < max_crashes:
        kwargs = random_make_kwargs(rng, env_id)
        follows_fog = "condition" not in kwargs and "schedule" not in kwargs
        try:
            env = gym.make(env_id, **kwargs)
            stats.instances += 1
            for _ in range(EPISODES_PER_ENV):
                if stats.steps >= steps:
                    break
                opts = random_reset_options(rng, follows_fog)
                where = f"reset(options={opts!r}) of make({kwargs!r})"
                obs, info = env.reset(seed=int(rng.integers(2**31)), options=opts)
                if opts and any(opts.get(k) is not None for k in ("condition", "schedule")):
                    follows_fog = False
                stats.episodes += 1
                _check(env, obs, info, None, stats, where)
                for t in range(int(rng.integers(1, MAX_EPISODE + 1))):
                    if stats.steps >= steps:
                        break
                    if rng.random() < PROBE_RATE:
                        _probe(env, rng, stats)
                        if not env.unwrapped.steps == t:  # a probe that reset the env ends the episode
                            break
                    action = random_action(rng, env)
                    where = f"step {t} of episode under make({kwargs!r}), options {opts!r}, action {action!r}"
                    obs, reward, terminated, truncated, info = env.step(action)
                    stats.steps += 1
                    if progress is not None and stats.steps >= next_report:
                        next_report += progress_every
                        progress(summary(False))
                    _check(env, obs, info, reward, stats, where)
                    if env.render_mode and rng.random() < 0.05:
                        frame = env.render()
                        if frame.shape != (env.unwrapped.render_height, env.unwrapped.render_width, 3):
                            stats.fail("out_of_space", f"{where}: render() returned shape {frame.shape}")
                    if terminated or truncated:
                        break
        except Exception as e:  # noqa: BLE001 - a crash is what we count
            stats.fail("crashes", f"{type(e).__name__}: {e} [make({kwargs!r})]\n{traceback.format_exc(limit=4)}")
        finally:
            if env is not None:
                env.close()
                env = None
    return summary(True)


def failures(summary: dict[str, Any]) -> int:
    """Total failures of every kind in a summary (0 means the run was clean)."""
    return sum(summary[k] for k in ("crashes", "nans", "out_of_space", "bad_segmentation", "missed_rejections"))


def main(argv: list[str] | None = None) -> int:
    """CLI: fuzz the chosen environments, print a summary line each, write JSON if asked; exit 1 on failures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000, help="random steps per environment (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the whole run (default 0)")
    p.add_argument("--env", action="append", choices=ENV_IDS, help="environment id (repeatable; default all)")
    p.add_argument("--out", help="JSON output path; '{}' is replaced by the environment's short name")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps must be a positive integer")
    bad = 0

    def write(s: dict[str, Any]) -> None:
        if args.out:
            short = s["env_id"].split("/")[-1]
            path = args.out.replace("{}", short) if "{}" in args.out else args.out
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
            s = {**s, "command": command_line(prog="python benchmarks/fuzz.py")}
            write_json_atomic(path, s, indent=1)

    def report(s: dict[str, Any]) -> None:
        print(f"  ... {s['env_id']}: {s['steps']} steps, {s['episodes']} episodes, crashes {s['crashes']}, "
              f"NaNs {s['nans']}, {s['steps_per_s']} steps/s", flush=True)
        write(s)

    for env_id in args.env or ENV_IDS:
        s = fuzz_env(env_id, args.steps, args.seed, progress=report)
        bad += failures(s)
        print(f"{env_id}: {s['steps']} steps, {s['episodes']} episodes ({s['instances']} envs made, "
              f"{s['conditions_seen']} conditions), crashes {s['crashes']}, NaNs {s['nans']}, "
              f"out of space {s['out_of_space']}, bad segmentation {s['bad_segmentation']}, "
              f"bad inputs rejected {s['rejected_bad_inputs']} (missed {s['missed_rejections']}), "
              f"{s['steps_per_s']} steps/s", flush=True)
        for f in s["failures"]:
            print("  " + f.replace("\n", "\n    "), flush=True)
        write(s)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
