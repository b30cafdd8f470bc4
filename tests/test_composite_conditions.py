"""Composite conditions: fog plus several (modality, corruption, severity) parts, each optionally in a region."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import uno_gym  # registers the environments
from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.agents.engine.plan import input_signature, reuse_map
from uno_gym.conditions import HalfPlane, MaskRegion, Part, Rect, parts
from uno_gym.perception.frames import condition_frames


def _make(condition, **kw):
    return gym.make("uno_gym/Drive-v0", condition=condition, render_segmentation=False, **kw)


def test_names_parse_into_parts_and_round_trip():
    c = cond_lib.resolve("snow:2+depth_shot_noise@right")
    assert c.name == "snow:2+depth_shot_noise@right" and c.modality is None and c.modalities == ("rgb", "depth")
    assert c.parts == (Part("rgb", "snow", 2), Part("depth", "shot_noise", 3, parts.REGIONS["right"]))
    assert cond_lib.resolve(c.corruption).parts == c.parts  # the label is itself a name of the same parts
    assert cond_lib.check_name("snow+depth_shot_noise") == "snow+depth_shot_noise"
    assert cond_lib.is_out_of_distribution("snow+depth_shot_noise")
    rgb_only = cond_lib.resolve("snow+motion_blur")
    assert rgb_only.modality == "rgb" and rgb_only.modalities == ("rgb",)


def test_named_composites_resolve_and_severity_overrides_every_part():
    for name in catalog.COMPOSITE_CONDITIONS:
        c = cond_lib.resolve(name)
        assert c.name == name and len(c.parts) >= 2
    c = cond_lib.resolve("joint_snow_shot", severity=5)
    assert {p.severity for p in c.parts} == {5}
    assert cond_lib.resolve("snow+depth_shot_noise").with_severity(1).parts[1].severity == 1


def test_one_whole_frame_part_is_the_plain_condition():
    assert cond_lib.composite("snow") == cond_lib.resolve("snow")
    one = cond_lib.composite("depth_shot_noise:3")
    assert (one.modality, one.corruption, one.severity, one.parts) == ("depth", "shot_noise", 3, ())
    assert cond_lib.composite("snow:2").severity == 2 and not cond_lib.composite("snow:2").parts


@pytest.mark.parametrize("bad, match", [
    ("snow+bogus", "unknown part 'bogus'"),
    ("snow+snow:2", "listed twice"),
    ("snow@nowhere", "unknown region 'nowhere'"),
    ("snow+", "bad composite condition"),
    ("snow:9+depth_shot_noise", "severity must be an integer from 1 to 5"),
])
def test_bad_compositions_name_the_valid_parts(bad, match):
    with pytest.raises(ValueError, match=match) as err:
        cond_lib.resolve(bad)
    if "severity" not in match:
        assert "depth_shot_noise" in str(err.value) and "motion_blur" in str(err.value)  # the valid parts
    with pytest.raises(ValueError, match=match):
        _make(bad)


def test_bad_parts_and_regions_in_code():
    with pytest.raises(ValueError, match="valid parts"):
        Part("rgb", "not_a_corruption")
    with pytest.raises(ValueError, match="valid parts"):
        cond_lib.Condition("x", parts=(Part("rgb", "snow"), Part("rgb", "snow", 2)))
    with pytest.raises(ValueError, match="x0 < x1"):
        Rect(0.5, 0, 0.2, 1)
    with pytest.raises(ValueError, match="0..1"):
        HalfPlane("left", at=1.5)
    with pytest.raises(ValueError, match="side must be one of"):
        HalfPlane("middle")
    with pytest.raises(ValueError, match="valid regions"):
        Part("rgb", "snow", region="nowhere")


def test_regions_in_normalised_coordinates():
    rng = np.random.default_rng(0)
    assert Rect(0, 0, 0.5, 1).mask(4, 8, rng)[:, :4].all() and not Rect(0, 0, 0.5, 1).mask(4, 8, rng)[:, 4:].any()
    left, right = HalfPlane("left", span=(0.3, 0.7)), HalfPlane("right", span=(0.3, 0.7))
    for seed in range(5):  # one key, one draw: exact complements, wherever the split falls
        ml = left.mask(16, 16, parts.region_rng(seed, left.key))
        mr = right.mask(16, 16, parts.region_rng(seed, right.key))
        assert not (ml & mr).any() and (ml | mr).all()
    moved = {Part("rgb", "blackout", 5, left).mask(16, 64, s).sum() for s in range(6)}
    assert len(moved) > 1  # the split moves between episodes


def test_composite_pixels_in_the_environment():
    with _make("fog_0") as env:
        clean, _ = env.reset(seed=7)
    with _make("blackout:5@left+depth_dropout:5@right") as env:
        obs, info = env.reset(seed=7)
    w = obs["rgb"].shape[1]
    assert (obs["rgb"][:, : w // 2] == 0).all()
    np.testing.assert_array_equal(obs["rgb"][:, w // 2:], clean["rgb"][:, w // 2:])  # outside the region: bit-exact
    np.testing.assert_array_equal(obs["depth"][:, : w // 2], clean["depth"][:, : w // 2])
    assert (obs["depth"][:, w // 2:] == 0).mean() > 0.3
    assert info["degraded"]["rgb"][:, : w // 2].all() and not info["degraded"]["rgb"][:, w // 2:].any()
    assert info["degraded"]["depth"][:, w // 2:].all() and not info["degraded"]["depth"][:, : w // 2].any()


def test_complementary_regions_move_between_episodes_and_repeat_per_seed():
    with _make("comp_blackout_lr") as env:
        shares = []
        for seed in (1, 2, 3, 1):
            obs, info = env.reset(seed=seed)
            rgb_dead, depth_dead = info["degraded"]["rgb"], info["degraded"]["depth"]
            assert not (rgb_dead & depth_dead).any() and (rgb_dead | depth_dead).all()
            assert (obs["rgb"][rgb_dead] == 0).all() and (obs["depth"][depth_dead] == 0).all()
            shares.append(rgb_dead.mean())
            obs2, _, _, _, info2 = env.step(np.zeros(2))
            np.testing.assert_array_equal(info2["degraded"]["rgb"], rgb_dead)  # fixed within the episode
    assert shares[0] == shares[3] and len(set(shares[:3])) > 1


def test_composites_in_reset_options_and_schedules():
    with _make("fog_0") as env:
        _, info = env.reset(seed=0, options={"condition": "joint_snow_shot"})
        assert info["condition"] == "joint_snow_shot" and 0 < info["degraded"]["depth"].mean() < 0.5
        env.reset(seed=0, options={"schedule": [(0, "fog_0"), (2, "snow+depth_impulse_noise")]})
        for _ in range(2):
            *_, info = env.step(np.zeros(2))
        assert info["condition"] == "snow+depth_impulse_noise" and info["degraded"]["rgb"].all()


def test_single_part_conditions_keep_their_masks_and_pixels():
    with _make("snow") as env:
        obs, info = env.reset(seed=3)
    with _make(cond_lib.composite("snow")) as env:
        again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs["rgb"], again["rgb"])
    assert info["degraded"]["rgb"].all() and not info["degraded"]["depth"].any()
    with _make("fog_100") as env:
        _, info = env.reset(seed=3)
    assert info["degraded"]["rgb"].all()  # fog beyond the training levels degrades RGB


def test_a_plugin_degradation_can_be_a_part():
    with uno_gym.registry_scope():
        uno_gym.register_degradation("ctest_invert", lambda image, severity, rng: 255 - image, modality="rgb")
        c = cond_lib.resolve("ctest_invert@left+depth_shot_noise")
        assert c.parts[0] == Part("rgb", "ctest_invert", 3, parts.REGIONS["left"])
        assert "ctest_invert" in parts.valid_parts()
        with _make("fog_0") as env:
            clean, _ = env.reset(seed=2)
        with _make(c.name) as env:
            obs, _ = env.reset(seed=2)
        w = obs["rgb"].shape[1]
        np.testing.assert_array_equal(obs["rgb"][:, : w // 2], 255 - clean["rgb"][:, : w // 2])


def test_a_mask_generator_region_is_seeded_per_episode():
    def blob(h, w, rng):
        m = np.zeros((h, w), bool)
        y, x = rng.integers(0, h - 4), rng.integers(0, w - 4)
        m[y:y + 4, x:x + 4] = True
        return m

    c = cond_lib.Condition("blob", parts=(Part("rgb", "blackout", 5, MaskRegion(blob, key="blob")),
                                          Part("depth", "shot_noise")))
    a, b = (cond_lib.degraded_masks(c, 32, 32, s)["rgb"] for s in (1, 2))
    assert a.sum() == b.sum() == 16 and not np.array_equal(a, b)
    np.testing.assert_array_equal(a, cond_lib.degraded_masks(c, 32, 32, 1)["rgb"])


def test_reuse_never_pairs_a_two_sensor_composite_with_a_one_sensor_condition():
    conds = ["depth_shot_noise", "snow", "fog_0", "snow+depth_shot_noise", "snow+motion_blur"]
    reuse = reuse_map(conds, ["rgb", "depth", "uno"])
    assert ("snow+depth_shot_noise", "depth") not in reuse and ("snow+depth_shot_noise", "rgb") not in reuse
    assert ("snow+depth_shot_noise", "uno") not in reuse
    assert reuse[("snow+motion_blur", "depth")] == "snow"  # RGB parts only: depth is the clean stream
    spec = catalog.COMPOSITE_CONDITIONS["joint_snow_shot"]  # a named composite is one measurement with its spec
    assert input_signature("joint_snow_shot", "depth") == input_signature(spec, "depth")


def test_perception_frames_of_a_composite():
    rng = np.random.default_rng(0)
    test = {"rgb": rng.integers(0, 255, (4, 16, 16, 3), dtype=np.uint8),
            "depth": rng.uniform(1, 40, (4, 16, 16, 1)).astype(np.float32),
            "segmentation": np.zeros((4, 16, 16), np.int64), "fog": np.zeros(4)}
    rgb, depth, _ = condition_frames(test, cond_lib.resolve("comp_blackout_lr"), 50.0, seed=0)
    dead_rgb, dead_depth = (rgb == 0).all(-1), depth[..., 0] == 0
    assert (dead_rgb | dead_depth).all() and not (dead_rgb & dead_depth).any()
    again = condition_frames(test, cond_lib.resolve("comp_blackout_lr"), 50.0, seed=0)
    np.testing.assert_array_equal(rgb, again[0])


@pytest.mark.parametrize("name", ["a+b", "x:2", "y@left", "joint_snow_shot", "depth_blackout"])
def test_plugin_degradation_names_cannot_clash_with_composites(name):
    with pytest.raises(ValueError, match="must not contain|clashes"):
        uno_gym.register_degradation(name, lambda image, severity, rng: image, modality="rgb")
