"""The pooling tie tolerance is a property of each network: recorded with its weights, carried into its inference
copy and exported graph, and legacy weights keep the 1 % they were measured with."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from uno_gym.models import switches
from uno_gym.models.config import ModelConfig, build
from uno_gym.models.inference import inference_copy

TINY = ModelConfig(width=4, depth=2, tempnet_width=2, fusenet_width=4, ssma_width=4, ssma_eta=4, ssma_min_gate=2)


def _tolerances(model: torch.nn.Module) -> set:
    return {m.tie_tolerance for m in model.modules() if hasattr(m, "tie_tolerance")}


def _tied_input(channels: int) -> torch.Tensor:
    """Windows whose values differ by 0.5 %: tied at a 1 % tolerance, distinct at 0.1 %."""
    g = torch.Generator().manual_seed(3)
    base = 0.5 + 0.005 * torch.randint(0, 2, (2, channels, 16, 16), generator=g).float()
    return base


def test_build_records_todays_tolerance_on_every_pooling_layer(monkeypatch):
    monkeypatch.setattr(switches, "TIE_TOLERANCE", (1e-6, 0.02))
    cfg = replace(TINY)  # built now: the default is read when the config is made
    assert ModelConfig().tie_tolerance == (1e-6, 0.02)
    for kind in ("rgb", "depth", "tempnet_rgb", "fusenet"):
        assert _tolerances(build(kind, cfg, 4)) == {TINY.tie_tolerance}
    assert _tolerances(build("rgb", replace(TINY, tie_tolerance=(0, 0.05)), 4)) == {(0.0, 0.05)}


def test_config_round_trips_through_json_and_rejects_bad_tolerances():
    cfg = replace(TINY, tie_tolerance=(1e-6, 0.001))
    back = ModelConfig(**json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.tie_tolerance == (1e-6, 0.001)
    for bad in ((1e-6,), (-1, 0.01), "abc", None):
        with pytest.raises(ValueError, match="tie tolerance is a pair"):
            ModelConfig(tie_tolerance=bad)


def test_network_pools_with_its_own_tolerance_and_the_override_wins():
    torch.manual_seed(0)
    x = _tied_input(1)
    wide = build("depth", replace(TINY, tie_tolerance=(1e-6, 0.01)), 4).eval()
    narrow = build("depth", replace(TINY, tie_tolerance=(1e-6, 0.001)), 4).eval()
    narrow.load_state_dict(wide.state_dict())
    with torch.no_grad():
        a, b = wide(x), narrow(x)
        assert not torch.equal(a, b)  # same weights, different tolerance: a different function
        with switches.tolerance_override((1e-6, 0.01)):
            assert torch.equal(narrow(x), a)
        assert torch.equal(narrow(x), b)  # the override ends with its block
    assert switches._OVERRIDE is None


def test_inference_copy_and_exported_graph_keep_the_networks_tolerance():
    from uno_gym.models.inference import CompiledGraph, FrontEndGraph, FusionGraph

    torch.manual_seed(1)
    net = build("depth", replace(TINY, tie_tolerance=(1e-6, 0.05)), 4).eval()
    other = build("depth", replace(TINY, tie_tolerance=(0.0, 0.0)), 4).eval()
    other.load_state_dict(net.state_dict())
    x = _tied_input(1)
    fold = inference_copy(net)
    graph = FrontEndGraph(FusionGraph(single=("depth", fold)), lambda out: out, [{0: "batch"}])
    onnx = CompiledGraph(graph, "onnxruntime", (torch.zeros(2, 3, 16, 16), x))
    with torch.no_grad():
        eager, folded, exported = net(x), fold(x), onnx(torch.zeros(2, 3, 16, 16), x)[0]
        assert _tolerances(fold) == {(1e-6, 0.05)}
        # folding reorders a multiply-add (~3e-8 here); the plain argmax moves the logits by ~8e-5
        assert float((eager - folded).abs().max()) < 1e-6
        assert float((eager - exported).abs().max()) < 1e-6
        assert float((other(x) - eager).abs().max()) > 1e-5


def _write_weights(path, cfg: ModelConfig, legacy: bool) -> None:
    from uno_gym.perception.weights import file_hashes

    path.mkdir(parents=True)
    model = build("rgb", cfg, 3)
    torch.save(model.state_dict(), path / "rgb.pt")
    (path / "calibration.json").write_text("{}")
    config = cfg.to_dict()
    if legacy:
        del config["tie_tolerance"]
    manifest = {"class_names": ["a", "b", "c"], "max_depth": 10.0, "model_config": config, "temperatures": {},
                "sha256": file_hashes(path, ["rgb.pt", "calibration.json"])}
    (path / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize("legacy", [False, True])
def test_loaded_networks_run_with_the_recorded_tolerance(tmp_path, legacy):
    from uno_gym.perception.weights import load_models, read_manifest, recorded_tie_tolerance

    cfg = replace(TINY, tie_tolerance=(1e-6, 0.001))
    _write_weights(tmp_path / "w", cfg, legacy)
    expected = switches.LEGACY_TIE_TOLERANCE if legacy else (1e-6, 0.001)
    assert recorded_tie_tolerance(read_manifest(tmp_path / "w")) == expected
    models, _ = load_models(tmp_path / "w", ("rgb",))
    assert _tolerances(models["rgb"]) == {expected}


def test_shipped_weights_run_with_the_tolerance_of_protocol_v1():
    """Shipped networks run with what their manifest records; those that predate the record keep the 1 % every
    committed result up to protocol v1 used."""
    from uno_gym.perception.weights import load_models, recorded_tie_tolerance, shipped_dir

    models, manifest = load_models(shipped_dir("Drive"), ("rgb", "fusenet"))
    expected = tuple(manifest["model_config"].get("tie_tolerance", (1e-6, 0.01)))
    assert recorded_tie_tolerance(manifest) == expected
    assert all(_tolerances(m) == {expected} for m in models.values())
