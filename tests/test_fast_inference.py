"""The fast inference path (uno_gym.models.inference + LearnedFrontEnd backends) against eager torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uno_gym import catalog
from uno_gym.models import ModelConfig, build, switches
from uno_gym.models.inference import (
    CompiledGraph,
    FrontEndGraph,
    FusionGraph,
    inference_copy,
    onnxruntime_available,
    pool2x2,
    resolve_backend,
    unpool2x2,
)
from uno_gym.perception.loader import LearnedFrontEnd, LoopCalibration, compose, load_front_end
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion

C = 5
TINY = ModelConfig(width=4, depth=2, tempnet_width=3, fusenet_width=4, ssma_width=4, ssma_min_gate=2)
NAMES = tuple(n for n in catalog.perceiving_front_ends() if catalog.front_end(n).builtin)  # -cl included
FAST = ["torch"] + (["onnxruntime"] if onnxruntime_available() else [])
TOL = 1e-4


def _randomize_bn(model: torch.nn.Module, g: torch.Generator) -> torch.nn.Module:
    """Untrained batch norm is the identity: give it statistics, so folding has something to fold."""
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_((torch.rand(m.num_features, generator=g) - 0.5) * 0.2)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) * 1.5 + 0.5)
            with torch.no_grad():
                m.weight.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.bias.copy_(torch.rand(m.num_features, generator=g) * 0.3)
    return model.eval()


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    models = {k: _randomize_bn(build(k, TINY, C), g) for k in ("rgb", "depth", "tempnet_rgb", "tempnet_depth",
                                                               "fusenet", "ssma")}
    with torch.no_grad():  # a live TempNet head (an untrained one can sit at its floor everywhere)
        for k in ("tempnet_rgb", "tempnet_depth"):
            models[k].head.bias.fill_(0.2)
            models[k].head.weight.mul_(30.0)
    scale = torch.tensor([0.2, 1.0, 3.0])[:, None, None, None]  # images far apart, so their metrics differ
    rgb, depth = torch.rand(3, 3, 16, 16, generator=g) * scale, torch.rand(3, 1, 16, 16, generator=g) * scale
    # statistics that put every image out of distribution (temperature below mu - sigma: delta < 1)
    with torch.no_grad():
        t = {k: models[f"tempnet_{k}"](x).flatten(1).mean(1) for k, x in (("rgb", rgb), ("depth", depth))}
    mean = {k: {"temperature": 1.5 * float(v.max()), "entropy": 10.0} for k, v in t.items()}
    std = {k: {"temperature": 1e-3, "entropy": 1.0} for k in t}
    stats = CalibrationStats(num_classes=C, mean=mean, std=std)
    temperatures = {"rgb": 1.7, "depth": 0.6, "ssma": 1.0, "fusenet": 1.0}
    return models, stats, temperatures, rgb, depth


def _front_end(name, tiny, backend):
    models, stats, temperatures, _, _ = tiny
    # -cl: the same statistics, link power 2; -gd: relative link power 6; -gdc: a consistency band below what the
    # tiny random experts disagree on (c < 1: a sharpened power), link power 3
    consistency = CalibrationStats(num_classes=C, mean={"experts": {"expert_disagreement": 0.3}},
                                   std={"experts": {"expert_disagreement": 0.05}})
    loop = LoopCalibration(stats, 2.0, 6.0, consistency, 3.0)
    return LearnedFrontEnd(name, compose(name, models, stats, temperatures, loop=loop), C, 50.0, tuple("abcde"),
                           frame_size=(16, 16), backend=backend)


@pytest.mark.parametrize("kind", ["rgb", "depth", "tempnet_rgb", "tempnet_depth", "fusenet", "ssma"])
def test_inference_copy_equals_the_eval_model(tiny, kind):
    models, _, _, rgb, depth = tiny
    model = models[kind]
    fast = inference_copy(model)
    args = (rgb, depth) if kind in ("fusenet", "ssma") else (depth if kind.endswith("depth") else rgb,)
    with torch.no_grad():
        ref = model(*args)
        out = fast(*args)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    # folding batch norm rounds each activation by ~1e-6 (relative); where a pooled value sits in the switches'
    # blend band that moves its weight by up to 1e-6 / (band * rel. tolerance), so the bound follows the shipped rule
    bound = max(1e-5, 0.05 * 1e-6 / (switches.TIE_BAND * switches.TIE_TOLERANCE[1]))
    torch.testing.assert_close(out, ref, atol=bound, rtol=1e-5)
    assert (out - ref).abs().max() > 0 or kind.startswith("tempnet")  # folded for real (rounding differs)


def test_pooling_switches_are_segnets_first_maximum_on_exact_ties():
    """Where a window's values are exactly tied or clearly apart (ReLU outputs are full of all-zero windows),
    the switches are one-hot at max_pool2d's first maximum, so unpooling is SegNet's max_unpool2d."""
    g = torch.Generator().manual_seed(0)
    x = torch.relu(torch.randn(2, 3, 8, 8, generator=g)).round()  # many ties, at 0 and at 1
    y = torch.randn(2, 3, 4, 4, generator=g)
    ref_p, ref_i = torch.nn.functional.max_pool2d(x, 2, 2, return_indices=True)
    ref = torch.nn.functional.max_unpool2d(y, ref_i, 2)
    p, switches = pool2x2(x)
    assert torch.equal(p, ref_p)
    assert torch.equal(unpool2x2(y, switches), ref)


@pytest.mark.parametrize("backend", FAST)
@pytest.mark.parametrize("name", NAMES)
def test_fast_front_end_equals_eager(tiny, name, backend):
    _, _, _, rgb, depth = tiny
    eager, fast = _front_end(name, tiny, "eager"), _front_end(name, tiny, backend)
    assert eager.backend == "eager" and fast.backend == backend and fast._fast is not None
    p_ref, d_ref = eager.predict_tensors(rgb, depth)
    p, d = fast.predict_tensors(rgb, depth)
    assert p.shape == p_ref.shape and set(d) == set(d_ref)
    assert float((p - p_ref).abs().max()) <= TOL
    for k in d_ref:
        assert float((d[k] - d_ref[k]).abs().max()) <= TOL
    if catalog.front_end(name).kind == "uno":  # the test exercises delta < 1, not only delta = 1
        assert bool((d_ref["rgb"] < 0.9).all()) and bool((d_ref["depth"] < 0.9).all())
    # one frame, then another batch size: each shape gets its own export / session
    p1, _ = fast.predict_tensors(rgb[:1], depth[:1])
    assert float((p1 - p_ref[:1]).abs().max()) <= TOL
    # NumPy entry point
    r8 = (rgb.permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    dm = depth.permute(0, 2, 3, 1).numpy() * 50.0
    np.testing.assert_allclose(fast.predict(r8, dm)[0], eager.predict(r8, dm)[0], atol=TOL, rtol=0)


@pytest.mark.parametrize("backend", FAST)
def test_fast_path_checks_inputs_like_the_models(tiny, backend):
    _, _, _, rgb, depth = tiny
    fast = _front_end("uno++", tiny, backend)
    with pytest.raises(ValueError, match="rgb"):
        fast.predict_tensors(rgb[:, :1], depth)
    with pytest.raises(ValueError, match="divisible"):
        fast.predict_tensors(rgb[..., :14, :14], depth[..., :14, :14])
    with pytest.raises(ValueError, match="differ"):
        fast.predict_tensors(rgb[:2], depth)


def test_backend_choice(tiny):
    assert resolve_backend("auto", torch.device("cpu")) == ("onnxruntime" if onnxruntime_available() else "torch")
    assert resolve_backend("auto", torch.device("meta")) == "eager"  # shapes only: nothing to compile
    with pytest.raises(ValueError, match="unknown inference backend"):
        resolve_backend("tensorrt", torch.device("cpu"))
    with pytest.raises(ValueError, match="CPU only"):
        resolve_backend("onnxruntime", torch.device("meta"))
    assert _front_end("uno", tiny, "eager")._fast is None
    # a module without an inference graph (here: MC-dropout metrics) runs eagerly under auto, refuses otherwise
    models, stats, _, _, _ = tiny
    mc_stats = CalibrationStats(num_classes=C, mean={n: {"mutual_information": 1e-3} for n in ("rgb", "depth")},
                                std={n: {"mutual_information": 1e-4} for n in ("rgb", "depth")})
    mc = UNOFusion({k: models[k] for k in ("rgb", "depth")}, {"rgb": "rgb", "depth": "depth"}, stats=mc_stats,
                   metrics=("mutual_information",))
    assert LearnedFrontEnd("mc", mc, C, 50.0, tuple("abcde"), backend="auto").backend == "eager"
    with pytest.raises(ValueError, match="MC-dropout"):
        LearnedFrontEnd("mc", mc, C, 50.0, tuple("abcde"), backend="torch")


@pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime / onnx not installed")
def test_onnx_softmax_over_the_class_axis_is_exact_enough():
    """The exported softmax (reductions instead of ORT's transposing Softmax) on extreme logits."""
    g = torch.Generator().manual_seed(0)
    z = torch.randn(2, 6, 4, 4, generator=g) * 200

    class Net(torch.nn.Module):
        def forward(self, rgb, depth):
            return torch.nn.functional.interpolate(rgb.mean(1, keepdim=True), size=depth.shape[-2:]) + depth

    graph = FrontEndGraph(FusionGraph(single=("rgbd", Net())),
                          lambda outs: (torch.softmax(outs[0] * z, 1), torch.log_softmax(outs[0] * z, 1)),
                          [{}, {}])
    rgb, depth = torch.ones(2, 3, 4, 4), torch.ones(2, 1, 4, 4)
    p, lp = CompiledGraph(graph, "onnxruntime", (rgb, depth))(rgb, depth)
    torch.testing.assert_close(p, torch.softmax(2 * z, 1), atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(lp, torch.log_softmax(2 * z, 1), atol=1e-3, rtol=1e-5)
    assert torch.isfinite(lp).all()


def test_shipped_weights_fast_equals_eager():
    """Every network of the shipped Drive perception, through the fast path ("auto"), within 1e-4 of eager."""
    g = torch.Generator().manual_seed(0)
    rgb, depth = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 1, 64, 64, generator=g)
    for name in ("uno++", "softmult_t", "fusenet", "rgb"):  # uno++: experts, TempNets, SSMA; the others the rest
        fast, eager = load_front_end(name, backend="auto"), load_front_end(name)
        assert fast.backend != "eager"
        p, d = fast.predict_tensors(rgb, depth)
        p_ref, d_ref = eager.predict_tensors(rgb, depth)
        assert float((p - p_ref).abs().max()) <= TOL, name
        assert all(float((d[k] - d_ref[k]).abs().max()) <= TOL for k in d_ref), name
