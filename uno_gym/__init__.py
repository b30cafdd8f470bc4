"""uno-gym: MuJoCo RGB-D environments with sensor degradation, and UNO uncertainty-aware fusion.

Importing the package registers ``uno_gym/Drive-v0`` and ``uno_gym/Navigate-v0`` with Gymnasium.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

from uno_gym.envs import register_envs  # noqa: E402

register_envs()

__all__ = ["__version__", "register_envs"]
