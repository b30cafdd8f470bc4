"""One front-end contract: the ``FrontEnd`` base class, ``check_front_end``'s behaviour checks (determinism, batch
rows, inputs left unchanged, declared inputs), ``registry_scope``, ``register_variant`` (in study workers too),
``load_front_end``'s spec overrides and ``uno_gym.load_policy``."""

from __future__ import annotations

import multiprocessing as mp
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV

import uno_gym
from uno_gym import catalog, degrade, plugins
from uno_gym.perception import load_front_end
from uno_gym.perception.frontend import OracleFrontEnd
from uno_gym.perception.loader import LearnedFrontEnd
from uno_gym.perception.reference import PrivilegedSwitch
from uno_gym.plugins import CheckedFrontEnd

ROOT = Path(__file__).resolve().parent.parent
FRAMES = (np.random.default_rng(0).integers(0, 255, (2, 64, 64, 3), dtype=np.uint8),
          np.random.default_rng(1).uniform(0.5, 20.0, (2, 64, 64, 1)).astype(np.float32))


@pytest.fixture
def env():
    e = gym.make(ENV, width=32, height=32)
    yield e
    e.close()


@pytest.fixture(autouse=True)
def scope():
    with uno_gym.registry_scope():
        yield


class Good(uno_gym.FrontEnd):
    """A well-behaved plugin: probabilities from the RGB frame alone, one deviation ratio per frame."""

    num_classes = 6

    def __init__(self, env_family: str = "Navigate") -> None:
        self.env_family = env_family

    def _probs(self, rgb: np.ndarray) -> np.ndarray:
        x = np.asarray(rgb, np.float32)
        x = (x[None] if x.ndim == 3 else x).mean(-1) / 255.0  # B,H,W
        logits = np.stack([x * (c + 1) for c in range(self.num_classes)], axis=1)
        e = np.exp(logits - logits.max(1, keepdims=True))
        return (e / e.sum(1, keepdims=True)).astype(np.float32)

    def predict(self, rgb, depth):
        probs = self._probs(rgb)
        return probs, {"trust": probs.max(1).mean(axis=(1, 2))}


class Nondeterministic(Good):
    def __init__(self, env_family: str = "Navigate") -> None:
        super().__init__(env_family)
        self.rng = np.random.default_rng()

    def predict(self, rgb, depth):
        probs, deltas = super().predict(rgb, depth)
        return probs, {"trust": self.rng.uniform(0, 1, probs.shape[0]).astype(np.float32)}


class BatchDependent(Good):
    def predict(self, rgb, depth):
        probs, _ = super().predict(rgb, depth)
        trust = probs.max(1).mean(axis=(1, 2))
        return probs, {"trust": (trust / trust.max()).astype(np.float32)}  # normalised over the batch


class Mutating(Good):
    def predict(self, rgb, depth):
        out = super().predict(rgb, depth)
        depth *= 0.5  # in place: the caller's frame changes
        return out


class ReadsDepth(Good):
    """Declared as RGB-only below, but its deviation ratio reads depth."""

    def predict(self, rgb, depth):
        probs, _ = super().predict(rgb, depth)
        d = np.asarray(depth, np.float32)
        d = d[None] if d.ndim == 3 else d
        rows = d.reshape(d.shape[0], -1)
        return probs, {"trust": (rows.mean(1) / (1 + rows.max(1))).astype(np.float32)}


# ---------------------------------------------------------------------- the base class
def test_the_base_class_states_the_defaults_and_the_built_ins_use_it():
    fe = Good()
    assert (fe.name, fe.max_depth, fe.frame_size, fe.class_names) == ("Good", None, None, None)
    assert not fe.uses_segmentation and not fe.reads_degraded
    fe.name = "mine"
    assert fe.name == "mine" and Good().name == "Good"
    with pytest.raises(TypeError, match="abstract"):
        uno_gym.FrontEnd()
    for cls in (LearnedFrontEnd, OracleFrontEnd, PrivilegedSwitch, CheckedFrontEnd):
        assert issubclass(cls, uno_gym.FrontEnd), cls
    assert "predict(rgb, depth)" in uno_gym.FrontEnd.__doc__ and "declares" in uno_gym.FrontEnd.__doc__
    for attr in ("name", "num_classes", "max_depth", "frame_size", "inputs"):
        assert attr in plugins.register_front_end.__doc__, attr


