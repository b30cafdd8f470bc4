"""Policy-training settings (CleanRL style): one dataclass, and the per-environment defaults in one place."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from uno_gym import catalog


@dataclass
class PolicyConfig:
    """Everything that decides a PPO policy run; saved verbatim in the run's ``manifest.json``."""

    env_id: str = "uno_gym/Drive-v0"
    """Gymnasium id of the environment."""
    timesteps: int = 500_000
    """Total environment steps to train for (across all parallel environments; resuming continues up to it)."""
    seed: int = 0
    """Seed for SB3/torch/numpy and the environments (environment ``i`` gets ``seed + i``)."""
    n_envs: int = 2
    """Parallel environments."""
    vec_env: str = "auto"
    """``"dummy"`` (in-process), ``"subproc"`` (one process per environment) or ``"auto"`` (subproc if n_envs > 1)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for ``gym.make(env_id, ...)`` (e.g. width/height)."""
    n_steps: int = 512
    """PPO rollout length per environment between updates."""
    batch_size: int = 128
    """PPO minibatch size."""
    n_epochs: int = 10
    """PPO optimisation epochs per rollout."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value-loss coefficient."""
    clip_range: float = 0.2
    """PPO clipping range."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    net_arch: tuple[int, ...] = (128, 128)
    """Hidden layers of the policy and value heads (each its own) after the feature extractor."""
    cnn_dim: int = 128
    """Output width of the semantic-map CNN."""
    state_dim: int = 32
    """Output width of the state MLP."""
    features_dim: int | None = None
    """Features size; ``None`` keeps ``cnn_dim + state_dim`` (no extra projection layer)."""
    semantic_size: int = 32
    """Side of the square semantic map the policy sees (area-averaged from the camera frame)."""
    augment_strength: float = 0.5
    """Perception-noise augmentation on oracle maps (0 off, ~1 heavy); only used with the oracle front-end."""
    train_fogs: tuple[float, ...] = catalog.TRAIN_FOGS
    """Fog levels drawn uniformly per training episode (the in-distribution conditions)."""
    bc_steps: int = 0
    """Autopilot demonstration steps for the behaviour-cloning warm start before PPO (0: PPO from scratch)."""
    bc_epochs: int = 10
    """Epochs of behaviour cloning over the demonstrations."""
    bc_noise: float = 0.3
    """Std of the noise added to executed autopilot actions while collecting demonstrations (labels stay clean)."""
    checkpoint_freq: int = 50_000
    """Save a checkpoint every this many total environment steps (and at the end)."""
    device: str = "auto"
    """Torch device for the policy."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly copy (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        """Inverse of ``to_dict``; unknown keys are an error."""
        return merged(cls(), data)


ENV_DEFAULTS: dict[str, dict[str, Any]] = {e.id: dict(e.policy_overrides) for e in catalog.ENVS}
"""Per-environment overrides of the ``PolicyConfig`` defaults, keyed by env id (from the catalogue)."""

_TUPLE_FIELDS = {"net_arch", "train_fogs"}


def merged(base: PolicyConfig, overrides: dict[str, Any]) -> PolicyConfig:
    """A copy of ``base`` with ``overrides`` applied field by field; dict fields merge key by key."""
    names = {f.name for f in dataclasses.fields(PolicyConfig)}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown PolicyConfig fields {sorted(unknown)}; valid: {', '.join(sorted(names))}")
    values = {}
    for name in names:
        value = getattr(base, name)
        if name in overrides:
            new = overrides[name]
            if isinstance(value, dict):
                value = {**value, **(new or {})}
            elif name in _TUPLE_FIELDS:
                value = tuple(new)
            else:
                value = new
        elif isinstance(value, dict):
            value = dict(value)
        values[name] = value
    return PolicyConfig(**values)


def config_for(env_id: str, **overrides: Any) -> PolicyConfig:
    """Defaults, then ``ENV_DEFAULTS[env_id]``, then ``overrides`` — each merged field by field."""
    cfg = merged(PolicyConfig(env_id=env_id), ENV_DEFAULTS.get(env_id, {}))
    return merged(cfg, overrides)
