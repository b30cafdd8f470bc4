"""Count the scenes (environment resets) of the splits the shipped perception weights were trained on.

Those splits came from the collector of commit b2360e6 and before, which ran one episode per 240-frame chunk
and reset only when it ended, and stored no scene ids. Its frames are deterministic in (seed, split, chunk), so
replaying its control loop (sensors not rendered) counts its resets exactly. Run from the repository root:

    python docs/results/perception/legacy/count_scenes.py > docs/results/perception/legacy/scenes.jsonl
"""

from __future__ import annotations

import json
import subprocess
import types

import gymnasium as gym

import uno_gym
from uno_gym.perception.dataset import DatasetMeta

LEGACY_COMMIT = "b2360e6"
SPLITS = (("uno_gym/Drive-v0", 6000, "train"), ("uno_gym/Drive-v0", 480, "val"), ("uno_gym/Drive-v0", 600, "test"),
          ("uno_gym/Navigate-v0", 6000, "train"), ("uno_gym/Navigate-v0", 480, "val"),
          ("uno_gym/Navigate-v0", 600, "test"))
"""The splits of the shipped weights' manifests (``data.commands``)."""


def legacy_collector() -> types.ModuleType:
    """The collector module as it was at ``LEGACY_COMMIT`` (its relative imports resolve to today's package)."""
    source = subprocess.run(["git", "show", f"{LEGACY_COMMIT}:uno_gym/perception/collect.py"], check=True,
                            capture_output=True, text=True).stdout
    module = types.ModuleType("uno_gym.perception._legacy_collect")
    module.__package__ = "uno_gym.perception"
    exec(compile(source, "legacy_collect.py", "exec"), module.__dict__)  # noqa: S102 - our own history
    return module


def count_resets(legacy: types.ModuleType, env_id: str, frames: int, split: str) -> int:
    """Resets the legacy collector makes for one split (seed 0, 64x64, 240-frame chunks)."""
    probe = gym.make(env_id, width=64, height=64)
    u = probe.unwrapped
    meta = DatasetMeta(env_id=env_id, split=split, frames=frames, chunk_frames=240, seed=0, width=64, height=64,
                       max_depth=u.max_depth, fog_levels=legacy.SPLIT_FOGS[split], class_names=tuple(u.class_names),
                       class_colors=tuple(tuple(int(x) for x in c) for c in u.class_colors),
                       package_version=uno_gym.__version__)
    probe.close()
    resets = 0
    make = gym.make

    def counting_make(*args, **kwargs):
        env = make(*args, **kwargs)
        reset = env.reset

        def counted(*a, **k):
            nonlocal resets
            resets += 1
            return reset(*a, **k)

        env.reset = counted
        env.unwrapped.render_sensors = lambda fog: (0, 0, 0)  # frames are not needed, only the control loop
        return env

    gym.make = counting_make
    try:
        for i in range(meta.num_chunks):
            legacy.collect_chunk(env_id, meta, i)
    finally:
        gym.make = make
    return resets


if __name__ == "__main__":
    legacy = legacy_collector()
    for env_id, frames, split in SPLITS:
        print(json.dumps({"env_id": env_id, "split": split, "frames": frames, "commit": LEGACY_COMMIT,
                          "scenes": count_resets(legacy, env_id, frames, split)}), flush=True)
