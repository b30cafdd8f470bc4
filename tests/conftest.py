"""Shared tiny artefacts for the end-to-end tests: a perception study and a policy, built once per session."""

from __future__ import annotations

import json

import numpy as np
import pytest

ENV = "uno_gym/Navigate-v0"
TINY_MODEL = {"width": 4, "tempnet_width": 2, "fusenet_width": 4, "ssma_width": 4}


def pytest_collection_modifyitems(config, items):
    """Tests that use the trained tiny artefacts, pools or Ray are ``slow`` (``pytest -m "not slow"`` skips them)."""
    heavy = {"tiny_policy", "tiny_study", "trained", "straight"}  # fixtures that train something
    for item in items:
        if heavy & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Tiny tensors: intra-op threads only add contention on a shared 2-core machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class FixedDelta:
    """A calibrator stand-in returning given δ (E, B), whatever the metrics (what ``uno_fuse`` calls)."""

    metrics = ("entropy",)

    def __init__(self, delta):
        import torch

        self.delta = torch.as_tensor(delta, dtype=torch.float32)

    def __call__(self, values):
        return self.delta


@pytest.fixture
def fixed_delta():
    """``fixed_delta([[δ_rgb], [δ_depth]])``: a calibrator whose δ is fixed, to test the fusion rules alone."""
    return FixedDelta


TINY_POLICY = {"n_envs": 1, "vec_env": "dummy", "n_steps": 64, "batch_size": 32, "n_epochs": 1, "checkpoint_freq": 64,
               "semantic_size": 16, "env_kwargs": {"width": 32, "height": 32}, "net_arch": (16,), "cnn_dim": 16,
               "state_dim": 8, "bc_steps": 64, "bc_epochs": 1}
"""A policy small enough to train in seconds (PPO + behaviour-cloning warm start, 32x32 frames)."""


@pytest.fixture(scope="session")
def tiny_policy(tmp_path_factory):
    """One tiny trained policy for the whole test run (path of its policy.zip)."""
    from uno_gym.agents.policy.config import config_for
    from uno_gym.agents.policy.ppo import train_policy

    out = tmp_path_factory.mktemp("policy")
    return train_policy(config_for(ENV, timesteps=128, seed=0, **TINY_POLICY), out, progress=False)


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory):
    """Collect -> train -> calibrate -> evaluate at 32x32 with tiny widths; returns (root, manifest, results)."""
    from uno_gym.models.config import ModelConfig
    from uno_gym.perception.collect import collect
    from uno_gym.perception.evaluate import evaluate_perception
    from uno_gym.perception.train import TrainConfig, train_perception

    root = tmp_path_factory.mktemp("study")
    data = root / "data"
    for split, n in (("train", 24), ("val", 12), ("test", 12)):
        collect(ENV, str(data), n, split, seed=0, width=32, height=32, chunk_frames=12, progress=False,
                scene_frames=4 if split == "train" else None)  # six train scenes: varied enough to learn from
    cfg = TrainConfig(epochs=1, tempnet_epochs=1, batch_size=8, mc_samples=2, model=ModelConfig(**TINY_MODEL))
    manifest = train_perception(data, root / "weights", cfg, progress=False, command="test")
    # the -cl front-ends' loop calibration, here simply the split's statistics with link power 2 (the real one
    # comes from policy rollouts: `uno-gym calibrate loop`, tested on its own)
    from uno_gym.agents.calibrate.loop import write_loop_calibration
    from uno_gym.uncertainty import CalibrationStats

    split = CalibrationStats.load(root / "weights" / "calibration.json")
    write_loop_calibration(root / "weights", split, 2.0, {"rule": "test"}, {"command": "test"})
    from uno_gym.agents.calibrate.choose_link import write_choice

    write_choice(root / "weights", 6.0, {"rule": "test"})  # the -gd front-ends' relative link power
    # the -gdc front-end's consistency statistics (normally `uno-gym calibrate consistency`) and its k
    from uno_gym.agents.calibrate.consistency import fit_consistency, write_consistency

    spread = np.array([0.05, 0.1, 0.15])  # the experts' clean disagreement
    write_consistency(root / "weights", fit_consistency(spread, split.num_classes), {"command": "test"})
    write_choice(root / "weights", 2.0, {"rule": "test"}, "uno++-gdc")
    manifest = json.loads((root / "weights" / "manifest.json").read_text())
    results = evaluate_perception(root / "weights", data, root / "eval", progress=False)
    return root, manifest, results
