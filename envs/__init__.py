"""MuJoCo environments of uno-gym; importing ``uno_gym`` registers them with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from uno_gym.catalog import ENV_IDS, ENVS

from .base import UnoMujocoEnv
from .drive import DriveEnv
from .navigate import NavigateEnv

MAX_EPISODE_STEPS = {e.id: e.max_episode_steps for e in ENVS}
"""Step limits (TimeLimit truncation) per environment id, from the catalogue."""


def register_envs() -> None:
    """Register every uno-gym id of the catalogue with Gymnasium (idempotent)."""
    for e in ENVS:
        if e.id not in gym.registry:
            gym.register(id=e.id, entry_point=e.entry_point, max_episode_steps=e.max_episode_steps)


def autopilot(env: gym.Env):
    """The scripted expert action for ``env`` (any wrapper of a uno-gym environment)."""
    return env.unwrapped.autopilot()


def policy_expert(env: gym.Env):
    """The expert action the policy is trained to imitate: the environment's ``policy_expert`` where it has
    one (Navigate: the route on the policy's own map), else the privileged ``autopilot``."""
    base = env.unwrapped
    return base.policy_expert() if hasattr(base, "policy_expert") else base.autopilot()


__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "DriveEnv", "NavigateEnv", "UnoMujocoEnv", "autopilot", "policy_expert",
           "register_envs"]
