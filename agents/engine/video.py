"""The study's side-by-side GIF: one episode per front-end under one condition, chase views in a row."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

VIDEO_CONDITION = "snow"


def record_video(cfg: Any, policy: Any, front_ends: dict, path: Path, condition: str = VIDEO_CONDITION) -> None:
    """One episode per front-end under ``condition``, chase views side by side, as a GIF; the inset in each
    panel's corner is the front-end's fused segmentation (argmax of the semantic map the policy sees)."""
    import cv2
    import imageio.v2 as imageio

    import uno_gym  # noqa: F401
    from uno_gym.agents.policy.actor import PolicyActor
    from uno_gym.wrappers import PerceptionObservation

    actor = PolicyActor(policy)
    panels = []
    for name, fe in front_ends.items():
        env = PerceptionObservation(gym.make(cfg.env_id, render_mode="rgb_array", render_size=128, **cfg.env_kwargs), fe,
                                    (cfg.semantic_size, cfg.semantic_size))
        obs, _ = env.reset(seed=cfg.seed, options={"condition": condition})
        frames = []
        for _ in range(cfg.video_steps):
            obs, _, term, trunc, info = env.step(actor.act(obs))
            frame = env.render().copy()
            belief = env.unwrapped.class_colors[obs["semantic"].argmax(0)]  # what the policy is told it sees
            frame[:48, -48:] = cv2.resize(belief, (48, 48), interpolation=cv2.INTER_NEAREST)
            cv2.putText(frame, name, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
            if term or trunc:
                tag = "success" if info.get("is_success") else "collision" if info.get("collision") else "fail"
                cv2.putText(frame, tag, (3, 124), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
                frames.append(frame)
                break
            frames.append(frame)
        env.close()
        panels.append(frames)
    length = max(len(p) for p in panels)
    video = [np.concatenate([p[min(t, len(p) - 1)] for p in panels], axis=1) for t in range(length)]
    imageio.mimsave(path, video, duration=0.1, loop=0)
