"""The shipped policy's own episodes, recorded: the raw frames it sees, for the jobs that measure in-loop frames
(``calibrate loop``, ``calibrate consistency``, ``inspect diagnose``, ``inspect delta-profile``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from tqdm import tqdm


def recorded_env(env_id: str, front_end: str) -> Any:
    """``PerceptionObservation`` over an env that remembers its last raw observation (``.env.last``)."""
    import gymnasium as gym

    from uno_gym.wrappers import PerceptionObservation

    class Recorder(gym.ObservationWrapper):
        def observation(self, observation):
            self.last = observation
            return observation

    return PerceptionObservation(Recorder(gym.make(env_id)), front_end, (32, 32))


def rollout_frames(env_id: str, policy: Any, episodes: list[tuple[int, str, str]], stride: int = 1,
                   max_frames: int | None = None, progress: bool = False) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The raw RGB and depth frames the policy sees, every ``stride`` steps, over ``episodes`` of (seed,
    front-end driving, condition), up to ``max_frames`` in all; also each episode's step count."""
    envs: dict[str, Any] = {}
    rgb, depth, steps = [], [], []
    for seed, fe, cond in tqdm(episodes, desc="rollouts", unit="episode", disable=not progress):
        env = envs.setdefault(fe, recorded_env(env_id, fe))
        obs, _ = env.reset(seed=seed, options={"condition": cond})
        step = 0
        while max_frames is None or len(rgb) < max_frames:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, term, trunc, _ = env.step(action)
            step += 1
            if step % stride == 0:
                rgb.append(env.env.last["rgb"].copy())
                depth.append(env.env.last["depth"].copy())
            if term or trunc:
                break
        steps.append(step)
    for env in envs.values():
        env.close()
    return np.stack(rgb), np.stack(depth), steps
