"""Perception must not depend on batch size or backend on real frames (random inputs do not show it).

The shipped Drive depth expert fails this today: at batch 1 the eager modules give a map that differs from
their own batched output on about 10 % of a rendered frame's pixels (``benchmarks/backend_agreement.py``:
7.7 % of the test split). The strict xfail records the defect and turns red once it is fixed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import uno_gym  # noqa: F401  (registers the environments)
from uno_gym.perception.loader import load_front_end

AGREEMENT = 0.999
"""Share of pixels whose class must not move with batch size or backend."""


def _frame(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=1000)
    env.close()
    return obs["rgb"][None], obs["depth"][None]


def _agreement(name: str, env_id: str) -> tuple[float, float]:
    """(eager batch 1 vs eager batch 8, fast batch 1 vs eager batch 8) argmax agreement on one rendered frame."""
    rgb, depth = _frame(env_id)
    eager = load_front_end(name, env_id, backend="eager")
    batched = eager.predict(np.repeat(rgb, 8, 0), np.repeat(depth, 8, 0))[0][:1].argmax(1)
    single = eager.predict(rgb, depth)[0].argmax(1)
    fast = load_front_end(name, env_id, backend="auto").predict(rgb, depth)[0].argmax(1)
    return float((single == batched).mean()), float((fast == batched).mean())


@pytest.mark.parametrize("name, env_id", [("rgb", "uno_gym/Drive-v0"), ("depth", "uno_gym/Navigate-v0"),
                                          ("rgb", "uno_gym/Navigate-v0")])
def test_shipped_expert_maps_do_not_depend_on_batch_or_backend(name, env_id):
    single, fast = _agreement(name, env_id)
    assert single >= AGREEMENT and fast >= AGREEMENT


@pytest.mark.xfail(strict=True, reason="known defect: the shipped Drive depth expert's maps change with "
                                       "the convolution's rounding (eager batch 1 vs batched: ~90 % of pixels agree)")
def test_shipped_drive_depth_expert_does_not_depend_on_batch_or_backend():
    single, fast = _agreement("depth", "uno_gym/Drive-v0")
    assert single >= AGREEMENT and fast >= AGREEMENT
