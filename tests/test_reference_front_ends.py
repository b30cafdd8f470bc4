"""The reference front-ends that tell fusion from switching: delta-switch, max-confidence, privileged-switch."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import uno_gym  # noqa: F401  (registers the environments)
from uno_gym import catalog
from uno_gym.fusion import delta_switch, get_fusion_rule, max_confidence
from uno_gym.perception import load_front_end
from uno_gym.wrappers import PerceptionObservation

TOL = dict(atol=1e-4, rtol=1e-4)


@pytest.fixture(scope="module")
def frames():
    """Rendered Drive frames: clean, RGB blacked out, and the complementary condition (with its masks)."""
    out = {}
    for cond in ("fog_0", "blackout", "comp_blackout_lr"):
        with gym.make("uno_gym/Drive-v0", condition=cond) as env:
            obs, info = env.reset(seed=11)
            for _ in range(3):
                obs, *_, info = env.step(env.unwrapped.autopilot())
            out[cond] = (obs["rgb"], obs["depth"], info["degraded"])
    return out


@pytest.fixture(scope="module")
def experts():
    return {m: load_front_end(m, "Drive") for m in ("rgb", "depth")}


def test_catalogue_rows():
    for name in ("delta-switch", "max-confidence", "privileged-switch"):
        assert name in catalog.front_ends() and catalog.front_end(name).study_rank is None
    assert catalog.front_end("delta-switch").calibration == "split"
    assert set(catalog.privileged_front_ends()) == {"oracle", "privileged-switch"}
    assert "privileged-switch" not in catalog.ranked_front_ends() and "delta-switch" in catalog.ranked_front_ends()
    assert "privileged-switch" not in catalog.composed_front_ends()  # it needs the environment's info
    assert catalog.front_end_reads("privileged-switch") == ("degraded",)
    with pytest.raises(ValueError, match="privileged=True"):
        catalog.FrontEndEntry("x", "rule_fusion", reads=("degraded",))
    with pytest.raises(ValueError, match="side inputs"):
        catalog.FrontEndEntry("x", "rule_fusion", reads=("weather",), privileged=True)


def test_rules_on_toy_maps():
    a = torch.tensor([0.7, 0.2, 0.1]).reshape(1, 3, 1, 1).repeat(2, 1, 1, 2)
    b = torch.tensor([0.1, 0.5, 0.4]).reshape(1, 3, 1, 1).repeat(2, 1, 1, 2)
    b[:, :, 0, 1] = torch.tensor([0.05, 0.9, 0.05])
    out = max_confidence({"a": a, "b": b})
    torch.testing.assert_close(out[:, :, 0, 0], a[:, :, 0, 0]) and torch.testing.assert_close(out[:, :, 0, 1],
                                                                                             b[:, :, 0, 1])
    picked = delta_switch({"a": a, "b": b}, deltas={"a": torch.tensor([1.0, 0.2]), "b": torch.tensor([0.5, 0.5])})
    torch.testing.assert_close(picked[0], a[0]) and torch.testing.assert_close(picked[1], b[1])
    with pytest.raises(ValueError, match="pass deltas"):
        get_fusion_rule("delta_switch")({"a": a})


@pytest.mark.parametrize("cond", ["fog_0", "blackout"])
def test_delta_switch_is_one_experts_map(frames, experts, cond):
    rgb, depth, _ = frames[cond]
    fe = load_front_end("delta-switch", "Drive")
    probs, deltas = fe.predict(rgb, depth)
    chosen = "rgb" if deltas["rgb"][0] >= deltas["depth"][0] else "depth"
    ref = experts[chosen].predict(rgb, depth)[0]
    np.testing.assert_allclose(probs, ref, **TOL)
    assert (probs.argmax(1) == ref.argmax(1)).all()
    if cond == "blackout":  # a black frame is far outside the RGB expert's clean range
        assert chosen == "depth" and deltas["rgb"][0] < deltas["depth"][0]


def test_max_confidence_picks_per_pixel(frames, experts):
    rgb, depth, _ = frames["fog_0"]
    probs, _ = load_front_end("max-confidence", "Drive").predict(rgb, depth)
    p_rgb, p_depth = (experts[m].predict(rgb, depth)[0] for m in ("rgb", "depth"))
    rgb_wins = p_rgb.max(1, keepdims=True) >= p_depth.max(1, keepdims=True)
    close = np.isclose(p_rgb.max(1), p_depth.max(1), atol=1e-4)[:, None]  # near ties may go either way
    np.testing.assert_allclose(np.where(close, 0, probs), np.where(close, 0, np.where(rgb_wins, p_rgb, p_depth)), **TOL)
    assert 0 < rgb_wins.mean() < 1  # both experts win somewhere on a rendered frame


def test_privileged_switch_takes_the_healthy_expert(frames, experts):
    rgb, depth, degraded = frames["comp_blackout_lr"]
    fe = load_front_end("privileged-switch", "Drive")
    assert fe.reads_degraded and fe.num_classes == experts["rgb"].num_classes
    probs, _ = fe.predict(rgb, depth, degraded=degraded)
    p_rgb, p_depth = (experts[m].predict(rgb, depth)[0] for m in ("rgb", "depth"))
    dead_rgb, dead_depth = degraded["rgb"][None, None], degraded["depth"][None, None]
    assert dead_rgb.any() and dead_depth.any()
    np.testing.assert_allclose(np.where(dead_rgb, probs, 0), np.where(dead_rgb, p_depth, 0), **TOL)
    np.testing.assert_allclose(np.where(dead_depth, probs, 0), np.where(dead_depth, p_rgb, 0), **TOL)
    clean_rgb, clean_depth, clean_masks = frames["fog_0"]  # neither degraded: the Noisy-Or of the two (noisyor)
    np.testing.assert_allclose(fe.predict(clean_rgb, clean_depth, degraded=clean_masks)[0],
                               load_front_end("noisyor", "Drive").predict(clean_rgb, clean_depth)[0], **TOL)
    np.testing.assert_allclose(fe.predict(clean_rgb, clean_depth)[0],  # told nothing: nothing is degraded
                               fe.predict(clean_rgb, clean_depth, degraded=clean_masks)[0], **TOL)
    with pytest.raises(ValueError, match="degradation masks"):
        fe.predict(rgb, depth, degraded={"rgb": degraded["rgb"]})


def test_the_wrapper_passes_the_masks(experts):
    env = gym.make("uno_gym/Drive-v0", condition="comp_blackout_lr", observe_segmentation=True)
    wrapped = PerceptionObservation(env, "privileged-switch", size=None)
    obs, info = wrapped.reset(seed=5)
    raw = env.unwrapped._observe()[0]  # the same state's sensors, rendered again (same noise-free blackouts)
    p_depth = experts["depth"].predict(raw["rgb"], raw["depth"])[0][0]
    dead_rgb = info["degraded"]["rgb"]
    assert dead_rgb.any()
    np.testing.assert_allclose(obs["semantic"][:, dead_rgb], p_depth[:, dead_rgb], **TOL)
    wrapped.close()


def test_the_vector_wrapper_passes_the_masks():
    from gymnasium.vector import SyncVectorEnv

    from uno_gym.wrappers import VectorPerceptionObservation

    envs = SyncVectorEnv([lambda: gym.make("uno_gym/Drive-v0", condition="comp_blackout_lr")] * 2)
    wrapped = VectorPerceptionObservation(envs, "privileged-switch", size=(16, 16))
    obs, infos = wrapped.reset(seed=[1, 2])
    assert obs["semantic"].shape[0] == 2 and obs["semantic"].shape[2:] == (16, 16)
    assert infos["degraded"]["rgb"].shape[0] == 2
    obs, *_ = wrapped.step(np.zeros((2, 2)))
    assert np.isfinite(obs["semantic"]).all()
    wrapped.close()