def test_isinstance_is_true_for_a_subclass_or_the_required_attributes_only():
    class Duck:
        name, num_classes = "duck", 6

        def predict(self, rgb, depth):
            raise NotImplementedError

    class NoName:
        num_classes = 6

        def predict(self, rgb, depth):
            raise NotImplementedError

    assert isinstance(Good(), uno_gym.FrontEnd) and isinstance(Duck(), uno_gym.FrontEnd)
    assert not isinstance(NoName(), uno_gym.FrontEnd) and not isinstance(object(), uno_gym.FrontEnd)
    assert not isinstance(Duck(), LearnedFrontEnd)  # a subclass's isinstance stays nominal


def test_the_dead_helper_is_gone():
    assert not hasattr(plugins, "check_prediction")


# ---------------------------------------------------------------------- the behaviour checks
def test_a_good_plugin_passes_every_check(env):
    uno_gym.check_front_end(Good(), env)
    uno_gym.check_front_end(Good(), env, inputs=("rgb",))  # it reads RGB alone


@pytest.mark.parametrize("plugin, inputs, match", [
    (Nondeterministic, None, r"predict is not deterministic: the same frame twice gave outputs that differ"),
    (BatchDependent, None, r"batch rows differ from the same frames predicted alone \(rows \[.*\] of a batch of 3"),
    (Mutating, None, r"predict modified its depth input in place"),
    (ReadsDepth, ("rgb",), r"it reads depth, which it does not declare \(inputs=\('rgb',\)\).*declare it "
                           r"\(register_front_end\('ReadsDepth', factory, inputs=\('rgb', 'depth'\)\)\)"),
])
def test_each_broken_plugin_is_refused_naming_what_it_breaks(env, plugin, inputs, match):
    with pytest.raises(ValueError, match=rf"(?s)front-end '{plugin.__name__}' breaks the uno_gym.FrontEnd contract "
                                         rf"\(1 problem\).*{match}"):
        uno_gym.check_front_end(plugin(), env, inputs=inputs)


def test_reading_depth_passes_once_declared(env):
    uno_gym.check_front_end(ReadsDepth(), env, inputs=("rgb", "depth"))
    uno_gym.check_front_end(ReadsDepth(), env)  # not registered: both streams by default


def test_a_registered_plugin_that_reads_an_undeclared_input_is_refused_on_first_use(env):
    from uno_gym.wrappers import PerceptionObservation

    uno_gym.register_front_end("sneaky", ReadsDepth, inputs=("rgb",))
    with pytest.raises(ValueError, match=r"(?s)front-end 'sneaky' breaks .*it reads depth, which it does not declare"):
        uno_gym.check_front_end(load_front_end("sneaky", env=ENV), env)  # its registered inputs, by default
    wrapped = PerceptionObservation(gym.make(ENV, width=32, height=32), "sneaky", (16, 16))
    with pytest.raises(ValueError, match=r"(?s)'sneaky' breaks .*register_front_end\('sneaky', factory, "
                                         r"inputs=\('rgb', 'depth'\)\)"):
        wrapped.reset(seed=0)  # the first use in this process
    assert "sneaky" not in plugins._CHECKED
    uno_gym.register_front_end("mutating", Mutating)
    with pytest.raises(ValueError, match="predict modified its depth input in place"):
        load_front_end("mutating", env=ENV).predict(*FRAMES)
    uno_gym.register_front_end("fine", Good, inputs=("rgb",))
    load_front_end("fine", env=ENV).predict(*FRAMES)
    assert "fine" in plugins._CHECKED


def test_the_wrappers_and_the_checker_refuse_a_misfit_in_the_same_words(env):
    from uno_gym.wrappers import PerceptionObservation

    class Trained(Good):
        max_depth, frame_size = 30.0, (48, 64)

    with pytest.raises(ValueError) as checked:
        uno_gym.check_front_end(Trained(), env)
    with pytest.raises(ValueError) as wrapped:
        PerceptionObservation(gym.make(ENV, width=32, height=32), Trained())
    for part in ("it was trained with max_depth 30 m (its depth input is metres / max_depth) but the environment has "
                 "max_depth 20 m; make the environment with max_depth=30",
                 "it was trained on 64x48 frames but the environment renders 32x32; make the environment with "
                 "width=64, height=48"):
        assert part in str(checked.value) and part in str(wrapped.value), part
    assert str(wrapped.value).startswith("front-end 'Trained' does not fit the environment: ")


