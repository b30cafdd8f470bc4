"""Front-ends as catalogue specs: a new variant is one entry; a spec that breaks a link's rules is refused when built."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import uno_gym
from uno_gym import catalog
from uno_gym.catalog import FrontEndEntry, Link
from uno_gym.fusion import FUSION_RULES, FusionRule
from uno_gym.perception import evaluate, loader
from uno_gym.perception.loader import load_front_end, load_loop_calibration
from uno_gym.perception.weights import shipped_dir
from uno_gym.uno import uno_fuse

FRAMES = (np.random.default_rng(0).integers(0, 255, (2, 64, 64, 3), dtype=np.uint8),
          np.random.default_rng(1).uniform(0.5, 20.0, (2, 64, 64, 1)).astype(np.float32))


@pytest.fixture
def variant():
    """Adds one catalogue entry (the whole of a new variant); undone afterwards (``uno_gym.registry_scope``)."""

    def add(entry: FrontEndEntry) -> FrontEndEntry:
        catalog.add_front_end(entry)
        return entry

    with uno_gym.registry_scope():
        yield add


def _shipped_loop(env: str = "Navigate"):
    path = shipped_dir(env)
    _, manifest = loader.load_models(path)
    return load_loop_calibration(path, len(manifest["class_names"]), required=True)


def test_a_new_variant_is_one_entry_that_loads_and_is_available(variant):
    variant(FrontEndEntry("uno-gd4", "uno", calibration="loop", link=Link("relative", power=4.0)))
    assert "uno-gd4" in catalog.composed_front_ends() and catalog.loop_calibrated("uno-gd4")
    fe = load_front_end("uno-gd4", env="Navigate", backend="eager")
    assert fe.module.link_power == 4.0 and fe.module.link == "relative" and fe.module.leak is None
    probs, deltas = fe.predict(*FRAMES)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    assert set(deltas) == {"rgb", "depth"}
    loop = _shipped_loop()
    assert evaluate.available("uno-gd4", loop) and loader.available("uno-gd4", loop)
    no_k = loader.LoopCalibration(loop.stats, loop.link_power)  # its own k: the stored one is not needed
    assert loader.available("uno-gd4", no_k) and not loader.available("uno-gd", no_k)
    assert not loader.available("uno-gd4", None)  # the in-loop statistics are


def test_a_variant_reading_a_stored_k_equals_the_front_end_it_copies(variant):
    """The spec is all there is: an entry with uno++-gdc's fields gives uno++-gdc's numbers, bit for bit."""
    variant(FrontEndEntry("uno++-gdc-copy", "uno", calibration="loop", leak=True, link=Link("consistency")))
    a = load_front_end("uno++-gdc", env="Navigate", backend="eager").predict(*FRAMES)
    b = load_front_end("uno++-gdc-copy", env="Navigate", backend="eager").predict(*FRAMES)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1].keys() == b[1].keys() and all(np.array_equal(a[1][k], b[1][k]) for k in a[1])
    from uno_gym.agents.calibrate import choose_link

    assert "uno++-gdc-copy" not in choose_link.link_keys()  # it reads the k chosen on uno++-gdc


def test_a_variant_without_its_artefact_names_it_and_its_writer(variant):
    variant(FrontEndEntry("uno-gdc", "uno", calibration="loop", link=Link("consistency")))
    loop = _shipped_loop()
    thin = loader.LoopCalibration(loop.stats, loop.link_power, loop.relative_link_power)  # no consistency yet
    missing = loader.missing_artefacts("uno-gdc", thin)
    assert [str(a) for a in missing] == ["consistency_link_power in calibration_loop.json",
                                        "consistency in calibration_loop.json"]
    assert not evaluate.available("uno-gdc", thin)
    models, manifest = loader.load_models(shipped_dir("Navigate"))
    with pytest.raises(ValueError, match=r"needs consistency_link_power in calibration_loop.json .*calibrate link"):
        loader.compose("uno-gdc", models, None, manifest["temperatures"], loop=thin)
    no_link = loader.compose("uno-gdc", models, None, manifest["temperatures"], loop=thin, link_power=0.0)
    assert no_link.link_statistics is None


@pytest.mark.parametrize("kwargs, match", [
    ({"calibration": "split", "link": Link("relative")},
     r"'relative' link requires calibration 'loop' .*got 'split'; valid calibrations: none, temperature, split, loop, "
     r"local"),
    ({"calibration": "split", "link": Link("absolute")}, r"'absolute' link requires calibration 'loop'"),
    ({"calibration": "sometimes"},
     r"unknown calibration 'sometimes'; valid: none, temperature, split, loop, local, local-ic, local-ic-link"),
    ({"calibration": "none"},
     r"a uno front-end needs a deviation-ratio calibration \(split, loop, local, local-ic, local-ic-link\)"),
    ({"kind": "single", "calibration": "none"}, r"needs a network, one of rgb, depth, fusenet, ssma"),
    ({"kind": "single", "network": "rgb", "inputs": ("rgb",), "calibration": "split"}, r"calibration do not apply"),
    ({"calibration": "loop", "inputs": ("rgb",)}, r"reads \['rgb', 'depth'\]"),
])
def test_a_spec_breaking_the_rules_is_refused_when_built(kwargs, match):
    fields = {"kind": "uno", **kwargs}
    with pytest.raises(ValueError, match=match):
        FrontEndEntry("bad-variant", **fields)


def test_links_are_checked_when_built(variant):
    with pytest.raises(ValueError, match=r"unknown link type 'sometimes'; valid: absolute, relative, consistency"):
        Link("sometimes")
    with pytest.raises(ValueError, match=r"needs a stored power .*relative, consistency"):
        Link("relative", power=2.0, choose=True)
    with pytest.raises(ValueError, match=r"needs a stored power"):
        Link("absolute", choose=True)  # calibrate loop chooses it over every -cl front-end
    with pytest.raises(ValueError, match=r"power must be None .* \[0, 100\)"):
        Link("relative", power=-1.0)
    with pytest.raises(ValueError, match=r"already chooses the 'relative' link's k on 'uno\+\+-gd'"):
        catalog.add_front_end(FrontEndEntry("uno-gd-too", "uno", calibration="loop",
                                            link=Link("relative", choose=True)))
    assert "uno-gd-too" not in catalog.front_ends()


def test_the_links_declare_their_artefacts_once():
    gd, gdc, cl = (catalog.front_end(n) for n in ("uno++-gd", "uno++-gdc", "uno++-cl"))
    assert [str(a) for a in gd.artefacts()] == ["calibration_loop.json", "relative_link_power in calibration_loop.json"]
    assert [str(a) for a in gdc.artefacts()] == ["calibration_loop.json", "consistency_link_power in calibration_loop.json",
                                                 "consistency in calibration_loop.json"]
    assert [str(a) for a in cl.artefacts(link_power=2.0)] == ["calibration_loop.json"]
    assert [str(a) for a in catalog.front_end("noisyor_t").artefacts()] == ["temperatures in manifest.json"]
    assert catalog.front_end("rgb").artefacts() == ()
    assert catalog.linked_front_ends("absolute") == ("uno-cl", "uno++-cl")
    assert {n: t.stem for n, t in catalog.chosen_links().items()} == {"uno++-gd": "relative_link",
                                                                      "uno++-gdc": "consistency_link"}


def _first_expert(ps):
    return ps[0]


def _first_expert_probs(experts, leak=None, validate=True):
    return next(iter(experts.values()))


def test_a_fusion_rule_added_to_the_table_reaches_uno_fuse():
    FUSION_RULES["first_expert"] = FusionRule("first_expert", _first_expert_probs, _first_expert)
    try:
        z = torch.randn(2, 1, 4, 3, 3)
        fused, delta = uno_fuse(z, {}, rule="first_expert")
        torch.testing.assert_close(fused, torch.softmax(z[0], dim=1))
        assert delta.shape == (2, 1)
    finally:
        del FUSION_RULES["first_expert"]
    with pytest.raises(ValueError, match=r"unknown fusion rule 'first_expert'; known: \['noisy_or', 'soft_average'"):
        uno_fuse(z, {}, rule="first_expert")
