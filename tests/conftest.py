"""Shared tiny artefacts for the end-to-end tests: a perception study and a policy, built once per session."""

from __future__ import annotations

import pytest

ENV = "uno_gym/Navigate-v0"
TINY_MODEL = {"width": 4, "tempnet_width": 2, "fusenet_width": 4, "ssma_width": 4}


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Tiny tensors: intra-op threads only add contention on a shared 2-core machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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
        collect(ENV, str(data), n, split, seed=0, width=32, height=32, chunk_frames=12, progress=False)
    cfg = TrainConfig(epochs=1, tempnet_epochs=1, batch_size=8, mc_samples=2, model=ModelConfig(**TINY_MODEL))
    manifest = train_perception(data, root / "weights", cfg, progress=False, command="test")
    results = evaluate_perception(root / "weights", data, root / "eval", progress=False)
    return root, manifest, results
