"""Perception must be a function of its input: the same maps on every batch size, backend, oneDNN setting and
thread count, on rendered frames (random tensors have no tied pooling windows and cannot show the defect)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uno_gym.models import switches
from uno_gym.models.segnet import SegNet
from uno_gym.models.switches import pool_switches, unpool_switches
from uno_gym.perception.agreement import (
    AGREEMENT_TARGET,
    Path,
    compare_paths,
    path_outputs,
    rendered_frames,
)
from uno_gym.perception.loader import load_front_end

NETWORK_FRONT_ENDS = ("rgb", "depth", "uno++", "fusenet", "ssma")
"""Front-ends that between them run every shipped network (uno++: both experts and both TempNets)."""
PATHS = (Path("eager", 1), Path("eager", 7), Path("eager", 7, onednn=False), Path("auto", 1), Path("auto", 7, threads=2))
"""One of each kind of path (the benchmark runs every combination on hundreds of frames)."""


@pytest.fixture(scope="module", params=["uno_gym/Drive-v0", "uno_gym/Navigate-v0"])
def frames(request):
    rgb, depth, _ = rendered_frames(request.param, frames_per_fog=4, every=9)
    return request.param, rgb, depth


@pytest.mark.slow
@pytest.mark.parametrize("name", NETWORK_FRONT_ENDS)
def test_shipped_front_end_maps_agree_across_paths(frames, name):
    env_id, rgb, depth = frames
    outputs = path_outputs(lambda backend: load_front_end(name, env_id, backend=backend), rgb, depth, PATHS)
    s = compare_paths(outputs)
    assert s["paths"] == len(PATHS) and s["frames"] == 12
    assert s["argmax_agree_worst"] >= AGREEMENT_TARGET, s


def test_shipped_drive_depth_expert_does_not_depend_on_batch_or_backend():
    """The network that showed the defect (7.7 % of test pixels moved with the batch size), on one reset frame."""
    rgb, depth, _ = rendered_frames("uno_gym/Drive-v0", frames_per_fog=1, fogs=(0.0,))
    outputs = path_outputs(lambda backend: load_front_end("depth", "Drive", backend=backend), np.repeat(rgb, 8, 0),
                           np.repeat(depth, 8, 0), (Path("eager", 8), Path("eager", 1), Path("auto", 1)))
    assert compare_paths(outputs)["argmax_agree_worst"] == 1.0


def test_switches_do_not_move_with_rounding():
    """Windows tied up to rounding: the first position takes the feature whatever the noise; a clear maximum
    still takes it; a plain argmax (tolerance 0) jumps with the noise, which is what the switches fix."""
    g = torch.Generator().manual_seed(0)
    base = torch.full((2, 3, 8, 8), 0.7)
    base[0, 0, 0, 1] = 0.9  # a clear maximum in the first window
    noisy = [base + 1e-7 * torch.randn(base.shape, generator=g) for _ in range(4)]
    switches = [pool_switches(x)[1] for x in noisy]
    assert all(torch.equal(switches[0], s) for s in switches[1:])
    assert switches[0][0, 0, :2, :2].tolist() == [[0.0, 1.0], [0.0, 0.0]]
    assert switches[0][1, 2, 6:, 6:].tolist() == [[1.0, 0.0], [0.0, 0.0]]
    plain = [pool_switches(x, tolerance=(0.0, 0.0))[1] for x in noisy]
    assert not all(torch.equal(plain[0], s) for s in plain[1:])


def test_switches_blend_continuously_and_sum_to_one():
    """A value passing from tied to not tied moves the feature gradually; the weights of a window sum to one."""
    gaps = torch.linspace(0.0, 3 * switches.TIE_TOLERANCE[1], 61)  # the shipped tolerance's blend, finely sampled
    x = torch.ones(61, 1, 2, 2)
    x[:, 0, 0, 0] = 1 - gaps  # the first position, ever further below the maximum at (0, 1)
    s = pool_switches(x)[1]
    first = s[:, 0, 0, 0]
    assert float(first[0]) == 1.0 and float(first[-1]) == 0.0
    assert bool((first[1:] <= first[:-1]).all()) and float((first[1:] - first[:-1]).abs().max()) < 0.1
    torch.testing.assert_close(s.sum(dim=(2, 3)), torch.ones(61, 1))


def test_pooled_values_and_gradient_are_max_pools():
    """Distinct values more than 1 % apart (no near-ties): the switches are max_pool2d's indices exactly."""
    g = torch.Generator().manual_seed(0)
    x = (torch.randperm(72, generator=g).float().reshape(1, 2, 6, 6) * 0.1).requires_grad_(True)
    pooled, s = pool_switches(x)
    ref, ref_idx = torch.nn.functional.max_pool2d(x, 2, 2, return_indices=True)
    assert torch.equal(pooled, ref) and not s.requires_grad
    assert torch.equal(unpool_switches(ref.detach(), s), torch.nn.functional.max_unpool2d(ref.detach(), ref_idx, 2))
    pooled.sum().backward()
    assert float(x.grad.sum()) == pooled.numel()


def test_segnet_eager_and_export_share_the_switches():
    """A SegNet on tied input (constant depth, the sky) gives the same map eager, folded and through ONNX."""
    from uno_gym.models.inference import CompiledGraph, FrontEndGraph, FusionGraph, inference_copy

    torch.manual_seed(0)
    net = SegNet(1, 4, width=4, depth=2).eval()
    x = torch.ones(3, 1, 16, 16)
    x[:, :, 8:] = torch.linspace(0.2, 0.4, 16)  # sky above, a ramp below
    graph = FrontEndGraph(FusionGraph(single=("depth", inference_copy(net))), lambda out: out, [{0: "batch"}])
    onnx = CompiledGraph(graph, "onnxruntime", (torch.zeros(3, 3, 16, 16), x))
    with torch.no_grad():
        eager = net(x)
        exported = onnx(torch.zeros(3, 3, 16, 16), x)[0]
    assert torch.equal(eager.argmax(1), exported.argmax(1))
    assert float((eager - exported).abs().max()) < 1e-4


def test_paths_parse_and_bad_ones_name_the_valid_form():
    from uno_gym.perception.agreement import SPANNING_PATHS, parse_paths

    paths = parse_paths(SPANNING_PATHS)
    assert Path("eager", 64, onednn=False) in paths and Path("auto", 7, threads=2) in paths and len(paths) == 8
    with pytest.raises(ValueError, match="backend eager or auto"):
        parse_paths("gpu/1")
    with pytest.raises(ValueError, match="no-onednn and tN"):
        parse_paths("eager/1/fast")
