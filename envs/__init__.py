"""MuJoCo environments of uno-gym; importing ``uno_gym`` registers them with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from .base import UnoMujocoEnv
from .drive import DriveEnv
from .navigate import NavigateEnv

MAX_EPISODE_STEPS = {"uno_gym/Drive-v0": 300, "uno_gym/Navigate-v0": 300}
"""Step limits (TimeLimit truncation) per environment id; the one place for them."""

_ENTRY_POINTS = {"uno_gym/Drive-v0": DriveEnv, "uno_gym/Navigate-v0": NavigateEnv}


def register_envs() -> None:
    """Register every uno-gym id with Gymnasium (idempotent)."""
    for env_id, cls in _ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{cls.__module__}:{cls.__name__}",
                         max_episode_steps=MAX_EPISODE_STEPS[env_id])


def autopilot(env: gym.Env):
    """The scripted expert action for ``env`` (any wrapper of a uno-gym environment)."""
    return env.unwrapped.autopilot()


def policy_expert(env: gym.Env):
    """The expert action the policy is trained to imitate: the environment's ``policy_expert`` where it has
    one (Navigate: the route on the policy's own map), else the privileged ``autopilot``."""
    base = env.unwrapped
    return base.policy_expert() if hasattr(base, "policy_expert") else base.autopilot()


ENV_IDS = tuple(_ENTRY_POINTS)

__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "DriveEnv", "NavigateEnv", "UnoMujocoEnv", "autopilot", "policy_expert",
           "register_envs"]
