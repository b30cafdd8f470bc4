"""Training-time perception noise: make the oracle's one-hot maps look like a segmentation network's output.

Why: the policy is trained ONCE, on ground-truth maps (``PerceptionObservation(front_end="oracle")``) plus this
augmentation, under in-distribution conditions only (fog 0 and 50), and the SAME weights are then evaluated
with every front-end (rgb, depth, the fusion baselines, UNO). Training one policy per front-end would mix
two effects — perception quality and how well each policy happened to train — and would cost a run per
front-end; a single policy makes the comparison about perception alone. Raw one-hot maps would make that
policy brittle to any soft or wrong prediction, so the maps are softened and corrupted the way learned
networks err: lower confidence (random temperature on log-probabilities plus per-pixel logit noise), a mix
with the uniform distribution, blobs of wrong class, and optional spatial blur at boundaries.

Randomness comes from a generator seeded from the reset seed (or the environment's ``np_random_seed``), so
runs are reproducible without drawing from — and so perturbing — the environment's own random stream.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

_TAG = 0xA06E  # separates the augmentation stream from others seeded with the same number


def _box_blur(p: np.ndarray) -> np.ndarray:
    """3x3 mean filter per channel with edge padding (keeps per-pixel sums)."""
    h, w = p.shape[1:]
    q = np.pad(p, ((0, 0), (1, 1), (1, 1)), mode="edge")
    return sum(q[:, dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)) / 9.0


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=0, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=0, keepdims=True)


def augment_semantic(p: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """One noisy copy of a (C, h, w) probability map; ``strength`` 0 returns it unchanged, about 1 is heavy.

    Steps: class flips in ``~Poisson(2 s)`` disc-shaped blobs, 3x3 blur with probability ``s/2``, softmax of
    ``log(p)/T + noise`` with ``T ~ 1 + U(0, 3 s)`` and noise ``~N(0, U(0, s)^2)``, then a mix with the uniform
    distribution of weight ``U(0, 0.2 s)``. The result is float32, in [0, 1] and sums to one over C.
    """
    if strength < 0:
        raise ValueError(f"strength must be non-negative, got {strength}")
    if strength == 0:
        return p
    c, h, w = p.shape
    q = p.astype(np.float64, copy=True)
    yy, xx = np.mgrid[:h, :w]
    for _ in range(rng.poisson(2.0 * strength)):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        r = rng.uniform(0.5, max(1.0, 0.15 * min(h, w)))
        blob = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
        q[:, blob] = 0.0
        q[rng.integers(c), blob] = 1.0
    if rng.random() < 0.5 * min(strength, 1.0):
        q = _box_blur(q)
    temperature = 1.0 + rng.uniform(0.0, 3.0 * strength)
    sigma = rng.uniform(0.0, strength)
    q = _softmax(np.log(q + 1e-4) / temperature + sigma * rng.standard_normal(q.shape))
    mix = rng.uniform(0.0, 0.2 * min(strength, 1.0))
    q = (1.0 - mix) * q + mix / c
    q /= q.sum(axis=0, keepdims=True)
    return np.clip(q, 0.0, 1.0).astype(np.float32)


class PerceptionNoise(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Apply ``augment_semantic`` to ``obs["semantic"]`` (on top of ``PerceptionObservation(front_end="oracle")``).

    Each episode draws a noise level ``U(0, 1)`` that scales ``strength``, so training sees nearly clean
    episodes as well as heavily corrupted ones, as under a range of real conditions.
    """

    def __init__(self, env: gym.Env, strength: float = 0.5) -> None:
        if not 0 <= float(strength):
            raise ValueError(f"strength must be non-negative, got {strength}")
        if "semantic" not in getattr(env.observation_space, "spaces", {}):
            raise ValueError("PerceptionNoise needs a 'semantic' observation (wrap with PerceptionObservation first)")
        gym.utils.RecordConstructorArgs.__init__(self, strength=strength)
        gym.ObservationWrapper.__init__(self, env)
        self.strength = float(strength)
        self._rng: np.random.Generator | None = None
        self._level = 1.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([int(seed) % 2**63, _TAG])
        obs, info = self.env.reset(seed=seed, options=options)
        if self._rng is None:
            base = int(self.env.np_random_seed)
            self._rng = np.random.default_rng([base % 2**63, _TAG] if base >= 0 else None)
        self._level = float(self._rng.uniform())
        return self.observation(obs), info

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Noisy copy of the observation's semantic map (``state`` untouched)."""
        if self._rng is None:
            raise RuntimeError("call reset() before step()")
        out = dict(observation)
        out["semantic"] = augment_semantic(observation["semantic"], self.strength * self._level, self._rng)
        return out
