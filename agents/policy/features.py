"""The policy's feature extractor: a small CNN over the semantic map next to an MLP over the state vector."""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class SemanticStateExtractor(BaseFeaturesExtractor):
    """Features for ``Dict(semantic=(C,h,w) probabilities, state=(n,))`` observations.

    The semantic map goes through conv 5x5/2 -> 32, conv 3x3/2 -> 64, conv 3x3/2 -> 64, flatten, linear ->
    ``cnn_dim``, ReLU; the state through linear -> ``state_dim``, ReLU; the two are concatenated.
    ``features_dim=None`` keeps that concatenation (``cnn_dim + state_dim``); an int adds a linear + ReLU head to
    that size. Probabilities are already in [0, 1], so no input scaling is applied.
    """

    def __init__(self, observation_space: spaces.Dict, cnn_dim: int = 128, state_dim: int = 32,
                 features_dim: int | None = None) -> None:
        sem = observation_space["semantic"]
        state = observation_space["state"]
        if len(sem.shape) != 3:
            raise ValueError(f"semantic must be (C, h, w), got {sem.shape}")
        out_dim = int(features_dim) if features_dim is not None else cnn_dim + state_dim
        super().__init__(observation_space, features_dim=out_dim)
        c = sem.shape[0]
        self.cnn = nn.Sequential(
            nn.Conv2d(c, 32, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.cnn(torch.zeros(1, *sem.shape)).shape[1]
        self.cnn_head = nn.Sequential(nn.Linear(n_flat, cnn_dim), nn.ReLU())
        self.state_mlp = nn.Sequential(nn.Linear(int(state.shape[0]), state_dim), nn.ReLU())
        self.head = (nn.Identity() if features_dim is None
                     else nn.Sequential(nn.Linear(cnn_dim + state_dim, out_dim), nn.ReLU()))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, C, h, w) semantic + (B, n) state -> (B, features_dim)."""
        a = self.cnn_head(self.cnn(observations["semantic"].float()))
        b = self.state_mlp(observations["state"].float())
        return self.head(torch.cat([a, b], dim=1))
