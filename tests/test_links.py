"""The Noisy-Or links stated once (``uno_gym.links``): the shipped link front-ends fuse exactly as before the maths
moved there, the deviation-ratio profile computes the same links as the front-ends, and a new link type is one
catalogue row and one formula.

``tests/fixtures/link_reference.npz`` holds what the link front-ends gave before the move (``python
tests/test_links.py`` wrote it, with the code of that time): the shipped Drive networks' outputs on rendered frames
(clean, fog, and degraded so that the experts' δ differ), sub-sampled to 4x4 to keep the file small, and each front-end's
fused probabilities and δ from those outputs, with every expert and with one modality expert dropped.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import uno_gym

FIXTURE = Path(__file__).parent / "fixtures" / "link_reference.npz"
LINK_FRONT_ENDS = ("uno-cl", "uno++-cl", "uno-gd", "uno++-gd", "uno++-gdc")
OVERRIDES = {"uno-cl": 2.0, "uno++-cl": 2.0, "uno-gd": 6.0, "uno++-gdc": 20.0}
"""k overrides besides the stored k (the shipped -cl k is 0, the paper's rule: a k > 0 exercises their link)."""
DEGRADED = ("blackout", "depth_gaussian_noise", "joint_snow_shot", "impulse_noise")
STRIDE = 16


def _frames() -> tuple[np.ndarray, np.ndarray]:
    """Rendered Drive frames at fog 0 / 50 / 100, and fog-0 frames under degradations that split the experts' δ."""
    from uno_gym import conditions as cond_lib
    from uno_gym.perception.agreement import rendered_frames

    rgb, depth, fog = rendered_frames("uno_gym/Drive-v0", frames_per_fog=2, every=7)
    out_rgb, out_depth = list(rgb), list(depth)
    clean = np.flatnonzero(fog == 0.0)
    for j, name in enumerate(DEGRADED):
        i = clean[j % len(clean)]
        r, d = cond_lib.corrupt(cond_lib.resolve(name), rgb[i].copy(), depth[i].copy(),
                                np.random.default_rng([7, j]), 50.0)
        out_rgb.append(r)
        out_depth.append(d)
    return np.stack(out_rgb), np.stack(out_depth)


def _network_outputs(rgb: np.ndarray, depth: np.ndarray) -> dict[str, np.ndarray]:
    """The shipped Drive experts' logits, TempNet values and the leak's logits, logits sub-sampled every STRIDE px."""
    from uno_gym.perception.loader import load_front_end
    from uno_gym.preprocess import to_tensors

    fe = load_front_end("uno++", "Drive", backend="eager")
    r, d = to_tensors(rgb, depth, fe.max_depth)
    with torch.no_grad():
        out = fe.module.run_networks(r, d, list(fe.module.experts), ("temperature",), leak=True)
    sub = (..., slice(None, None, STRIDE), slice(None, None, STRIDE))
    return {"logits_rgb": out.logits["rgb"][sub].numpy(), "logits_depth": out.logits["depth"][sub].numpy(),
            "leak": out.leak[sub].numpy(), "temperature_rgb": out.values["rgb"]["temperature"].numpy(),
            "temperature_depth": out.values["depth"]["temperature"].numpy()}


def _cases() -> list[tuple[str, str, float | None, tuple[str, ...]]]:
    """(key, front-end, k override, experts present)."""
    cases = []
    for name in LINK_FRONT_ENDS:
        for k in (None, OVERRIDES.get(name)):
            if k is None and cases and cases[-1][1] == name:
                continue
            for present in (("rgb", "depth"), ("depth",), ("rgb",)):
                key = f"{name}|k={'stored' if k is None else f'{k:g}'}|{'+'.join(present)}"
                cases.append((key, name, k, present))
    return cases


def fused_outputs(net: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every case's fused probabilities and δ from the stored network outputs, with the current code."""
    from uno_gym.perception.loader import load_front_end

    out, modules = {}, {}
    for key, name, k, present in _cases():
        if (name, k) not in modules:
            modules[(name, k)] = load_front_end(name, "Drive", backend="eager", link_power=k).module
        module = modules[(name, k)]
        logits = {e: torch.from_numpy(net[f"logits_{e}"]) for e in present}
        values = {e: {"temperature": torch.from_numpy(net[f"temperature_{e}"])} for e in present}
        leak = torch.from_numpy(net["leak"]) if module.leak is not None else None
        with torch.no_grad():
            probs, deltas = module.fuse_logits(logits, values, leak)
        out[f"probs|{key}"] = probs.numpy()
        out[f"delta|{key}"] = torch.stack(list(deltas.values())).numpy()
    return out


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return dict(data)


def test_link_front_ends_fuse_as_before_the_links_moved(reference):
    current = fused_outputs(reference)
    expected = {k: v for k, v in reference.items() if k.startswith(("probs|", "delta|"))}
    assert sorted(current) == sorted(expected)
    for key, value in expected.items():
        np.testing.assert_allclose(current[key], value, rtol=0, atol=1e-6, err_msg=key)
    # the reference exercises the links: the experts' δ differ, and k moves the fused maps
    delta = expected["delta|uno++-gd|k=stored|rgb+depth"]
    assert float(np.abs(delta[0] - delta[1]).max()) > 0.3
    assert float(np.abs(expected["probs|uno-cl|k=2|rgb+depth"] - expected["probs|uno-cl|k=stored|rgb+depth"]).max()) > 1e-2
    assert float(np.abs(expected["probs|uno++-gdc|k=stored|rgb+depth"]
                        - expected["probs|uno++-gd|k=stored|rgb+depth"]).max()) > 1e-3


def _old_numpy_relative_link(deltas: np.ndarray, k) -> np.ndarray:
    """``delta_profile.relative_link`` as it was before the links moved (its own NumPy copy of the maths)."""
    top = np.maximum(deltas.max(axis=0, keepdims=True), np.finfo(np.float64).tiny)
    return np.clip(deltas / top, 0.0, 1.0) ** np.asarray(k, np.float64)


def test_delta_profile_links_are_the_front_ends_links(fixed_delta):
    from uno_gym import links
    from uno_gym.agents.inspect import delta_profile as dp
    from uno_gym.fusion import combine_noisy_or
    from uno_gym.uncertainty import CONSISTENCY_KEY, CONSISTENCY_METRIC, CalibrationStats
    from uno_gym.uno import uno_fuse

    g = torch.Generator().manual_seed(5)
    deltas = torch.rand(2, 64, generator=g, dtype=torch.float64) * 0.9 + 0.1
    deltas[:, :8] = 1.0  # agreeing experts
    c = torch.rand(64, generator=g, dtype=torch.float64) * 0.8 + 0.2
    d, cn = deltas.numpy(), c.numpy()
    # the profile's numbers, against its former NumPy copy (float64; torch's pow and NumPy's may differ by an ulp)
    np.testing.assert_allclose(dp.link_values("relative", d, 6.0), _old_numpy_relative_link(d, 6.0), rtol=1e-12)
    np.testing.assert_allclose(dp.relative_link(d, 2.0), _old_numpy_relative_link(d, 2.0), rtol=1e-12)
    np.testing.assert_allclose(dp.link_values("consistency", d, 2.0, cn), _old_numpy_relative_link(d, 2.0 / cn[None]),
                               rtol=1e-12)
    np.testing.assert_allclose(dp.link_values("absolute", d, 2.0), d ** 2.0, rtol=1e-12)
    # ... and against what the front-ends apply: uno_fuse on logits whose disagreement ratio is the profile's c
    z = torch.randn(2, 64, 5, 4, 4, generator=g) * 3
    stats = CalibrationStats(num_classes=5, mean={CONSISTENCY_KEY: {CONSISTENCY_METRIC: 0.1}},
                             std={CONSISTENCY_KEY: {CONSISTENCY_METRIC: 0.05}})
    cal = links.statistic_calibrator("consistency", stats)
    ratio = links.statistic_ratio("consistency", cal, z)
    assert float(ratio.min()) < 0.5  # random experts disagree: the ratio sharpens the link
    delta32 = deltas.to(torch.float32)
    for link, k in (("absolute", 2.0), ("relative", 6.0), ("consistency", 2.0)):
        fused, _ = uno_fuse(z, {}, fixed_delta(delta32), link_power=k, link=link, link_calibrator=cal)
        w = torch.from_numpy(dp.link_values(link, delta32.double().numpy(), k,
                                            ratio.double().numpy() if link == "consistency" else None))
        probs = torch.softmax(z * delta32[..., None, None, None], dim=2)
        expected = combine_noisy_or([p * wi.float()[:, None, None, None] for p, wi in zip(probs, w)], safe=False)
        torch.testing.assert_close(fused, expected, atol=1e-6, rtol=0, msg=link)


def _toy_maths():
    """A link type of a test: each expert's δ floored at 0.25, raised to k / r, r the deviation ratio of its statistic
    (the experts' mean top-class probability, which falls out of distribution)."""
    from uno_gym import links

    def weights(delta, leak, power, ratio):
        rows = (delta if leak is None else torch.cat([delta, leak[None]])).clamp(0.25, 1.0)
        return rows.pow((power if ratio is None else power / ratio)[None])

    def statistic(logits):
        return torch.softmax(logits, dim=2).amax(dim=2).mean(dim=(0, -2, -1))

    return links.LinkMaths(weights, statistic, "toy_confidence", key="toy", direction="falls")


def test_a_new_link_type_is_one_row_and_one_formula(reference):
    """A toy link type, registered with ``links.register_link_type``, composes into a front-end through the
    catalogue and ``compose`` as the built-in ones do: nothing in uno.py or the loader names it."""
    from uno_gym import catalog, links
    from uno_gym.catalog import Artefact, FrontEndEntry, Link, LinkType
    from uno_gym.fusion import combine_noisy_or
    from uno_gym.perception import loader
    from uno_gym.perception.weights import load_models, shipped_dir
    from uno_gym.uncertainty import METRIC_DIRECTION, CalibrationStats

    kind = LinkType("toy", "toy_link", chooser="link", candidates="toy_candidate_",
                    statistics=Artefact(catalog.LOOP_FILE, "toy_stats", "statistics", "a test"), doc="a test's link")
    with pytest.raises(ValueError, match="unknown link type 'toy'"):
        Link("toy")
    with uno_gym.registry_scope():  # the link type and the front-end leave with the scope
        links.register_link_type(kind, _toy_maths())
        try:
            with pytest.raises(ValueError, match="built-in"):
                links.register_link_type(LinkType("relative", "x", chooser="loop"), links.LinkMaths(links.relative_weights))
            assert METRIC_DIRECTION["toy_confidence"] == "falls" and "toy_confidence" in links.statistic_metrics()
            catalog.add_front_end(FrontEndEntry("uno-toy", "uno", calibration="loop", link=Link("toy")))
            weights = shipped_dir("Drive")
            models, manifest = load_models(weights)
            shipped = loader.load_loop_calibration(weights, len(manifest["class_names"]), required=True)
            assert [str(a) for a in loader.missing_artefacts("uno-toy", shipped)] == [
                "toy_link_power in calibration_loop.json", "toy_stats in calibration_loop.json"]
            toy_stats = CalibrationStats(num_classes=10, mean={"toy": {"toy_confidence": 0.9}},
                                         std={"toy": {"toy_confidence": 0.02}})
            loop = loader.LoopCalibration(shipped.stats, values={**shipped.values, "toy_link_power": 3.0,
                                                                 "toy_stats": toy_stats})
            module = loader.compose("uno-toy", models, None, manifest["temperatures"], loop=loop)
            assert module.link == "toy" and module.link_power == 3.0 and module.link_statistics is toy_stats
            logits = {e: torch.from_numpy(reference[f"logits_{e}"]) for e in ("rgb", "depth")}
            values = {e: {"temperature": torch.from_numpy(reference[f"temperature_{e}"])} for e in ("rgb", "depth")}
            with torch.no_grad():
                fused, deltas = module.fuse_logits(logits, values)
            # the same fusion by hand: the paper's calibrated softmax, weighted by the toy link, Noisy-Or
            delta = torch.stack([deltas["rgb"], deltas["depth"]])
            stacked = torch.stack([logits["rgb"], logits["depth"]])
            conf = torch.softmax(stacked, dim=2).amax(dim=2).mean(dim=(0, -2, -1))
            ratio = torch.clamp((0.9 + (conf - 0.9 + 0.02).clamp_max(0.0)) / 0.9, 0.1, 1.0)  # "falls": low confidence
            assert float(ratio.min()) < 1.0  # the degraded frames read the toy statistic
            w = delta.clamp(0.25, 1.0).pow(3.0 / ratio[None])
            probs = torch.softmax(stacked * delta[..., None, None, None], dim=2)
            expected = combine_noisy_or([p * wi[:, None, None, None] for p, wi in zip(probs, w)], safe=False)
            torch.testing.assert_close(fused, expected, atol=1e-6, rtol=0)
            assert float((fused - loader.compose("uno-toy", models, None, manifest["temperatures"], loop=loop,
                                                 link_power=0.0).fuse_logits(logits, values)[0]).abs().max()) > 1e-3
        finally:
            METRIC_DIRECTION.pop("toy_confidence", None)
    assert "toy" not in catalog.LINK_TYPES and "toy" not in links.LINK_MATHS


def test_every_link_type_has_its_maths_and_nothing_else_reads_its_kind():
    from uno_gym import catalog, links

    assert set(catalog.LINK_TYPES) == set(links.LINK_MATHS)
    for name, kind in catalog.LINK_TYPES.items():
        assert (kind.statistics is None) == (links.LINK_MATHS[name].statistic is None), name
    assert not hasattr(catalog.LinkType, "relative")
    root = Path(__file__).parents[1]
    for path in ("uno_gym/uno.py", "uno_gym/perception/loader.py", "agents/inspect/delta_profile.py"):
        text = (root / path).read_text()
        assert "link_relative" not in text and ".relative" not in text and "expert_disagreement(" not in text, path


def write_reference() -> None:
    """Write ``FIXTURE`` with the current code (run once, before the links moved)."""
    net = _network_outputs(*_frames())
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FIXTURE, **net, **fused_outputs(net))
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(write_reference())