def test_the_shipped_examples_and_built_ins_pass():
    wide = gym.make(ENV)  # the shipped weights' own frames
    try:
        example = plugins._import_plugin(str(ROOT / "examples" / "max_confidence_fusion.py"))
        fusion = sys.modules[plugins._module_name(example)].MaxConfidenceFusion
        assert issubclass(fusion, uno_gym.FrontEnd)
        uno_gym.check_front_end(fusion(ENV), wide, inputs=("rgb", "depth"))
        for name in ("rgb", "depth"):  # the single experts read only their own stream, on either path
            uno_gym.check_front_end(load_front_end(name, env=ENV), wide)
        uno_gym.check_front_end(load_front_end("depth", env=ENV, backend="eager"), wide)  # batch rows round: 3e-4
    finally:
        wide.close()


# ---------------------------------------------------------------------- registry_scope
def test_registry_scope_undoes_every_registration():
    fronts, rgb, loaded = catalog.front_ends(), degrade.names("rgb"), plugins.loaded_modules()
    with uno_gym.registry_scope():
        uno_gym.register_front_end("scoped", Good)
        uno_gym.register_degradation("scoped_deg", lambda image, severity, rng: image, modality="rgb")
        uno_gym.register_variant("uno-scoped", base="uno", calibration="loop")
        plugins.load_plugins(str(ROOT / "examples" / "rain_streaks.py"))
        assert {"scoped", "uno-scoped"} <= set(catalog.front_ends()) and {"scoped_deg", "rain"} <= set(degrade.names())
        assert "uno_gym_plugin_rain_streaks" in sys.modules
    assert (catalog.front_ends(), degrade.names("rgb"), plugins.loaded_modules()) == (fronts, rgb, loaded)
    assert "uno_gym_plugin_rain_streaks" not in sys.modules and not catalog.is_variant("uno-scoped")
    with uno_gym.registry_scope():  # forgotten, so loading it again registers it again
        plugins.load_plugins(str(ROOT / "examples" / "rain_streaks.py"))
        assert "rain" in degrade.names("rgb")


# ---------------------------------------------------------------------- variants
def test_a_variant_is_registered_loaded_and_recorded():
    uno_gym.register_variant("uno++-k4", base="uno++-gd", link_power=4)
    entry = catalog.front_end("uno++-k4")
    assert (entry.kind, entry.leak, entry.calibration, entry.link) == ("uno", True, "loop", catalog.Link("relative", 4.0))
    assert entry.study_rank is None and not entry.summary and "uno++-k4" in catalog.composed_front_ends()
    assert "uno++-k4" not in catalog.chosen_links() and catalog.chosen_links()["uno++-gd"].name == "relative"
    ref = 'variant:uno++-k4|base="uno++-gd"|link_power=4.0'
    assert plugins.loaded_modules()[-1] == ref and plugins.recorded_refs([ref]) == [ref]
    assert plugins.plugin_hashes([ref]) == {ref: None}
    a = load_front_end("uno++-k4", env="Navigate", backend="eager").predict(*FRAMES)
    b = load_front_end("uno++-gd", env="Navigate", backend="eager", link_power=4).predict(*FRAMES)
    np.testing.assert_array_equal(a[0], b[0])
    uno_gym.register_variant("uno++-k4", base="uno++-gd", link_power=2)  # replaced, recorded once
    assert catalog.front_end("uno++-k4").link.power == 2.0
    assert [r for r in plugins.loaded_modules() if "uno++-k4" in r] == ['variant:uno++-k4|base="uno++-gd"|link_power=2.0']


def test_a_variant_comes_back_from_its_record():
    uno_gym.register_variant("uno-sm", base="uno", fusion="soft_mult")
    record = plugins.loaded_modules()
    plugins.unregister("uno-sm")
    assert "uno-sm" not in catalog.front_ends() and not any("uno-sm" in r for r in plugins.loaded_modules())
    plugins.load_plugins(list(record))  # as a study worker or `uno-gym study report` does
    assert catalog.front_end("uno-sm").fusion == "soft_mult" and plugins.loaded_modules() == record


def test_a_variant_registered_by_a_plugin_module_is_recorded_as_that_module(tmp_path):
    path = tmp_path / "k_variants.py"
    path.write_text("import uno_gym\nuno_gym.register_variant('uno-k3', base='uno-gd', link_power=3)\n")
    plugins.load_plugins(str(path))
    assert catalog.front_end("uno-k3").link.power == 3.0
    assert plugins.loaded_modules()[-1] == str(path.resolve())  # importing it again re-creates the variant


