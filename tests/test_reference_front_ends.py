"""The reference front-ends that tell fusion from switching: delta-switch, max-confidence, privileged-switch.

The two switches are compared with the protocol's subject (``uno++-gdc``), so they read its calibration, the in-loop
statistics: a comparison then measures fusion against switching, not one calibration against another.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import uno_gym  # noqa: F401  (registers the environments)
from uno_gym import catalog
from uno_gym.fusion import delta_switch, get_fusion_rule, max_confidence
from uno_gym.perception import load_front_end
from uno_gym.perception.loader import EXPERT_INPUTS, compose, load_loop_calibration
from uno_gym.perception.weights import load_models, shipped_dir
from uno_gym.preprocess import to_tensors
from uno_gym.uncertainty import CalibrationStats
from uno_gym.wrappers import PerceptionObservation

TOL = dict(atol=1e-4, rtol=1e-4)
SUBJECT = "uno++-gdc"
"""The v1 protocol's subject (``docs/protocols/v1.md``): the method the two switches are compared with."""
SWITCHES = ("delta-switch", "max-confidence")


@pytest.fixture(scope="module")
def frames():
    """Rendered Drive frames: clean, RGB blacked out, the complementary condition (with its masks), noisy depth."""
    out = {}
    for cond in ("fog_0", "blackout", "comp_blackout_lr", "depth_impulse_noise"):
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
    for name in SWITCHES:  # the subject's calibration, the in-loop statistics
        assert catalog.front_end(name).calibration == catalog.front_end(SUBJECT).calibration == "loop"
        assert catalog.loop_calibrated(name) and catalog.front_end(name).link is None
        assert not catalog.front_end(name).leak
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


@pytest.fixture(scope="module")
def batch(frames):
    """The clean, RGB-blackout and noisy-depth frames as one batch, and the δ the subject reports on them."""
    names = ("fog_0", "blackout", "depth_impulse_noise")
    rgb, depth = (np.stack([frames[c][i] for c in names]) for i in (0, 1))
    _, deltas = load_front_end(SUBJECT, "Drive").predict(rgb, depth)
    return rgb, depth, deltas


def test_switches_hold_the_subjects_statistics():
    """Composed from one weights directory, the switches and the subject hold the same in-loop statistics object
    (not the perception validation split's); loaded, the same values and the same metrics."""
    path = shipped_dir("Drive")
    models, manifest = load_models(path)
    n = len(manifest["class_names"])
    split = CalibrationStats.load(path / catalog.CALIBRATION_FILE, experts=list(EXPERT_INPUTS), num_classes=n)
    loop = load_loop_calibration(path, n, required=True)
    assert loop.stats.to_dict() != split.to_dict()  # else this test could not tell the two apart
    modules = {name: compose(name, models, split, manifest["temperatures"], loop=loop) for name in (SUBJECT, *SWITCHES)}
    for name in SWITCHES:
        assert modules[name].uses_deviation and modules[name].stats is loop.stats is modules[SUBJECT].stats
        assert modules[name].metrics == modules[SUBJECT].metrics
    subject = load_front_end(SUBJECT, "Drive", backend="eager").module
    for name in SWITCHES:
        module = load_front_end(name, "Drive", backend="eager").module
        assert module.stats.to_dict() == subject.stats.to_dict() == loop.stats.to_dict()
        assert module.metrics == subject.metrics


def test_delta_switch_picks_the_expert_with_the_higher_loop_delta(batch, experts):
    """Per frame, the expert whose in-loop δ (as the subject reports it) is higher, alone, with its own softmax."""
    rgb, depth, subject_deltas = batch
    probs, deltas = load_front_end("delta-switch", "Drive").predict(rgb, depth)
    for m in EXPERT_INPUTS:  # the same δ as the subject's, frame by frame
        np.testing.assert_allclose(deltas[m], subject_deltas[m], **TOL)
    p = {m: experts[m].predict(rgb, depth)[0] for m in EXPERT_INPUTS}
    chosen = ["rgb" if subject_deltas["rgb"][i] >= subject_deltas["depth"][i] else "depth" for i in range(len(rgb))]
    for i, m in enumerate(chosen):
        np.testing.assert_allclose(probs[i], p[m][i], **TOL)
    assert chosen[1] == "depth" and chosen[2] == "rgb"  # the blacked-out camera, the noisy depth sensor lose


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


def test_max_confidence_picks_per_pixel_among_the_calibrated_softmaxes(batch):
    """Per pixel, the distribution ``softmax(logits · δ)`` (δ = δ_min, in-loop, as the subject reports it) of the
    expert whose top class is more probable, computed here from the experts' own logits."""
    rgb, depth, subject_deltas = batch
    fe = load_front_end("max-confidence", "Drive", backend="eager")  # the folded fast path: tests/test_fast_inference.py
    probs, deltas = fe.predict(rgb, depth)
    for m in EXPERT_INPUTS:
        np.testing.assert_allclose(deltas[m], subject_deltas[m], **TOL)
    r, d = to_tensors(rgb, depth, fe.max_depth)
    with torch.no_grad():
        logits = {m: load_front_end(m, "Drive", backend="eager").module.model(r if m == "rgb" else d)
                  for m in EXPERT_INPUTS}
    raw = {m: torch.softmax(z, 1).numpy() for m, z in logits.items()}
    cal = {m: torch.softmax(z * torch.as_tensor(subject_deltas[m])[:, None, None, None], 1).numpy()
           for m, z in logits.items()}
    top = {m: p.max(1, keepdims=True) for m, p in cal.items()}
    rgb_wins = top["rgb"] >= top["depth"]
    close = np.isclose(top["rgb"], top["depth"], atol=1e-4)  # near ties may go either way
    np.testing.assert_allclose(np.where(close, 0, probs), np.where(close, 0, np.where(rgb_wins, cal["rgb"], cal["depth"])),
                               **TOL)
    assert 0 < rgb_wins[0].mean() < 1  # both experts win somewhere on the clean frame
    raw_rgb_wins = raw["rgb"].max(1, keepdims=True) >= raw["depth"].max(1, keepdims=True)
    assert (rgb_wins != raw_rgb_wins).any()  # on these frames the calibration changes the choice somewhere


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
