"""The one PPO construction: SB3's ``MultiInputPolicy`` over ``SemanticStateExtractor``, sized by ``PolicyConfig``."""

from __future__ import annotations

from typing import Any

from .config import PolicyConfig
from .features import SemanticStateExtractor


def new_ppo(env: Any, cfg: PolicyConfig, device: str | None = None, tensorboard_log: str | None = None):
    """A fresh PPO model for ``env`` (a Gym env or VecEnv) with ``cfg``'s hyper-parameters and architecture."""
    from stable_baselines3 import PPO

    return PPO(
        "MultiInputPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
        learning_rate=cfg.learning_rate, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef, clip_range=cfg.clip_range, max_grad_norm=cfg.max_grad_norm,
        tensorboard_log=tensorboard_log, seed=cfg.seed, device=device or cfg.device, verbose=0,
        policy_kwargs={
            "features_extractor_class": SemanticStateExtractor,
            "features_extractor_kwargs": {"cnn_dim": cfg.cnn_dim, "state_dim": cfg.state_dim,
                                          "features_dim": cfg.features_dim},
            "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
        },
    )
