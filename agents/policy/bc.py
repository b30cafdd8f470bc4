"""Behaviour-cloning warm start for PPO: imitate the environment's policy expert on the policy's own inputs.

PPO from scratch needs far more samples than a 2-core CPU affords, so the actor is first fitted to the
policy expert (``uno_gym.envs.policy_expert``; DART-style: the executed action is perturbed with noise,
the label is the clean expert action, so demonstrations include recoveries from mistakes). PPO then
fine-tunes the whole policy on the task reward. Demonstrations come from the same environment stack as PPO training.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uno_gym.envs import policy_expert


def collect_demonstrations(env, steps: int, noise: float, seed: int, progress: bool = True
                           ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``steps`` (observation, clean expert action) pairs from ``env`` executing noisy expert actions.

    Returns ``({key: (steps, *shape)}, actions (steps, action_dim) float32)``; the arrays are allocated once
    up front (each observation key keeps its dtype), so the peak memory is the result itself.
    """
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
    steps = int(steps)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    obs_buf = {k: np.empty((steps, *np.shape(v)), np.asarray(v).dtype) for k, v in obs.items()}
    actions: np.ndarray | None = None
    for t in tqdm(range(steps), desc="demonstrations", unit="step", disable=not progress):
        clean = np.asarray(policy_expert(env), np.float32)
        if actions is None:
            actions = np.empty((steps, *clean.shape), np.float32)
        for k, v in obs.items():
            obs_buf[k][t] = v
        actions[t] = clean
        executed = np.clip(clean + rng.normal(0.0, noise, clean.shape), -1, 1).astype(np.float32)
        obs, _, term, trunc, _ = env.step(executed)
        if term or trunc:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    return obs_buf, actions


def behavior_clone(model, observations: dict[str, np.ndarray], actions: np.ndarray, epochs: int = 10,
                   batch_size: int = 256, lr: float = 1e-3, log_std: float = -1.0, seed: int = 0,
                   progress: bool = True) -> dict[str, Any]:
    """Fit ``model.policy``'s action mean to ``actions`` (MSE); set the exploration log-std. Returns loss stats."""
    policy = model.policy
    policy.set_training_mode(True)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    n = len(actions)
    target_all = torch.as_tensor(actions, dtype=torch.float32)
    losses = []
    for _ in tqdm(range(epochs), desc="behaviour cloning", unit="epoch", disable=not progress):
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, batch_size):
            idx = order[i : i + batch_size].numpy()
            obs_t, _ = policy.obs_to_tensor({k: v[idx] for k, v in observations.items()})
            mean = policy.get_distribution(obs_t).distribution.mean
            loss = torch.nn.functional.mse_loss(mean, target_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / n)
    with torch.no_grad():
        if hasattr(policy, "log_std"):
            policy.log_std.fill_(log_std)
    policy.set_training_mode(False)
    return {"bc_epochs": epochs, "bc_samples": n, "bc_loss_first": losses[0], "bc_loss_last": losses[-1]}
