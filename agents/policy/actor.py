"""Deterministic actions of a loaded SB3 policy without ``predict``'s per-call set-up.

``BaseAlgorithm.predict`` switches the whole module tree to eval mode on every call (a recursive
``train(False)`` over every submodule: about a third of a millisecond per step for the shipped policies) and
checks for API mix-ups. ``PolicyActor`` does the switch once and then runs exactly ``predict``'s arithmetic
(``obs_to_tensor``, ``_predict`` under ``no_grad``, the same clip), so its actions are bit-identical; the
study workers use it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces


class PolicyActor:
    """``act(obs)``: ``model.predict(obs, deterministic=True)[0]``, bit for bit, with eval mode set once."""

    def __init__(self, model: Any) -> None:
        self.policy = model.policy
        self.policy.set_training_mode(False)
        space = self.policy.action_space
        self._box = isinstance(space, spaces.Box)
        self._shape = space.shape

    def act(self, observation: dict | np.ndarray) -> np.ndarray:
        """The deterministic action for one (unbatched or batched) observation."""
        policy = self.policy
        if policy.training:  # someone switched it back (training code sharing the model): predict's switch
            policy.set_training_mode(False)
        obs_tensor, vectorized = policy.obs_to_tensor(observation)
        with torch.no_grad():
            actions = policy._predict(obs_tensor, deterministic=True)
        actions = actions.cpu().numpy().reshape((-1, *self._shape))
        if self._box:
            if policy.squash_output:
                actions = policy.unscale_action(actions)
            else:
                actions = np.clip(actions, policy.action_space.low, policy.action_space.high)
        return actions if vectorized else actions.squeeze(axis=0)
