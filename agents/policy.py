"""Loading trained policies for inference."""

from __future__ import annotations

from pathlib import Path

from stable_baselines3 import PPO

from .features import SemanticStateExtractor  # noqa: F401  (the saved policy refers to it)


def load_policy(path: str | Path, device: str = "cpu") -> PPO:
    """Load a PPO zip (``policy.zip`` or a checkpoint) without an environment; use ``.predict(obs, deterministic=True)``.

    ``path`` may also be a run directory holding ``policy.zip``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "policy.zip"
    if not path.is_file():
        raise FileNotFoundError(f"no policy at {path}")
    return PPO.load(path, device=device)
