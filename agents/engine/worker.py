"""One study worker: builds its envs, front-ends and policy once, then runs whole episodes."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym.agents.engine.plan import Task
from uno_gym.catalog import ORACLE


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs to build its env, front-ends and policy (picklable)."""

    env_id: str
    policy: str
    env_kwargs: dict = field(default_factory=dict)
    semantic_size: int = 32
    weights: str | None = None
    plugins: tuple[str, ...] = ()
    """Plugin modules to import in the worker before building anything (``--plugins``)."""
    perception_backend: str = "auto"
    """``load_front_end(backend=...)`` of the learned front-ends."""



def scene_hash(env: Any) -> str:
    """Short hash of the compiled scene and the initial state (equal across front-ends for one seed)."""
    base = env.unwrapped
    m, d = base.model, base.data
    h = hashlib.sha1()
    for arr in (m.geom_type, m.geom_size, m.geom_pos, m.geom_quat, m.geom_rgba, m.body_pos, m.body_quat, d.qpos):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def run_episode(env: Any, policy: Any, task: Task) -> dict:
    """Run one episode of ``task`` on a ``PerceptionObservation`` env with ``policy`` (a ``PolicyActor``); the
    per-episode record."""
    obs, _ = env.reset(seed=task.seed, options={"condition": task.condition})
    record = {"condition": task.condition, "front_end": task.front_end, "seed": task.seed, "episode": task.index,
              "scene_hash": scene_hash(env)}
    ret, steps, dev = 0.0, 0, {}
    while True:
        obs, reward, term, trunc, info = env.step(policy.act(obs))
        ret += float(reward)
        steps += 1
        for name, v in info.get("deviation", {}).items():
            dev[name] = dev.get(name, 0.0) + float(v)
        if term or trunc:
            break
    record.update({"success": bool(info.get("is_success", False)), "collision": bool(info.get("collision", False)),
                   "return": ret, "steps": steps, "deviation": {k: v / steps for k, v in dev.items()},
                   "reused_from": None})
    return record


class EpisodeWorker:
    """Holds envs (one without RGB-D for the oracle), front-ends and the policy; runs one task at a time."""

    def __init__(self, spec: WorkerSpec) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        import torch

        from uno_gym.agents.policy.actor import PolicyActor
        from uno_gym.agents.policy.load import load_policy
        from uno_gym.plugins import load_plugins

        load_plugins(spec.plugins)  # before any front-end or condition name is looked up

        torch.set_num_threads(1)
        self.spec = spec
        self.policy = PolicyActor(load_policy(spec.policy))
        self._envs: dict[str, Any] = {}
        self._front_ends: dict[str, Any] = {}

    def _front_end(self, name: str, num_classes: int):
        if name not in self._front_ends:
            from uno_gym.perception import load_front_end
            from uno_gym.perception.frontend import OracleFrontEnd

            if name == ORACLE:
                self._front_ends[name] = OracleFrontEnd(num_classes)
            else:
                family = catalog.env_family(self.spec.env_id)
                self._front_ends[name] = load_front_end(name, env=family, weights=self.spec.weights,
                                                        backend=self.spec.perception_backend)
        return self._front_ends[name]

    def env(self, front_end: str):
        """The perception-wrapped env for ``front_end`` (built once per worker)."""
        if front_end not in self._envs:
            import gymnasium as gym

            import uno_gym  # noqa: F401  (registers the envs)
            from uno_gym.wrappers import PerceptionObservation

            kwargs = dict(self.spec.env_kwargs)
            if front_end == ORACLE:
                kwargs["render_rgbd"] = False  # ground truth only: one segmentation pass, no RGB-D
            else:
                kwargs["render_segmentation"] = False  # learned perception never reads the ground truth
            base = gym.make(self.spec.env_id, **kwargs)
            size = (self.spec.semantic_size, self.spec.semantic_size)
            self._envs[front_end] = PerceptionObservation(
                base, self._front_end(front_end, len(base.unwrapped.class_names)), size)
        return self._envs[front_end]

    def run(self, task: Task) -> dict:
        """Run one episode."""
        return run_episode(self.env(task.front_end), self.policy, task)

    def close(self) -> None:
        """Close the envs."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()
