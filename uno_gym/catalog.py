"""The catalogue: every cross-cutting fact of uno-gym stated once; every other list is a query on it.

Environments (id, family, entry point, step limit, shipped weights and policy), perception front-ends
(name, the sensor streams each reads, its kind, where it appears by default), the oracle, the training
conditions and the seed blocks. Plugins (``uno_gym.register_front_end``) add rows to the front-end table
at run time; the queries below see them like the built-ins.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

MODALITIES: tuple[str, ...] = ("rgb", "depth")
"""Sensor streams a front-end can read (the oracle reads neither: it reads ground truth)."""

# ---------------------------------------------------------------------- environments


@dataclass(frozen=True)
class EnvEntry:
    """One environment of the suite."""

    id: str
    """Gymnasium id, e.g. ``"uno_gym/Drive-v0"``."""
    family: str
    """Short name used by weights, policies and front-end factories, e.g. ``"Drive"``."""
    entry_point: str
    """``"module:Class"``, resolved lazily by Gymnasium."""
    max_episode_steps: int
    """``TimeLimit`` truncation."""
    policy_overrides: Mapping[str, Any] = field(default_factory=dict)
    """Per-environment overrides of the ``PolicyConfig`` defaults."""

    @property
    def folder(self) -> str:
        """Name of its folder under the shipped perception weights and the shipped policies."""
        return self.family.lower()

    @property
    def policy_file(self) -> Path:
        """The shipped policy of this environment."""
        return shipped_policies_root() / self.folder / "policy.zip"


def shipped_weights_root() -> Path:
    """Where the shipped perception weights live (``uno_gym/weights``, one folder per environment)."""
    return Path(str(resources.files("uno_gym") / "weights")).resolve()


def shipped_policies_root() -> Path:
    """Where the shipped policies live (``uno_gym/agents/weights``, one folder per environment)."""
    return Path(str(resources.files("uno_gym.agents") / "weights")).resolve()


ENVS: tuple[EnvEntry, ...] = (
    EnvEntry("uno_gym/Drive-v0", "Drive", "uno_gym.envs.drive:DriveEnv", 300,
             MappingProxyType({"timesteps": 60_000, "bc_steps": 30_000, "learning_rate": 1e-4, "ent_coef": 0.0})),
    EnvEntry("uno_gym/Navigate-v0", "Navigate", "uno_gym.envs.navigate:NavigateEnv", 300,
             MappingProxyType({"timesteps": 40_000, "bc_steps": 20_000, "learning_rate": 1e-4, "ent_coef": 0.0})),
)
ENV_IDS: tuple[str, ...] = tuple(e.id for e in ENVS)
FAMILIES: tuple[str, ...] = tuple(e.family for e in ENVS)


def env_entry(env: str) -> EnvEntry:
    """The entry of ``env``: a Gymnasium id or a family name (any case); ValueError naming the choices."""
    if isinstance(env, str):
        for e in ENVS:
            if env == e.id or env.lower() == e.family.lower():
                return e
    raise ValueError(f"unknown environment {env!r}; valid: {list(ENV_IDS)} or {list(FAMILIES)}")


def env_family(env: str) -> str:
    """The family (``"Drive"``, ``"Navigate"``) of an id or family name."""
    return env_entry(env).family


# ---------------------------------------------------------------------- front-ends
FRONT_END_KINDS: tuple[str, ...] = ("oracle", "single", "learned_fusion", "rule_fusion", "uno", "plugin")
"""oracle: ground truth; single: one modality's expert; learned_fusion: a network trained on both (FuseNet,
SSMA); rule_fusion: a fixed rule over the experts (SoftMult, Noisy-Or); uno: deviation-ratio calibrated
Noisy-Or; plugin: registered by a user."""


@dataclass(frozen=True)
class Recipe:
    """How a built-in learned front-end is composed from the trained parts of one weights directory."""

    single: str | None = None
    """A single network whose softmax is the output (rgb, depth, fusenet, ssma)."""
    fusion: str = "noisy_or"
    """Fusion rule over the two modality experts."""
    scaled: bool = False
    """Classic scalar temperature scaling of each expert (the (T) baselines)."""
    uncertainty: bool = False
    """Deviation-ratio calibration from TempNet + entropy (UNO)."""
    leak: bool = False
    """SSMA as the Noisy-Or leak expert (UNO++)."""
    calibration: str = "split"
    """Deviation-ratio statistics: ``"split"`` (the perception validation split: the paper's) or ``"loop"``
    (the frames the shipped policy sees, ``calibration_loop.json``: the ``-cl`` front-ends)."""
    link: bool = False
    """δ^k as each expert's Noisy-Or link probability, k chosen on validation degradations and stored in
    ``calibration_loop.json`` (the ``-cl`` front-ends; not in the paper)."""
    relative_link: bool = False
    """The link is ``(δ_i / max_j δ_j)^k`` (the most trusted expert keeps 1), k chosen by closed-loop validation
    episodes under validation degradations and sensor failures (``relative_link_power`` in
    ``calibration_loop.json``; the ``-gd`` front-ends; not in the paper). Needs ``calibration="loop"``."""
    consistency: bool = False
    """The relative link's power is ``k / c``, c the deviation ratio of the RGB and depth experts' disagreement
    (in-loop statistics: ``consistency`` in ``calibration_loop.json``): where the experts contradict each other
    far beyond the clean range, the choice of the more trusted one sharpens. k chosen as for ``-gd``
    (``consistency_link_power``); the ``-gdc`` front-end, not in the paper. Needs ``relative_link``."""


@dataclass(frozen=True)
class FrontEndEntry:
    """One perception front-end."""

    name: str
    """The name used by ``load_front_end``, the wrappers, ``--front-ends`` and every table."""
    kind: str
    """One of ``FRONT_END_KINDS``."""
    inputs: tuple[str, ...] = MODALITIES
    """The sensor streams it reads; the study derives which episodes are one measurement from it."""
    recipe: Recipe | None = None
    """Built-ins: how ``load_front_end`` composes it from the shipped parts."""
    factory: Callable[[str], Any] | str | None = None
    """Plugins: ``factory(env_family) -> object with predict(rgb, depth)``, or a ``"module:attr"`` string."""
    study_rank: int | None = None
    """Position in the default study (``uno-gym evaluate``); None: only with ``--front-ends all`` or by name."""
    summary: bool = True
    """Shown in the short perception tables (README) and the perception bar chart."""

    @property
    def builtin(self) -> bool:
        return self.kind != "plugin"


ORACLE = "oracle"
"""Ground truth as one-hot probabilities: the upper bound on what perception can give a policy."""
HEADLINE = "uno++"
"""The front-end the reports compare against every other one (the paper's full method)."""

_BUILTIN_FRONT_ENDS: tuple[FrontEndEntry, ...] = (
    FrontEndEntry(ORACLE, "oracle", inputs=(), study_rank=0, summary=False),
    FrontEndEntry("rgb", "single", ("rgb",), Recipe(single="rgb"), study_rank=7),
    FrontEndEntry("depth", "single", ("depth",), Recipe(single="depth"), study_rank=8),
    FrontEndEntry("softmult", "rule_fusion", recipe=Recipe(fusion="soft_mult"), study_rank=5),
    FrontEndEntry("softmult_t", "rule_fusion", recipe=Recipe(fusion="soft_mult", scaled=True), summary=False),
    FrontEndEntry("noisyor", "rule_fusion", recipe=Recipe(), study_rank=6),
    FrontEndEntry("noisyor_t", "rule_fusion", recipe=Recipe(scaled=True)),
    FrontEndEntry("fusenet", "learned_fusion", recipe=Recipe(single="fusenet"), study_rank=4),
    FrontEndEntry("ssma", "learned_fusion", recipe=Recipe(single="ssma"), study_rank=3),
    FrontEndEntry("uno", "uno", recipe=Recipe(uncertainty=True), study_rank=2),
    FrontEndEntry("uno++", "uno", recipe=Recipe(uncertainty=True, leak=True), study_rank=1),
    FrontEndEntry("uno-cl", "uno", recipe=Recipe(uncertainty=True, calibration="loop", link=True), study_rank=10),
    FrontEndEntry("uno++-cl", "uno", recipe=Recipe(uncertainty=True, leak=True, calibration="loop", link=True),
                  study_rank=9),
    FrontEndEntry("uno-gd", "uno", recipe=Recipe(uncertainty=True, calibration="loop", relative_link=True)),
    FrontEndEntry("uno++-gd", "uno", recipe=Recipe(uncertainty=True, leak=True, calibration="loop", relative_link=True)),
    FrontEndEntry("uno++-gdc", "uno", recipe=Recipe(uncertainty=True, leak=True, calibration="loop", relative_link=True,
                                                   consistency=True)),
)
"""The built-in front-ends in the perception tables' order (Table II)."""

_FRONT_ENDS: dict[str, FrontEndEntry] = {e.name: e for e in _BUILTIN_FRONT_ENDS}


def add_front_end(entry: FrontEndEntry) -> None:
    """Add a row to the front-end table (used by ``uno_gym.register_front_end``; validates nothing itself)."""
    _FRONT_ENDS[entry.name] = entry


def remove_front_end(name: str) -> None:
    """Drop a plugin row (tests); built-ins cannot be removed."""
    if name in _FRONT_ENDS and not _FRONT_ENDS[name].builtin:
        del _FRONT_ENDS[name]


def front_end(name: str) -> FrontEndEntry:
    """The entry of ``name``; ValueError naming the valid front-ends."""
    if not isinstance(name, str) or name not in _FRONT_ENDS:
        raise ValueError(f"unknown front-end {name!r}; valid: {', '.join(_FRONT_ENDS)}")
    return _FRONT_ENDS[name]


def front_ends(kind: str | tuple[str, ...] | None = None, *, oracle: bool = True) -> tuple[str, ...]:
    """Names of all front-ends (table order, plugins last), optionally of one or several kinds."""
    kinds = (kind,) if isinstance(kind, str) else kind
    return tuple(n for n, e in _FRONT_ENDS.items()
                 if (kinds is None or e.kind in kinds) and (oracle or e.kind != "oracle"))


def perceiving_front_ends() -> tuple[str, ...]:
    """Every front-end that reads sensors (all but the oracle): the rows of the perception tables."""
    return front_ends(oracle=False)


def summary_front_ends() -> tuple[str, ...]:
    """Rows of the short perception tables and bars."""
    return tuple(n for n in perceiving_front_ends() if _FRONT_ENDS[n].summary)


def learned_fusions() -> tuple[str, ...]:
    """The learned RGB-D fusions: UNO++ is reported against the best of them, never a chosen one."""
    return front_ends("learned_fusion")


def study_front_ends() -> tuple[str, ...]:
    """The default study's front-ends, in study order."""
    ranked = sorted((e.study_rank, n) for n, e in _FRONT_ENDS.items() if e.study_rank is not None)
    return tuple(n for _, n in ranked)


def all_study_front_ends() -> tuple[str, ...]:
    """``--front-ends all``: the default study first, then every other front-end (plugins included)."""
    first = study_front_ends()
    return (*first, *(n for n in _FRONT_ENDS if n not in first))


def loop_calibrated(name: str) -> bool:
    """Whether ``name`` is calibrated on the shipped policy's own rollouts (the ``-cl`` front-ends): it needs
    a policy before it can exist, so policy training and loop calibration leave it out."""
    recipe = front_end(name).recipe
    return recipe is not None and recipe.calibration == "loop"


def front_end_inputs(name: str) -> tuple[str, ...]:
    """The sensor streams ``name`` reads: () for the oracle."""
    return front_end(name).inputs


# ---------------------------------------------------------------------- training conditions and seeds
TRAIN_FOGS: tuple[float, ...] = (0.0, 50.0)
"""Perception and policies are trained on these in-simulation fog levels only (the paper's split)."""


@dataclass(frozen=True)
class SeedBlock:
    """A half-open range of episode seeds reserved for one use."""

    name: str
    start: int
    stop: int
    doc: str

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and self.start <= seed < self.stop

    @property
    def range(self) -> range:
        return range(self.start, self.stop)

    def parse(self, text: str) -> list[int]:
        """Seeds ``"A-B"`` (inclusive) or ``"A"`` from a command line, all inside this block (ValueError if not)."""
        lo, _, hi = str(text).partition("-")
        try:
            seeds = list(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise ValueError(f"seeds must be 'A-B' or 'A' (integers), got {text!r}") from None
        if not seeds or any(s not in self for s in seeds):
            raise ValueError(f"seeds {text!r} must lie in the {self.name} block {self.start}..{self.stop - 1}")
        return seeds


VALIDATION_DEGRADATIONS: tuple[str, ...] = (
    "contrast", "defocus_blur", "gaussian_noise", "shot_noise", "lens_dirt", "occlusion",
    "depth_holes", "depth_quantization",
)
"""Degradations that choose free parameters meant for robustness (ImageNet-C style: disjoint from every study
condition and schedule stage, so ``depth_dropout``, the failing depth sensor's stage, is not among them)."""

VALIDATION_SENSOR_FAILURES: tuple[str, ...] = ("signal_loss", "flatline", "depth_signal_loss", "depth_flatline")
"""Validation sensor failures: a sensor that returns noise or one stuck value. Disjoint from the study's dead
sensors (``blackout``: black frame; the failing depth sensor: ``depth_dropout``); with the degradations above
they choose the ``-gd`` front-ends' link by closed-loop episodes."""

SEED_BLOCKS: Mapping[str, SeedBlock] = MappingProxyType({b.name: b for b in (
    SeedBlock("policy_validation", 500, 1000, "DAgger / PPO policy selection (validation episodes)"),
    SeedBlock("development_study", 1000, 100_000, "robustness studies during development (`uno-gym evaluate` default)"),
    SeedBlock("confirmatory_study", 100_000, 1_000_000, "the confirmatory study, run once on frozen code"),
    SeedBlock("policy_training", 1_000_000, 2**31, "policy training episodes (DAgger, PPO)"),
    SeedBlock("perception_train", 3_000_000_000, 3_100_000_000, "scenes of the perception training split"),
    SeedBlock("perception_val", 3_100_000_000, 3_200_000_000,
              "scenes of the perception validation split (best epoch, temperatures, calibration)"),
    SeedBlock("perception_test", 3_200_000_000, 3_300_000_000, "scenes of the perception test split"),
)})
"""Episode seed blocks, disjoint: every reset of a study, a policy run or a perception split draws its seed
from its own block (``uno-gym collect`` seeds scene j of a split ``block.start + 100000 * seed + j``)."""


def seed_block(name: str) -> SeedBlock:
    """The block ``name``; ValueError naming the blocks."""
    if name not in SEED_BLOCKS:
        raise ValueError(f"unknown seed block {name!r}; valid: {list(SEED_BLOCKS)}")
    return SEED_BLOCKS[name]
