"""uno-gym: MuJoCo RGB-D environments with sensor degradation, and UNO uncertainty-aware fusion.

Importing the package registers ``uno_gym/Drive-v0`` and ``uno_gym/Navigate-v0`` with Gymnasium.
It also sets two rendering defaults before any GL library loads, never overriding a value the user set:
``MUJOCO_GL=egl`` (headless rendering) and ``LP_NUM_THREADS=0`` (Mesa llvmpipe renders in the calling
thread: a single env is no slower, and processes forked after a render, such as
``gym.make_vec(..., vectorization_mode="async")`` workers, do not hang on llvmpipe's dead render threads).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

from uno_gym.catalog import VERSION as __version__  # noqa: E402
from uno_gym.envs import register_envs  # noqa: E402
from uno_gym.plugins import (  # noqa: E402
    FrontEnd,
    check_front_end,
    load_plugins,
    register_degradation,
    register_front_end,
    register_variant,
    registry_scope,
)

_POLICY_LOADER = "uno_gym.agents.policy.load"

register_envs()  # installed plugins' entry points load on the catalogue's first query, not here


def load_policy(env: str, device: str = "cpu"):
    """The shipped policy of ``env`` (a Gymnasium id such as ``"uno_gym/Drive-v0"``, or its family ``"Drive"``),
    checked against its manifest's sha256 record, as a Stable-Baselines3 PPO (``.predict(obs, deterministic=True)``);
    a path to a policy zip or run directory loads that instead (``uno_gym.agents.policy.load.load_policy``)."""
    import importlib

    # by name, like the CLI's command table: the package's modules never import uno_gym.agents (tests/test_layers.py);
    # lazy: Stable-Baselines3 is heavy
    return importlib.import_module(_POLICY_LOADER).load_policy(env, device=device)


__all__ = ["FrontEnd", "__version__", "check_front_end", "load_plugins", "load_policy", "register_degradation",
           "register_envs", "register_front_end", "register_variant", "registry_scope"]
