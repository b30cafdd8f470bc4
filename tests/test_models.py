"""Segmentation networks, TempNet, learned-fusion baselines, config and input preprocessing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uno_gym.models import (
    KINDS,
    SSMA,
    FuseNet,
    ModelConfig,
    SegNet,
    SSMABlock,
    TempNet,
    build,
    count_parameters,
    tempnet_loss,
)
from uno_gym.preprocess import to_tensors

TINY = ModelConfig(width=4, depth=2, tempnet_width=2, fusenet_width=4, ssma_width=4)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.mark.parametrize("size", [(32, 32), (64, 64), (48, 64)])
def test_segnet_output_shapes(size):
    model = SegNet(3, 5, width=4, depth=3).eval()
    assert model(torch.rand(2, 3, *size)).shape == (2, 5, *size)


@pytest.mark.parametrize("size", [(16, 16), (32, 48)])
def test_all_kinds_output_shapes(size):
    rgb, depth = torch.rand(2, 3, *size), torch.rand(2, 1, *size)
    for kind in KINDS:
        model = build(kind, TINY, num_classes=4).eval()
        out = model(rgb, depth) if kind in ("fusenet", "ssma") else model(rgb if kind.endswith("rgb") else depth)
        expected = (2, 1, *size) if kind.startswith("tempnet") else (2, 4, *size)
        assert out.shape == expected, kind


def test_segnet_rejects_bad_inputs():
    model = SegNet(3, 5, width=4, depth=3)
    with pytest.raises(ValueError, match="divisible by 8"):
        model(torch.rand(1, 3, 20, 32))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        model(torch.rand(1, 1, 32, 32))
    with pytest.raises(ValueError, match="divisible by 4"):
        TempNet(1, width=2)(torch.rand(1, 1, 18, 16))
    with pytest.raises(ValueError, match="differ in size"):
        FuseNet(3, width=4, depth=2)(torch.rand(1, 3, 16, 16), torch.rand(1, 1, 16, 20))
    with pytest.raises(ValueError, match="depth"):
        SSMA(3, width=4, depth=2)(torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16))


def test_segnet_eval_is_deterministic_and_mc_samples_differ():
    model = SegNet(1, 3, width=4, depth=2, dropout=0.3)
    model.train()
    x = torch.rand(2, 1, 16, 16)
    samples = model.mc_samples(x, 4)
    assert samples.shape == (4, 2, 3, 16, 16)
    assert not torch.allclose(samples[0], samples[1])
    assert model.training and all(m.training for m in model.modules())  # flags restored
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(x), model(x))
    assert not any(m.training for m in model.modules())
    # batch norm stays in eval mode while sampling: with dropout off, samples equal the eval output
    no_drop = SegNet(1, 3, width=4, depth=2, dropout=0.0).eval()
    s = no_drop.mc_samples(x, 3)
    with torch.no_grad():
        ref = no_drop(x)
    assert all(torch.allclose(s[t], ref, atol=1e-6) for t in range(3))


def test_tempnet_positive_and_floor():
    net = TempNet(3, width=2, floor=0.3).eval()
    with torch.no_grad():
        t = net(torch.rand(3, 3, 16, 16) * 10 - 5)
    assert t.shape == (3, 1, 16, 16) and (t >= 0.3).all()
    with pytest.raises(ValueError, match="positive"):
        TempNet(3, floor=0.0)


def test_tempnet_training_leaves_the_expert_frozen():
    expert = SegNet(3, 4, width=4, depth=2).eval()
    for p in expert.parameters():
        p.requires_grad_(False)
    tempnet = TempNet(3, width=2)
    x, labels = torch.rand(2, 3, 16, 16), torch.randint(0, 4, (2, 16, 16))
    labels[0, 0, 0] = -1
    logits = expert(x)
    loss = tempnet_loss(logits, tempnet(x), labels)
    loss.backward()
    assert torch.isfinite(loss)
    assert all(p.grad is None for p in expert.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in tempnet.parameters())
    # even a trainable expert receives no gradient: its logits are detached in the loss
    expert2 = SegNet(3, 4, width=4, depth=2).eval()
    tempnet_loss(expert2(x), tempnet(x), labels).backward()
    assert all(p.grad is None for p in expert2.parameters())


def test_tempnet_loss_matches_cross_entropy_and_checks_shapes():
    logits = torch.randn(2, 3, 4, 4)
    t = torch.full((2, 1, 4, 4), 2.0)
    labels = torch.randint(0, 3, (2, 4, 4))
    ref = torch.nn.functional.cross_entropy(logits * 2, labels)
    assert torch.allclose(tempnet_loss(logits, t, labels), ref)
    with pytest.raises(ValueError, match="does not match"):
        tempnet_loss(logits, torch.ones(2, 1, 2, 2), labels)


def test_ssma_block_gate_is_never_narrower_than_min_gate():
    # 2C // eta would be 1 channel at C = 8: a rank-1 gate; the floor keeps 8 hidden channels
    assert SSMABlock(8, eta=16).gate[0].out_channels == 8
    assert SSMABlock(128, eta=16).gate[0].out_channels == 16  # wide features: eta decides, as in AdapNet++
    assert SSMABlock(2, eta=16).gate[0].out_channels == 4  # never wider than the concatenation
    assert SSMABlock(8, eta=16, min_gate=1).gate[0].out_channels == 1  # the legacy, un-floored block
    block = SSMABlock(2, eta=16)
    assert block(torch.rand(1, 2, 4, 4), torch.rand(1, 2, 4, 4)).shape == (1, 2, 4, 4)
    with pytest.raises(ValueError, match="eta"):
        SSMABlock(4, eta=0)
    with pytest.raises(ValueError, match="min_gate"):
        SSMABlock(4, min_gate=0)


def test_default_ssma_gates_are_real_gates():
    model = build("ssma", ModelConfig(), 10)
    blocks = [m for m in model.modules() if isinstance(m, SSMABlock)]
    assert len(blocks) == ModelConfig().depth + 1  # every skip and the bottleneck
    assert min(b.hidden_channels for b in blocks) >= 8


def test_default_parameter_counts_are_comparable():
    cfg = ModelConfig()
    experts = count_parameters(build("rgb", cfg, 6)) + count_parameters(build("depth", cfg, 6))
    assert 20_000 <= count_parameters(build("rgb", cfg, 6)) <= 400_000
    fusions = {kind: count_parameters(build(kind, cfg, 6)) for kind in ("fusenet", "ssma")}
    for kind, n in fusions.items():  # within +-25% of the two experts together (equal-effort baselines)
        assert abs(n - experts) / experts <= 0.25, kind
    assert abs(fusions["fusenet"] - fusions["ssma"]) / fusions["ssma"] < 0.05  # and the same budget as each other
    assert count_parameters(build("tempnet_rgb", cfg)) < count_parameters(build("rgb", cfg, 6)) / 5


def test_build_errors():
    with pytest.raises(ValueError, match="unknown model kind"):
        build("lidar", TINY, 3)
    with pytest.raises(ValueError, match="num_classes"):
        build("rgb", TINY)


def test_count_parameters_trainable_only():
    m = SegNet(1, 2, width=2, depth=1)
    total = count_parameters(m)
    m.classifier.weight.requires_grad_(False)
    assert count_parameters(m, trainable_only=True) == total - m.classifier.weight.numel()


# ---------------------------------------------------------------- preprocessing


def test_to_tensors_single_and_batch():
    rgb = np.full((8, 12, 3), 255, np.uint8)
    depth = np.full((8, 12, 1), 5.0, np.float32)
    r, d = to_tensors(rgb, depth, max_depth=10.0)
    assert r.shape == (1, 3, 8, 12) and d.shape == (1, 1, 8, 12)
    assert r.dtype == d.dtype == torch.float32
    assert torch.allclose(r, torch.ones(())) and torch.allclose(d, torch.full((), 0.5))
    rgb_b = np.random.default_rng(0).integers(0, 256, (4, 8, 12, 3), dtype=np.uint8)
    depth_b = np.stack([depth] * 4)
    depth_b[0, 0, 0, 0], depth_b[0, 0, 1, 0], depth_b[0, 0, 2, 0] = np.nan, -3.0, np.inf
    depth_b[1, 0, 0, 0] = 1e6
    r, d = to_tensors(rgb_b, depth_b, 10.0)
    assert r.shape == (4, 3, 8, 12) and torch.allclose(r[2, 1] * 255, torch.from_numpy(rgb_b[2, :, :, 1]).float())
    assert d[0, 0, 0, :3].tolist() == [0.0, 0.0, 1.0] and d[1, 0, 0, 0] == 1.0
    assert d.min() >= 0 and d.max() <= 1


def test_to_tensors_errors():
    rgb = np.zeros((8, 8, 3), np.uint8)
    depth = np.zeros((8, 8, 1), np.float32)
    with pytest.raises(ValueError, match="uint8"):
        to_tensors(rgb.astype(np.float32), depth, 10.0)
    with pytest.raises(ValueError, match=r"rgb must be \(H, W, 3\)"):
        to_tensors(np.zeros((8, 8), np.uint8), depth, 10.0)
    with pytest.raises(ValueError, match="depth must be"):
        to_tensors(rgb, np.zeros((8, 8, 3), np.float32), 10.0)
    with pytest.raises(ValueError, match="max_depth"):
        to_tensors(rgb, depth, 0.0)
    with pytest.raises(ValueError, match="max_depth"):
        to_tensors(rgb, depth, "far")
    with pytest.raises(ValueError, match="differ"):
        to_tensors(rgb, np.zeros((8, 9, 1), np.float32), 10.0)
    with pytest.raises(ValueError, match="differ"):
        to_tensors(np.zeros((2, 8, 8, 3), np.uint8), np.zeros((3, 8, 8, 1), np.float32), 10.0)