@pytest.mark.parametrize("name, base, spec, match", [
    ("uno++", "uno", {"fusion": "soft_mult"}, "clashes with a built-in front-end"),
    ("v", "oracle", {}, "is not composed from weights"),
    ("v", "rgb", {"fusion": "soft_mult"}, "is the single network 'rgb'"),
    ("v", "uno", {"temperature": 2}, r"unknown spec fields \['temperature'\]; valid: fusion, calibration"),
    ("v", "uno", {"calibration": "sometimes"}, "unknown calibration 'sometimes'"),
    ("v", "uno", {"fusion": "sometimes"}, "unknown fusion rule 'sometimes'"),
    ("v", "uno", {"link_power": 2}, "has no link: a link_power needs link=TYPE"),
    ("v", "uno++-gd", {"link_power": -1}, r"power must be None .* \[0, 100\)"),
    ("v", "uno", {"link": "sometimes"}, "unknown link type 'sometimes'"),
    ("v", "uno", {"leak": "yes"}, "leak must be True or False"),
    ("v", "no-such", {}, "unknown front-end 'no-such'"),
    ("v", "uno", {"fusion": object()}, "spec values must be JSON"),
])
def test_a_bad_variant_is_refused(name, base, spec, match):
    before = catalog.front_ends()
    with pytest.raises(ValueError, match=match):
        uno_gym.register_variant(name, base=base, **spec)
    assert catalog.front_ends() == before


def test_a_plugin_name_is_not_taken_by_a_variant_nor_the_reverse():
    uno_gym.register_front_end("mine", Good)
    with pytest.raises(ValueError, match="clashes with a plugin"):
        uno_gym.register_variant("mine", base="uno", calibration="loop")
    uno_gym.register_variant("uno-v", base="uno", calibration="loop")
    with pytest.raises(ValueError, match=r"clashes with a variant \(uno_gym.register_variant\)"):
        uno_gym.register_front_end("uno-v", Good)


def _front_end_in_worker(record, name, queue):
    from uno_gym import catalog as cat
    from uno_gym import plugins as plug

    absent = name not in cat.front_ends()  # a fresh process: registered at run time in the parent only
    plug.load_plugins(record)  # what EpisodeWorker does with WorkerSpec.plugins
    entry = cat.front_end(name)
    queue.put((absent, entry.name, entry.link.type, entry.link.power))


def test_a_variant_registered_at_run_time_is_found_in_a_forkserver_worker():
    uno_gym.register_variant("uno++-k5", base="uno++-gd", link_power=5)
    ctx = mp.get_context("forkserver")
    queue = ctx.Queue()
    proc = ctx.Process(target=_front_end_in_worker, args=(plugins.loaded_modules(), "uno++-k5", queue))
    proc.start()
    try:
        assert queue.get(timeout=120) == (True, "uno++-k5", "relative", 5.0)
    finally:
        proc.join(timeout=30)
    assert proc.exitcode == 0


# ---------------------------------------------------------------------- one-off overrides, the shipped policy
def test_load_front_end_overrides_spec_fields_for_one_load_without_registering():
    before = catalog.front_ends()
    one_off = load_front_end("uno", env="Navigate", backend="eager", calibration="loop").predict(*FRAMES)
    assert catalog.front_ends() == before and catalog.front_end("uno").calibration == "split"
    uno_gym.register_variant("uno-loop", base="uno", calibration="loop")
    named = load_front_end("uno-loop", env="Navigate", backend="eager").predict(*FRAMES)
    np.testing.assert_array_equal(one_off[0], named[0])
    plain = load_front_end("uno", env="Navigate", backend="eager").predict(*FRAMES)
    assert not np.array_equal(plain[0], one_off[0])
    with pytest.raises(ValueError, match=r"unknown keyword arguments \['calib'\]; spec fields: fusion, calibration"):
        load_front_end("uno", env="Navigate", calib="loop")
    uno_gym.register_front_end("mine", Good)
    with pytest.raises(ValueError, match=r"'mine' is not composed from weights.*register another with other kwargs"):
        load_front_end("mine", env="Navigate", fusion="soft_mult")


def test_the_shipped_policy_loads_in_one_call():
    policy = uno_gym.load_policy("uno_gym/Navigate-v0")
    assert type(policy).__name__ == "PPO"
    from uno_gym.agents.policy.load import load_policy

    assert type(load_policy("Navigate")).__name__ == "PPO"
    with pytest.raises(ValueError, match="no policy at"):
        uno_gym.load_policy("uno_gym/Nowhere-v0")
