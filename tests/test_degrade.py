"""Tests for uno_gym.degrade: contracts (shape, dtype, range, purity, determinism), severity ordering,
visible effect at severity 3, locality of patch corruptions, and input validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uno_gym import degrade

RGB = degrade.names("rgb")
DEPTH = degrade.names("depth")
SEVERITIES = (1, 2, 3, 4, 5)
MAX_DEPTH = 50.0
DETERMINISTIC_RGB = {"brightness", "contrast", "defocus_blur", "pixelate", "jpeg_compression"}
DETERMINISTIC_DEPTH = {"quantization"}


def textured_rgb(h: int = 64, w: int = 64) -> np.ndarray:
    """Smooth colour gradient plus a rectangle, a disc and a dark line."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([x / w * 200 + 30, y / h * 180 + 40, (x + y) / (h + w) * 150 + 60], -1).astype(np.uint8)
    cv2.rectangle(img, (w // 8, h // 8), (w * 3 // 8, h * 7 // 16), (230, 40, 40), -1)
    cv2.circle(img, (w * 11 // 16, h * 5 // 8), max(2, min(h, w) // 6), (20, 200, 60), -1)
    cv2.line(img, (0, h - 4), (w - 1, h // 2), (10, 10, 10), 2)
    return img


def depth_ramp(h: int = 64, w: int = 64) -> np.ndarray:
    """Depth ramp from 1 m (top) to 40 m (bottom), float32 (H, W, 1)."""
    col = np.linspace(1.0, 40.0, h, dtype=np.float32)[:, None]
    return np.tile(col, (1, w))[..., None].copy()


IMG = textured_rgb()
DEP = depth_ramp()


def run(name: str, modality: str, image: np.ndarray, severity: int, seed: int) -> np.ndarray:
    return degrade.apply(
        name, image, severity, np.random.default_rng(seed), modality=modality, max_depth=MAX_DEPTH
    )


def mean_abs(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean())


# --- API ----------------------------------------------------------------------------------------------


def test_names_cover_the_spec():
    assert set(RGB) == {
        "fog", "frost", "snow", "motion_blur", "brightness", "blackout", "impulse_noise", "gaussian_noise",
        "shot_noise", "contrast", "defocus_blur", "pixelate", "jpeg_compression", "occlusion", "lens_dirt",
        "signal_loss", "flatline",
    }  # fmt: skip
    assert set(DEPTH) == {"gaussian_noise", "shot_noise", "impulse_noise", "holes", "quantization", "dropout",
                          "signal_loss", "flatline"}
    assert degrade.names() == RGB
    assert all(name in degrade.tables.RGB_TABLES for name in RGB)
    assert all(name in degrade.tables.DEPTH_TABLES for name in DEPTH)
    assert all(
        len(t) == 5 for t in (*degrade.tables.RGB_TABLES.values(), *degrade.tables.DEPTH_TABLES.values())
    )


def test_unknown_modality_lists_valid_ones():
    with pytest.raises(ValueError, match="rgb.*depth"):
        degrade.names("thermal")
    with pytest.raises(ValueError, match="valid modalities"):
        degrade.apply("snow", IMG, 3, np.random.default_rng(0), modality="lidar")


def test_module_functions_match_apply():
    for name in RGB:
        fn = getattr(degrade.rgb, name)
        assert np.array_equal(fn(IMG, 3, np.random.default_rng(4)), run(name, "rgb", IMG, 3, 4))
    for name in DEPTH:
        fn = getattr(degrade.depth, name)
        out = fn(DEP, 3, np.random.default_rng(4), max_depth=MAX_DEPTH)
        assert np.array_equal(out, run(name, "depth", DEP, 3, 4))


# --- contracts: shape, dtype, range, purity -----------------------------------------------------------


@pytest.mark.parametrize("name", RGB)
def test_rgb_contract_every_severity(name):
    before = IMG.copy()
    for sev in SEVERITIES:
        out = run(name, "rgb", IMG, sev, sev)
        assert out.shape == IMG.shape and out.dtype == np.uint8
        assert out is not IMG and not np.shares_memory(out, IMG)
    assert np.array_equal(IMG, before), "input was modified"


@pytest.mark.parametrize("name", DEPTH)
def test_depth_contract_every_severity(name):
    before = DEP.copy()
    for sev in SEVERITIES:
        out = run(name, "depth", DEP, sev, sev)
        assert out.shape == DEP.shape and out.dtype == np.float32
        assert np.isfinite(out).all()
        assert out.min() >= 0.0 and out.max() <= MAX_DEPTH
        assert not np.shares_memory(out, DEP)
    assert np.array_equal(DEP, before), "input was modified"


def test_depth_beyond_max_depth_is_clipped():
    far = DEP * 3.0  # up to 120 m with max_depth 50
    for name in DEPTH:
        out = run(name, "depth", far, 1, 0)
        assert out.max() <= MAX_DEPTH and out.min() >= 0.0


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(8, 96),
    w=st.integers(8, 96),
    name=st.sampled_from(RGB),
    severity=st.sampled_from(SEVERITIES),
    seed=st.integers(0, 2**32 - 1),
)
def test_rgb_any_size(h, w, name, severity, seed):
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    out = run(name, "rgb", img, severity, seed)
    assert out.shape == (h, w, 3) and out.dtype == np.uint8


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(8, 96),
    w=st.integers(8, 96),
    name=st.sampled_from(DEPTH),
    severity=st.sampled_from(SEVERITIES),
    seed=st.integers(0, 2**32 - 1),
    max_depth=st.floats(0.1, 500.0),
)
def test_depth_any_size_and_range(h, w, name, severity, seed, max_depth):
    img = (np.random.default_rng(seed).random((h, w, 1), dtype=np.float32) * max_depth).astype(np.float32)
    out = degrade.apply(
        name, img, severity, np.random.default_rng(seed), modality="depth", max_depth=max_depth
    )
    assert out.shape == (h, w, 1) and out.dtype == np.float32
    assert np.isfinite(out).all() and out.min() >= 0.0 and float(out.max()) <= max_depth


# --- determinism --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("modality", "name"), [("rgb", n) for n in RGB] + [("depth", n) for n in DEPTH])
def test_same_seed_same_output(modality, name):
    image = IMG if modality == "rgb" else DEP
    assert np.array_equal(run(name, modality, image, 3, 7), run(name, modality, image, 3, 7))


@pytest.mark.parametrize(
    ("modality", "name"),
    [("rgb", n) for n in RGB if n not in DETERMINISTIC_RGB | {"blackout", "flatline"}]
    + [("depth", n) for n in DEPTH if n not in DETERMINISTIC_DEPTH | {"flatline"}],
)
def test_different_seed_different_output(modality, name):
    image = IMG if modality == "rgb" else DEP
    assert not np.array_equal(run(name, modality, image, 3, 1), run(name, modality, image, 3, 2))


def test_partial_blackout_is_random_full_blackout_is_black():
    assert not np.array_equal(run("blackout", "rgb", IMG, 1, 1), run("blackout", "rgb", IMG, 1, 2))
    for sev in (3, 4, 5):
        assert not run("blackout", "rgb", IMG, sev, 0).any()


@pytest.mark.parametrize("modality", ["rgb", "depth"])
def test_sensor_failures_replace_a_rectangle_then_the_frame(modality):
    """signal_loss / flatline (validation sensor failures): part of the frame at severity 1, all of it from 3;
    flatline holds one value, signal_loss spreads over the sensor's range independently of the scene."""
    image = IMG if modality == "rgb" else DEP
    stuck = 128 if modality == "rgb" else np.float32(0.5 * MAX_DEPTH)
    partial = run("flatline", modality, image, 1, 3)
    hit = np.all(partial == stuck, axis=-1)
    assert 0.4 < hit.mean() < 0.6 and np.array_equal(partial[~hit], image[~hit])
    assert np.all(run("flatline", modality, image, 3, 0) == stuck)
    noise = run("signal_loss", modality, image, 3, 0)
    other = run("signal_loss", modality, np.zeros_like(image), 3, 0)
    assert np.array_equal(noise, other)  # no trace of the scene left
    top = 255 if modality == "rgb" else MAX_DEPTH
    assert noise.min() < 0.05 * top and noise.max() > 0.95 * top and abs(noise.mean() / top - 0.5) < 0.05


def test_no_global_rng_use():
    np.random.seed(0)  # noqa: NPY002 - checking that the legacy global state is left alone
    state = np.random.get_state()[1].copy()  # noqa: NPY002
    for name in RGB:
        run(name, "rgb", IMG, 3, 0)
    for name in DEPTH:
        run(name, "depth", DEP, 3, 0)
    assert np.array_equal(np.random.get_state()[1], state)  # noqa: NPY002


# --- severity ordering and visible effect -------------------------------------------------------------

SEEDS = range(6)


def _distances(name: str, modality: str) -> list[float]:
    image = IMG if modality == "rgb" else DEP
    return [
        float(np.mean([mean_abs(run(name, modality, image, s, seed), image) for seed in SEEDS]))
        for s in SEVERITIES
    ]


@pytest.mark.parametrize("name", RGB)
def test_rgb_distance_non_decreasing_with_severity(name):
    d = _distances(name, "rgb")
    assert all(b >= a - 0.1 for a, b in zip(d, d[1:])), d
    assert d[-1] > d[0], d


@pytest.mark.parametrize("name", DEPTH)
def test_depth_distance_non_decreasing_with_severity(name):
    d = _distances(name, "depth")
    assert all(b >= a - 0.01 for a, b in zip(d, d[1:])), d
    assert d[-1] > d[0], d


@pytest.mark.parametrize("name", RGB)
def test_rgb_severity_3_is_visible(name):
    assert mean_abs(run(name, "rgb", IMG, 3, 0), IMG) > 3.0  # grey levels out of 255


@pytest.mark.parametrize("name", DEPTH)
def test_depth_severity_3_is_visible(name):
    assert mean_abs(run(name, "depth", DEP, 3, 0), DEP) > 0.005 * MAX_DEPTH


@pytest.mark.parametrize("name", ["occlusion", "lens_dirt"])
def test_patch_corruptions_are_spatially_local(name):
    for seed in SEEDS:
        out = run(name, "rgb", IMG, 3, seed)
        changed = np.any(out != IMG, axis=-1)
        assert 0.01 < changed.mean() < 0.6


def test_depth_holes_and_dropout_only_zero_pixels():
    for name in ("holes", "dropout"):
        out = run(name, "depth", DEP, 3, 0)
        changed = out != DEP
        assert changed.any() and np.all(out[changed] == 0.0)


def test_quantization_levels():
    out = run("quantization", "depth", DEP, 5, 0)
    assert len(np.unique(out)) <= degrade.tables.DEPTH_TABLES["quantization"][4]


def test_brightness_brightens_and_contrast_flattens():
    assert run("brightness", "rgb", IMG, 3, 0).astype(float).mean() > IMG.mean() + 10
    assert run("contrast", "rgb", IMG, 3, 0).astype(float).std() < 0.5 * IMG.std()


# --- validation ---------------------------------------------------------------------------------------


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="fog") as exc:
        degrade.apply("sandstorm", IMG, 3, np.random.default_rng(0))
    assert "sandstorm" in str(exc.value)
    with pytest.raises(ValueError, match="quantization"):
        degrade.apply("fog", DEP, 3, np.random.default_rng(0), modality="depth")


@pytest.mark.parametrize("severity", [0, 6, 2.5, -1, True, "3", None])
def test_bad_severity(severity):
    with pytest.raises(ValueError, match="1 to 5"):
        degrade.apply("snow", IMG, severity, np.random.default_rng(0))
    with pytest.raises(ValueError, match="1 to 5"):
        degrade.rgb.snow(IMG, severity, np.random.default_rng(0))
    with pytest.raises(ValueError, match="1 to 5"):
        degrade.apply("dropout", DEP, severity, np.random.default_rng(0), modality="depth")


def test_numpy_integer_severity_accepted():
    out = degrade.apply("snow", IMG, np.int64(3), np.random.default_rng(0))
    assert np.array_equal(out, run("snow", "rgb", IMG, 3, 0))


@pytest.mark.parametrize(
    "image",
    [
        IMG.astype(np.float32) / 255.0,  # float RGB
        IMG[..., 0],  # (H, W)
        IMG[..., :1],  # one channel
        np.zeros((4, 4, 3), np.uint8),  # too small
        IMG.tolist(),  # not an array
    ],
)
def test_bad_rgb_image(image):
    with pytest.raises(ValueError, match=r"uint8 array of shape \(H, W, 3\)"):
        degrade.apply("fog", image, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"uint8 array of shape \(H, W, 3\)"):
        degrade.rgb.motion_blur(image, 3, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (DEP.astype(np.float64), r"float32 array of shape \(H, W, 1\)"),
        (DEP[..., 0], r"float32 array of shape \(H, W, 1\)"),
        (np.where(DEP > 20, np.nan, DEP).astype(np.float32), "NaN or inf"),
        (np.where(DEP > 20, np.inf, DEP).astype(np.float32), "NaN or inf"),
        (DEP - 5.0, "negative depth"),
    ],
)
def test_bad_depth_image(image, match):
    for name in DEPTH:
        with pytest.raises(ValueError, match=match):
            degrade.apply(name, image, 3, np.random.default_rng(0), modality="depth")
    with pytest.raises(ValueError, match=match):
        degrade.depth.holes(image, 3, np.random.default_rng(0))


@pytest.mark.parametrize("max_depth", [0.0, -1.0, float("nan"), float("inf"), "50"])
def test_bad_max_depth(max_depth):
    with pytest.raises(ValueError, match="max_depth"):
        degrade.apply("dropout", DEP, 3, np.random.default_rng(0), modality="depth", max_depth=max_depth)


@pytest.mark.parametrize("rng", [0, None, np.random.RandomState(0), np.random])
def test_bad_rng(rng):
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        degrade.apply("gaussian_noise", IMG, 3, rng)
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        degrade.depth.gaussian_noise(DEP, 3, rng)


@pytest.mark.parametrize("name", [["snow"], None, 3, b"snow"])
def test_non_string_name_lists_valid_names(name):
    with pytest.raises(ValueError, match=r"unknown rgb corruption .*valid rgb corruptions: \['fog'"):
        degrade.apply(name, IMG, 3, np.random.default_rng(0))


@pytest.mark.parametrize("modality", [["rgb"], None, 0])
def test_non_string_modality_lists_valid_ones(modality):
    with pytest.raises(ValueError, match=r"valid modalities: \['rgb', 'depth'\]"):
        degrade.apply("snow", IMG, 3, np.random.default_rng(0), modality=modality)


@pytest.mark.parametrize("severity", [np.int32(1), np.uint8(5), np.int16(2), np.int64(4)])
def test_every_numpy_integer_severity_accepted(severity):
    for name, modality, image in (("snow", "rgb", IMG), ("dropout", "depth", DEP), ("motion_blur", "rgb", IMG)):
        out = run(name, modality, image, severity, 1)
        assert np.array_equal(out, run(name, modality, image, int(severity), 1))


@pytest.mark.parametrize("severity", [np.bool_(True), np.float64(3.0), np.float32(2)])
def test_numpy_non_integer_severity_rejected(severity):
    with pytest.raises(ValueError, match="1 to 5"):
        degrade.apply("snow", IMG, severity, np.random.default_rng(0))


@pytest.mark.parametrize("max_depth", [np.float32(20.0), np.int64(20), 20])
def test_numpy_max_depth_accepted(max_depth):
    out = degrade.apply("gaussian_noise", DEP, 3, np.random.default_rng(0), modality="depth", max_depth=max_depth)
    ref = degrade.apply("gaussian_noise", DEP, 3, np.random.default_rng(0), modality="depth", max_depth=20.0)
    assert np.array_equal(out, ref) and out.max() <= 20.0
