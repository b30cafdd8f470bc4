"""The catalogue: every cross-cutting fact of uno-gym stated once; every other list is a query on it.

Environments (id, family, entry point, step limit, shipped weights and policy), perception front-ends
(name, the sensor streams each reads, its kind, where it appears by default, and for the built-ins how they are
composed: network, calibration, fusion rule, leak, link), the calibrations and link types with the weights'
artefacts each reads, the oracle, the training conditions and the seed blocks. Plugins
(``uno_gym.register_front_end``, entry points loaded on the first query) and variants of the composed front-ends
(``uno_gym.register_variant``: ``derive_front_end``) add rows to the front-end table at run time; the queries below
see them like the built-ins.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

VERSION = "0.1.0"
"""The package version (``uno_gym.__version__``; recorded in every manifest)."""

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
SSMA); rule_fusion: a fixed rule over the experts (SoftMult, Noisy-Or, the switches delta-switch and
max-confidence); uno: deviation-ratio calibrated Noisy-Or; plugin: registered by a user."""


@dataclass(frozen=True)
class Artefact:
    """One thing of a weights directory a front-end reads: a file, or one key of a JSON file."""

    file: str
    """File name inside the weights directory."""
    key: str | None = None
    """Key inside that JSON file (None: the file itself)."""
    value: str = "statistics"
    """What it holds: ``"statistics"`` (``CalibrationStats``), ``"power"`` (a link power k), ``"temperatures"`` or
    ``"local"`` (the per-patch statistics of ``uno_gym.local_uncertainty``, at the chosen patch size)."""
    writer: str = "uno-gym perception train"
    """The command that writes it, named when it is missing."""

    def __str__(self) -> str:
        return f"{self.key} in {self.file}" if self.key else self.file


CALIBRATION_FILE = "calibration.json"
"""Deviation-ratio statistics of the perception validation split (``uno-gym perception train``)."""
LOOP_FILE = "calibration_loop.json"
"""Deviation-ratio statistics of the frames the shipped policy sees, and the links' k (``uno-gym calibrate loop``)."""
MANIFEST_FILE = "manifest.json"
"""The weights' manifest (classes, max_depth, classic temperatures, sha256 of every file)."""


@dataclass(frozen=True)
class Calibration:
    """How a fusion front-end scales each expert's logits before the fusion rule."""

    name: str
    deviation: bool
    """δ from the uncertainty metrics (TempNet + entropy, UNO); False: δ = 1."""
    reads: Artefact | None
    """What it reads (its statistics, or the classic temperatures); None: nothing."""
    doc: str
    local_metrics: tuple[str, ...] = ()
    """A local calibration (``reads.value == "local"``): the per-pixel metrics its δ maps min-combine."""
    local_link: Artefact | None = None
    """A local calibration whose per-pixel Noisy-Or weights each expert by the relative link ``(δ_e / max_j δ_j)^k``:
    where k is stored (chosen on validation frames with the patch size); None: no link."""


CALIBRATIONS: Mapping[str, Calibration] = MappingProxyType({c.name: c for c in (
    Calibration("none", False, None, "δ = 1: each expert's softmax as it is (SoftMult, Noisy-Or)"),
    Calibration("temperature", False, Artefact(MANIFEST_FILE, "temperatures", "temperatures"),
                "classic scalar temperature scaling of each expert (the (T) baselines)"),
    Calibration("split", True, Artefact(CALIBRATION_FILE),
                "deviation ratios against the perception validation split's statistics (the paper's)"),
    Calibration("loop", True, Artefact(LOOP_FILE, writer="uno-gym calibrate loop ENV --data DATA --out WEIGHTS"),
                "deviation ratios against the in-loop statistics, the frames the shipped policy sees (the -cl, -gd and "
                "-gdc front-ends, and the switches compared with them: delta-switch, max-confidence)"),
    Calibration("local", True, Artefact(LOOP_FILE, "local", "local",
                                        "uno-gym calibrate local ENV --data DATA --out WEIGHTS"),
                "a δ map per expert: deviation ratios per patch against in-loop statistics of each patch position "
                "(the region front-ends, uno_gym.region_front_ends)", ("temperature", "entropy")),
    Calibration("local-ic", True, Artefact(LOOP_FILE, "local", "local",
                                           "uno-gym calibrate local ENV --data DATA --out WEIGHTS"),
                "the local δ maps with each sensor image's own contrast as a third metric, so a stuck or dead "
                "sensor's region loses weight though its expert stays confident (the -ic region front-ends)",
                ("temperature", "entropy", "input_contrast")),
    Calibration("local-ic-link", True, Artefact(LOOP_FILE, "local", "local",
                                                "uno-gym calibrate local ENV --data DATA --out WEIGHTS"),
                "the -ic local δ maps, and a relative link per pixel whose k is chosen on validation frames: where one "
                "sensor is clearly the more trusted the other leaves the Noisy-Or product, where both are trusted "
                "alike they fuse (the -link region front-end)",
                ("temperature", "entropy", "input_contrast"),
                Artefact(LOOP_FILE, "local_link_power", "power", "uno-gym calibrate local ENV --data DATA --out WEIGHTS")),
)})
"""The calibrations a fusion front-end can use, by name."""


@dataclass(frozen=True)
class LinkType:
    """A Noisy-Or link (not in the paper): each expert's probabilities weighted by a link probability from its δ.

    The row says what the type reads and needs; its maths (the link probabilities from δ, k and the ratio of its
    statistic) is ``uno_gym.links.LINK_MATHS[name]``. A new link type is this row and that entry (two files), or
    ``uno_gym.links.register_link_type`` at run time."""

    name: str
    stem: str
    """Key stem in ``calibration_loop.json``: ``<stem>_power`` holds the chosen k, ``<stem>_selection`` its table."""
    chooser: str
    """The job that chooses k: ``"loop"`` (``uno-gym calibrate loop``: mIoU under the validation degradations, over
    every front-end of this type) or ``"link"`` (``uno-gym calibrate link``: closed-loop validation episodes of the
    one front-end with ``Link(choose=True)``)."""
    calibrations: tuple[str, ...] = ("loop",)
    """The calibrations it requires (k is chosen on, and stored beside, the in-loop statistics)."""
    statistics: Artefact | None = None
    """Further statistics it reads (``UNOFusion``'s ``link_statistics``: the in-distribution statistics of the
    per-frame value its maths names); None: none."""
    two_experts: bool = False
    """Whether it needs both modality experts (inputs rgb and depth); with one of them dropped at run time its
    statistic is not read."""
    candidates: str = ""
    """``"link"``-chosen types: the factory attribute prefix of their candidates (``agents/calibrate/link_candidates``)."""
    doc: str = ""

    def __post_init__(self) -> None:
        if self.chooser not in ("loop", "link"):
            raise ValueError(f"link type {self.name!r}: chooser must be 'loop' or 'link', got {self.chooser!r}")
        if self.chooser == "link" and not self.candidates:
            raise ValueError(f"link type {self.name!r}: a k chosen by `uno-gym calibrate link` needs a candidates prefix")
        unknown = [c for c in self.calibrations if c not in CALIBRATIONS]
        if unknown:
            raise ValueError(f"link type {self.name!r}: unknown calibrations {unknown}; valid: {', '.join(CALIBRATIONS)}")

    @property
    def power(self) -> Artefact:
        """Where the chosen k is stored."""
        if self.chooser == "link":
            chosen = [n for n, e in _FRONT_ENDS.items() if e.link is not None and e.link.type == self.name
                      and e.link.choose]
            writer = f"uno-gym calibrate link ENV --front-end {chosen[0] if chosen else 'NAME'}"
        else:
            writer = "uno-gym calibrate loop ENV --data DATA --out WEIGHTS"
        return Artefact(LOOP_FILE, f"{self.stem}_power", "power", writer)


_LINK_TYPES: dict[str, LinkType] = {t.name: t for t in (
    LinkType("absolute", "link", chooser="loop",
             doc="δ^k as each expert's link probability (the -cl front-ends)"),
    LinkType("relative", "relative_link", chooser="link", candidates="candidate_",
             doc="(δ_i / max_j δ_j)^k: the most trusted expert keeps link 1 (the -gd front-ends)"),
    LinkType("consistency", "consistency_link", chooser="link", two_experts=True,
             candidates="consistency_candidate_",
             statistics=Artefact(LOOP_FILE, "consistency", "statistics", "uno-gym calibrate consistency ENV"),
             doc="the relative link with power k / c, c the deviation ratio of the experts' disagreement (the -gdc "
                 "front-end): where the experts contradict each other far beyond the clean range, the choice sharpens"),
)}
_BUILTIN_LINK_TYPES: tuple[str, ...] = tuple(_LINK_TYPES)
LINK_TYPES: Mapping[str, LinkType] = MappingProxyType(_LINK_TYPES)
"""The Noisy-Or link types, each with the artefacts it reads and what it requires (their maths:
``uno_gym.links``); a read-only view that sees the types ``uno_gym.links.register_link_type`` adds."""


def link_type(name: str) -> LinkType:
    """The link type ``name``; ValueError naming the valid ones."""
    if name not in LINK_TYPES:
        raise ValueError(f"unknown link type {name!r}; valid: {', '.join(LINK_TYPES)}")
    return LINK_TYPES[name]


def add_link_type(kind: LinkType) -> None:
    """Add a row to the link types (``uno_gym.links.register_link_type`` adds its maths too); a built-in name or a
    stem another type uses is refused (ValueError)."""
    if not isinstance(kind, LinkType):
        raise ValueError(f"add_link_type takes a LinkType, got {type(kind).__name__}")
    if kind.name in _BUILTIN_LINK_TYPES:
        raise ValueError(f"link type {kind.name!r} is a built-in; choose another name")
    taken = [t.name for t in _LINK_TYPES.values() if t.name != kind.name and t.stem == kind.stem]
    if taken:
        raise ValueError(f"link type {kind.name!r}: stem {kind.stem!r} is {taken[0]!r}'s; choose another")
    _LINK_TYPES[kind.name] = kind


def remove_link_type(name: str) -> None:
    """Drop an added link type (tests); built-ins cannot be removed."""
    if name not in _BUILTIN_LINK_TYPES:
        _LINK_TYPES.pop(name, None)


@dataclass(frozen=True)
class Link:
    """A front-end's Noisy-Or link: its type and its power k."""

    type: str
    """One of ``LINK_TYPES``."""
    power: float | None = None
    """k; None: the chosen k stored in the weights (``<stem>_power`` in ``calibration_loop.json``)."""
    choose: bool = False
    """This front-end is the one ``uno-gym calibrate link`` chooses its type's k on (the others of the type read it)."""

    def __post_init__(self) -> None:
        kind = link_type(self.type)  # ValueError naming the valid types
        if self.power is not None and not (isinstance(self.power, (int, float)) and 0.0 <= float(self.power) < 100.0):
            raise ValueError(f"link power must be None (the stored k) or a number in [0, 100), got {self.power!r}")
        if self.choose and (self.power is not None or kind.chooser != "link"):
            chosen = ", ".join(n for n, t in LINK_TYPES.items() if t.chooser == "link")
            raise ValueError(f"Link(choose=True) needs a stored power (power=None) and a link type chosen by "
                             f"`uno-gym calibrate link` ({chosen}), got {self}")


NETWORKS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "rgb": ("rgb",), "depth": ("depth",), "fusenet": MODALITIES, "ssma": MODALITIES})
"""The single trained networks a front-end can be (its softmax is the output) -> the streams each reads."""


@dataclass(frozen=True)
class FrontEndEntry:
    """One perception front-end: everything loading, availability and the studies need to know about it.

    Built-ins are composed from one weights directory: a single network (``network``), or a fusion of the two
    modality experts with a ``calibration``, a ``fusion`` rule, optionally SSMA as the ``leak`` expert and a Noisy-Or
    ``link``. The rules are checked here (ValueError naming what is missing and the valid choices).
    """

    name: str
    """The name used by ``load_front_end``, the wrappers, ``--front-ends`` and every table."""
    kind: str
    """One of ``FRONT_END_KINDS``."""
    inputs: tuple[str, ...] = MODALITIES
    """The sensor streams it reads; the study derives which episodes are one measurement from it."""
    network: str | None = None
    """A single network whose softmax is the output (one of ``NETWORKS``); None: a fusion of the experts."""
    fusion: str = "noisy_or"
    """Fusion rule over the experts (a key of ``uno_gym.fusion.FUSION_RULES``)."""
    calibration: str = "none"
    """One of ``CALIBRATIONS``."""
    leak: bool = False
    """SSMA as the Noisy-Or leak expert (UNO++)."""
    link: Link | None = None
    """The Noisy-Or link (not in the paper); None: the paper's rule."""
    factory: Callable[..., Any] | str | None = None
    """Plugins: ``factory(env_family, **factory_kwargs) -> FrontEnd``, or a ``"module:attr"`` string naming one."""
    factory_kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    """Plugins: keyword arguments of the factory."""
    study_rank: int | None = None
    """Position in the default study (``uno-gym evaluate``); None: only with ``--front-ends all`` or by name."""
    summary: bool = True
    """Shown in the short perception tables (README) and the perception bar chart."""
    reads: tuple[str, ...] = ()
    """Side information from the environment's ``info`` the perception wrapper passes it (``SIDE_INPUTS``:
    ``"degraded"``, the condition's per-modality degradation masks); such a front-end is privileged."""
    privileged: bool = False
    """Told something a deployed robot does not know (ground truth, where its sensors are degraded): a reference,
    never ranked against the others (``ranked_front_ends``)."""

    def __post_init__(self) -> None:
        def bad(what: str) -> ValueError:
            return ValueError(f"front-end {self.name!r}: {what}")

        if self.kind not in FRONT_END_KINDS:
            raise bad(f"unknown kind {self.kind!r}; valid: {', '.join(FRONT_END_KINDS)}")
        if self.calibration not in CALIBRATIONS:
            raise bad(f"unknown calibration {self.calibration!r}; valid: {', '.join(CALIBRATIONS)}")
        if any(m not in MODALITIES for m in self.inputs) or len(set(self.inputs)) != len(self.inputs):
            raise bad(f"inputs must be distinct streams of {list(MODALITIES)}, got {list(self.inputs)}")
        if (self.kind == "plugin") != (self.factory is not None):
            raise bad("a plugin needs a factory, and only a plugin has one")
        if any(r not in SIDE_INPUTS for r in self.reads) or len(set(self.reads)) != len(self.reads):
            raise bad(f"reads must be distinct side inputs of {list(SIDE_INPUTS)}, got {list(self.reads)}")
        if self.reads and not self.privileged:
            raise bad(f"a front-end that reads {list(self.reads)} is told where the sensors are degraded: mark it "
                      "privileged=True")
        if self.privileged and self.study_rank not in (None, 0):
            raise bad("a privileged front-end is a reference, never ranked: leave study_rank None")
        if self.kind in ("oracle", "plugin"):
            if self.network or self.leak or self.link or self.calibration != "none":
                raise bad(f"a {self.kind} front-end is not composed from weights: network, leak, link and "
                          "calibration do not apply")
            return
        if self.kind in ("single", "learned_fusion") or self.network is not None:
            if self.network not in NETWORKS:
                raise bad(f"a {self.kind} front-end needs a network, one of {', '.join(NETWORKS)}; got {self.network!r}")
            if tuple(self.inputs) != NETWORKS[self.network]:
                raise bad(f"network {self.network!r} reads {list(NETWORKS[self.network])}, inputs say {list(self.inputs)}")
            if self.leak or self.link or self.calibration != "none":
                raise bad("a single network's softmax is its output: leak, link and calibration do not apply")
            return
        if tuple(self.inputs) != MODALITIES:
            raise bad(f"a fusion of the modality experts reads {list(MODALITIES)}, inputs say {list(self.inputs)}")
        if self.kind == "uno" and not CALIBRATIONS[self.calibration].deviation:
            raise bad(f"a uno front-end needs a deviation-ratio calibration "
                      f"({', '.join(n for n, c in CALIBRATIONS.items() if c.deviation)}), got {self.calibration!r}")
        if self.link is not None:
            kind = link_type(self.link.type)
            if self.calibration not in kind.calibrations:
                raise bad(f"a {kind.name!r} link requires calibration {' or '.join(map(repr, kind.calibrations))} "
                          f"({'; '.join(CALIBRATIONS[c].doc for c in kind.calibrations)}), got {self.calibration!r}; "
                          f"valid calibrations: {', '.join(CALIBRATIONS)}")
            if kind.two_experts and tuple(self.inputs) != MODALITIES:
                raise bad(f"a {kind.name!r} link requires both modality experts")

    @property
    def builtin(self) -> bool:
        return self.kind != "plugin"

    @property
    def link_type(self) -> LinkType | None:
        """The type of its link (None without one)."""
        return None if self.link is None else LINK_TYPES[self.link.type]

    def artefacts(self, link_power: float | None = None) -> tuple[Artefact, ...]:
        """What it reads from its weights directory beyond the networks: its calibration's, its link's stored k
        (unless ``link_power`` or the spec's own power gives k) and its link's statistics (not needed with k = 0)."""
        calibration = CALIBRATIONS[self.calibration]
        out = [] if self.network else [a for a in (calibration.reads, calibration.local_link) if a is not None]
        kind = self.link_type
        if kind is not None:
            k = link_power if link_power is not None else self.link.power
            if k is None:
                out.append(kind.power)
            if kind.statistics is not None and (k is None or k):
                out.append(kind.statistics)
        return tuple(out)


SIDE_INPUTS: tuple[str, ...] = ("degraded",)
"""What a privileged front-end may read beside the sensor streams: ``"degraded"``, ``info["degraded"]`` (per modality,
the bool (H, W) mask of the pixels the condition degrades)."""

ORACLE = "oracle"
"""Ground truth as one-hot probabilities: the upper bound on what perception can give a policy."""
HEADLINE = "uno++"
"""The front-end the reports compare against every other one (the paper's full method)."""

_BUILTIN_FRONT_ENDS: tuple[FrontEndEntry, ...] = (
    FrontEndEntry(ORACLE, "oracle", inputs=(), study_rank=0, summary=False, privileged=True),
    FrontEndEntry("rgb", "single", ("rgb",), network="rgb", study_rank=7),
    FrontEndEntry("depth", "single", ("depth",), network="depth", study_rank=8),
    FrontEndEntry("softmult", "rule_fusion", fusion="soft_mult", study_rank=5),
    FrontEndEntry("softmult_t", "rule_fusion", fusion="soft_mult", calibration="temperature", summary=False),
    FrontEndEntry("noisyor", "rule_fusion", study_rank=6),
    FrontEndEntry("noisyor_t", "rule_fusion", calibration="temperature"),
    # reference rules that tell fusion from switching (the v1 benchmark): not in the paper. A comparator reads the
    # calibration of the method it is compared with (the subject uno++-gdc: the in-loop statistics), so a comparison
    # measures fusion against switching, not one calibration against another: delta-switch picks, per frame, the
    # expert with the higher in-loop δ; max-confidence picks, per pixel, among softmax(logits · δ_min), δ in-loop
    FrontEndEntry("delta-switch", "rule_fusion", fusion="delta_switch", calibration="loop", summary=False),
    FrontEndEntry("max-confidence", "rule_fusion", fusion="max_confidence", calibration="loop", summary=False),
    FrontEndEntry("privileged-switch", "rule_fusion", fusion="noisy_or", reads=("degraded",), privileged=True,
                  summary=False),
    FrontEndEntry("fusenet", "learned_fusion", network="fusenet", study_rank=4),
    FrontEndEntry("ssma", "learned_fusion", network="ssma", study_rank=3),
    FrontEndEntry("uno", "uno", calibration="split", study_rank=2),
    FrontEndEntry("uno++", "uno", calibration="split", leak=True, study_rank=1),
    FrontEndEntry("uno-cl", "uno", calibration="loop", link=Link("absolute"), study_rank=10),
    FrontEndEntry("uno++-cl", "uno", calibration="loop", leak=True, link=Link("absolute"), study_rank=9),
    FrontEndEntry("uno-gd", "uno", calibration="loop", link=Link("relative")),
    FrontEndEntry("uno++-gd", "uno", calibration="loop", leak=True, link=Link("relative", choose=True)),
    FrontEndEntry("uno++-gdc", "uno", calibration="loop", leak=True, link=Link("consistency", choose=True)),
)
"""The built-in front-ends in the perception tables' order (Table II). A variant of them needs no edit here:
``uno_gym.register_variant(name, base=..., **spec)`` (``derive_front_end``) adds one at run time."""

_FRONT_ENDS: dict[str, FrontEndEntry] = {e.name: e for e in _BUILTIN_FRONT_ENDS}
_ENTRY_POINTS = {"loaded": False}
_HOOKS: dict[str, Callable[..., Any] | None] = {"load_entry_points": None, "check_fusion_rule": None}
"""What the catalogue calls but does not own (it imports no other project module): ``load_entry_points``, the loader
of installed packages' ``uno_gym.plugins`` entry points, and ``check_fusion_rule(name)``, which raises ValueError for
an unknown fusion rule. ``uno_gym.plugins`` installs both when it is imported (``import uno_gym`` imports it)."""


def install_hook(name: str, fn: Callable[..., Any]) -> None:
    """Fill the hook slot ``name`` (``_HOOKS``); ``uno_gym.plugins`` does, at its import."""
    if name not in _HOOKS:
        raise ValueError(f"unknown catalogue hook {name!r}; hooks: {', '.join(_HOOKS)}")
    _HOOKS[name] = fn


def _table() -> dict[str, FrontEndEntry]:
    """The front-end table, once installed packages' ``uno_gym.plugins`` entry points have been loaded (on the first
    query of the catalogue in a process, never at ``import uno_gym``)."""
    load_entry_points()
    return _FRONT_ENDS


def load_entry_points() -> None:
    """Load the installed ``uno_gym.plugins`` entry points, once per process (the hook ``uno_gym.plugins``
    installs); the catalogue's queries and the degradation registry call it on first use."""
    loader = _HOOKS["load_entry_points"]
    if not _ENTRY_POINTS["loaded"] and loader is not None:  # None only while uno_gym itself is being imported
        _ENTRY_POINTS["loaded"] = True  # first: the plugins' own registrations query the catalogue
        loader()


def add_front_end(entry: FrontEndEntry) -> None:
    """Add a row to the front-end table (the low-level form of ``uno_gym.register_front_end`` and
    ``uno_gym.register_variant``, which check names and record the row for study workers; use those). ValueError if
    it claims to be the front-end ``uno-gym calibrate link`` chooses its link type's k on while another one is."""
    if not isinstance(entry, FrontEndEntry):
        raise ValueError(f"add_front_end takes a FrontEndEntry, got {type(entry).__name__}")
    if entry.link is not None and entry.link.choose:
        other = [n for n, e in _FRONT_ENDS.items() if n != entry.name and e.link is not None and e.link.choose
                 and e.link.type == entry.link.type]
        if other:
            raise ValueError(f"front-end {entry.name!r}: `uno-gym calibrate link` already chooses the "
                             f"{entry.link.type!r} link's k on {other[0]!r}; leave choose=False (it reads the same k) "
                             "or give it a power")
    _FRONT_ENDS[entry.name] = entry


def remove_front_end(name: str) -> None:
    """Drop a plugin or variant row; built-ins cannot be removed (tests: ``uno_gym.registry_scope``)."""
    if name in _FRONT_ENDS and (not _FRONT_ENDS[name].builtin or name in _VARIANTS):
        del _FRONT_ENDS[name]
        _VARIANTS.pop(name, None)


# ---------------------------------------------------------------------- variants
VARIANT_FIELDS: tuple[str, ...] = ("fusion", "calibration", "leak", "link", "link_power")
"""The spec fields a variant of a composed front-end may change (``uno_gym.register_variant``, ``load_front_end``'s
overrides): its fusion rule, calibration, leak expert, link type (``None``: no link) and link power (``None``: the
stored k)."""
_VARIANTS: dict[str, Mapping[str, Any]] = {}
"""Variants registered at run time: name -> ``{"base": ..., field: value}`` (``uno_gym.register_variant``)."""


def derive_front_end(base: str | FrontEndEntry, name: str | None = None, **spec: Any) -> FrontEndEntry:
    """The entry of composed front-end ``base`` with the fields of ``spec`` (``VARIANT_FIELDS``) changed, named
    ``name`` (default: ``base``'s, a one-off load). ``link``: a link type name (``LINK_TYPES``) or None;
    ``link_power``: k of the link (None: the stored one). A new name is a variant: out of the default study and the
    short tables, and never the one ``uno-gym calibrate link`` chooses k on (it reads its base's). ValueError naming
    what is wrong and the valid choices; the entry's own rules are checked as for a built-in."""
    from dataclasses import replace

    entry = base if isinstance(base, FrontEndEntry) else front_end(base)
    if not entry.builtin or entry.kind == "oracle":
        raise ValueError(f"front-end {entry.name!r} is not composed from weights: it has no spec fields to change; "
                         f"composed ones: {', '.join(composed_front_ends())}"
                         + (" (a plugin: register another with other kwargs instead)" if not entry.builtin else ""))
    unknown = sorted(set(spec) - set(VARIANT_FIELDS))
    if unknown:
        raise ValueError(f"front-end {entry.name!r}: unknown spec fields {unknown}; valid: {', '.join(VARIANT_FIELDS)}")
    if entry.network is not None and spec:
        raise ValueError(f"front-end {entry.name!r} is the single network {entry.network!r} (its softmax is its "
                         f"output): {', '.join(sorted(spec))} do not apply; vary a fusion instead")
    if "leak" in spec and not isinstance(spec["leak"], bool):
        raise ValueError(f"front-end {entry.name!r}: leak must be True or False (SSMA as the leak expert), "
                         f"got {spec['leak']!r}")
    for key, table in (("fusion", None), ("calibration", CALIBRATIONS)):
        if key in spec and not isinstance(spec[key], str):
            raise ValueError(f"front-end {entry.name!r}: {key} must be a name"
                             + (f" ({', '.join(table)})" if table else "") + f", got {spec[key]!r}")
    link = entry.link
    if "link" in spec:
        given = spec["link"]
        if given is not None and not isinstance(given, (str, Link)):
            raise ValueError(f"front-end {entry.name!r}: link must be a link type ({', '.join(LINK_TYPES)}) or None, "
                             f"got {given!r}")
        link = given if given is None or isinstance(given, Link) else Link(given)
    if "link_power" in spec:
        if link is None:
            raise ValueError(f"front-end {entry.name!r} has no link: a link_power needs link=TYPE "
                             f"({', '.join(LINK_TYPES)})")
        link = Link(link.type, spec["link_power"])  # ValueError for a power out of range
    renamed = name is not None and name != entry.name
    if link is not None and link.choose and (renamed or "link_power" in spec):
        link = Link(link.type, link.power)  # reads the k chosen on its base
    changes = {k: spec[k] for k in ("fusion", "calibration", "leak") if k in spec}
    if renamed:
        changes.update(name=name, study_rank=None, summary=False)
    out = replace(entry, link=link, **changes)  # the entry's rules run again
    if "fusion" in spec and _HOOKS["check_fusion_rule"] is not None:
        _HOOKS["check_fusion_rule"](out.fusion)  # ValueError naming the known rules
    return out


def add_variant(name: str, base: str, **spec: Any) -> FrontEndEntry:
    """Add the variant ``name`` of composed front-end ``base`` (``derive_front_end``) to the table and return its
    entry; re-adding a variant replaces it. ``uno_gym.register_variant`` is the public form (it also records it
    for study workers)."""
    if name in _FRONT_ENDS and name not in _VARIANTS:
        kind = "a plugin" if not _FRONT_ENDS[name].builtin else "a built-in front-end"
        raise ValueError(f"variant {name!r} clashes with {kind}; choose another name")
    entry = derive_front_end(base, name, **spec)
    add_front_end(entry)
    _VARIANTS[name] = MappingProxyType({"base": front_end(base).name, **spec})
    return entry


def is_variant(name: str) -> bool:
    """Whether ``name`` is a variant registered at run time (``uno_gym.register_variant``)."""
    return name in _VARIANTS


def variants() -> dict[str, Mapping[str, Any]]:
    """The variants registered in this process: name -> ``{"base": ..., field: value}``."""
    _table()
    return dict(_VARIANTS)


def front_end(name: str) -> FrontEndEntry:
    """The entry of ``name``; ValueError naming the valid front-ends."""
    table = _table()
    if not isinstance(name, str) or name not in table:
        raise ValueError(f"unknown front-end {name!r}; valid: {', '.join(table)}")
    return table[name]


def front_ends(kind: str | tuple[str, ...] | None = None, *, oracle: bool = True) -> tuple[str, ...]:
    """Names of all front-ends (table order, plugins last), optionally of one or several kinds."""
    kinds = (kind,) if isinstance(kind, str) else kind
    return tuple(n for n, e in _table().items()
                 if (kinds is None or e.kind in kinds) and (oracle or e.kind != "oracle"))


def perceiving_front_ends() -> tuple[str, ...]:
    """Every front-end that reads sensors (all but the oracle): the rows of the perception tables."""
    return front_ends(oracle=False)


def composed_front_ends() -> tuple[str, ...]:
    """The front-ends composed from a weights directory (built-ins and variants; not the oracle, not plugins, not
    those that read side information: they need the environment's ``info``)."""
    return tuple(n for n in perceiving_front_ends() if _FRONT_ENDS[n].builtin and not _FRONT_ENDS[n].reads)


def privileged_front_ends() -> tuple[str, ...]:
    """The references told what a robot does not know (the oracle, the privileged switch): never ranked."""
    return tuple(n for n, e in _table().items() if e.privileged)


def ranked_front_ends() -> tuple[str, ...]:
    """The front-ends a leaderboard ranks: every perceiving front-end that is not privileged."""
    return tuple(n for n in perceiving_front_ends() if not _FRONT_ENDS[n].privileged)


def front_end_reads(name: str) -> tuple[str, ...]:
    """The side inputs ``name`` reads from the environment's ``info`` (``SIDE_INPUTS``)."""
    return front_end(name).reads


def summary_front_ends() -> tuple[str, ...]:
    """Rows of the short perception tables and bars."""
    return tuple(n for n in perceiving_front_ends() if _FRONT_ENDS[n].summary)


def learned_fusions() -> tuple[str, ...]:
    """The learned RGB-D fusions: UNO++ is reported against the best of them, never a chosen one."""
    return front_ends("learned_fusion")


def best_learned_candidates() -> tuple[str, ...]:
    """The learned fusions in the order that breaks a tie for "best learned fusion" (ties go to the first): study
    order, so SSMA (the paper's strongest model in distribution) before FuseNet, then plugins. The study report and
    the protocols both use it."""
    builtin = sorted((e.study_rank, n) for n, e in _table().items()
                     if e.kind == "learned_fusion" and e.study_rank is not None)
    first = tuple(n for _, n in builtin)
    return (*first, *(n for n in learned_fusions() if n not in first))


def study_front_ends() -> tuple[str, ...]:
    """The default study's front-ends, in study order."""
    ranked = sorted((e.study_rank, n) for n, e in _table().items() if e.study_rank is not None)
    return tuple(n for _, n in ranked)


def all_study_front_ends() -> tuple[str, ...]:
    """``--front-ends all``: the default study first, then every other front-end (plugins included)."""
    first = study_front_ends()
    return (*first, *(n for n in _table() if n not in first))


def loop_calibrated(name: str) -> bool:
    """Whether ``name`` reads the in-loop calibration (the ``-cl``, ``-gd``, ``-gdc`` front-ends, and the switches
    compared with them, ``delta-switch`` and ``max-confidence``): it needs a policy before it can exist, so policy
    training and loop calibration leave it out."""
    return any(a.file == LOOP_FILE for a in front_end(name).artefacts())


def linked_front_ends(link: str) -> tuple[str, ...]:
    """The front-ends with a link of type ``link`` whose k is the stored one (``uno-gym calibrate loop`` chooses the
    ``"absolute"`` k on all of them together)."""
    link_type(link)
    return tuple(n for n, e in _table().items() if e.link is not None and e.link.type == link and e.link.power is None)


def chosen_links() -> dict[str, LinkType]:
    """Front-end -> link type, for the front-ends ``uno-gym calibrate link`` chooses a k on (``Link(choose=True)``)."""
    return {n: LINK_TYPES[e.link.type] for n, e in _table().items() if e.link is not None and e.link.choose}


def front_end_inputs(name: str) -> tuple[str, ...]:
    """The sensor streams ``name`` reads: () for the oracle."""
    return front_end(name).inputs


# ---------------------------------------------------------------------- training conditions and seeds
TRAIN_FOGS: tuple[float, ...] = (0.0, 50.0)
"""Perception and policies are trained on these in-simulation fog levels only (the paper's split)."""


def parse_seeds(text: str) -> range:
    """The one parser of episode seeds: ``A-B`` (inclusive) or ``A`` as a range (ValueError if malformed;
    ``uno_gym.options.seed_range`` is its command-line form)."""
    lo, _, hi = str(text).strip().partition("-")
    try:
        seeds = range(int(lo), int(hi or lo) + 1)
    except ValueError:
        raise ValueError(f"seeds must be 'A-B' or 'A' (integers), got {text!r}") from None
    if not seeds or seeds.start < 0:
        raise ValueError(f"seeds {text!r} must be A-B with 0 <= A <= B")
    return seeds


def seeds_text(seeds: range) -> str:
    """``range`` -> ``"A-B"`` (the inverse of ``parse_seeds``), for defaults and help."""
    return f"{seeds.start}-{seeds.stop - 1}" if len(seeds) else "none"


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

    def parse(self, text: str | range) -> list[int]:
        """Seeds ``"A-B"`` (inclusive) or ``"A"`` from a command line (``parse_seeds``), or a range of them, all
        inside this block (ValueError if not)."""
        seeds = list(text if isinstance(text, range) else parse_seeds(text))
        if not seeds or any(s not in self for s in seeds):
            shown = seeds_text(text) if isinstance(text, range) else text
            raise ValueError(f"seeds {shown!r} must lie in the {self.name} block {self.start}..{self.stop - 1}")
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

COMPOSITE_CONDITIONS: Mapping[str, str] = MappingProxyType({
    # joint: both sensors partly degraded at once; each part's strength (severity, and the share of the frame a random
    # patch covers) chosen on the perception validation split so that its single expert keeps 35-75 % of its clean
    # mIoU in both environments (benchmarks/choose_joint_severities.py, docs/results/v1_grid/severities.md)
    "joint_snow_shot": "snow:1@patch75+depth_shot_noise:3@patch25",
    "joint_frost_impulse": "frost:2@patch50+depth_impulse_noise:3@patch25",
    "joint_impulse_dropout": "impulse_noise:2+depth_dropout:3@patch25",
    "joint_snow_gaussian": "snow:1@patch75+depth_gaussian_noise:3@patch25",
    # complementary: each sensor dead in its own part of the frame, the split drawn per episode
    "comp_blackout_lr": "blackout:5@left_moving+depth_blackout:5@right_moving",
    "comp_blackout_tb": "depth_blackout:5@top_moving+blackout:5@bottom_moving",
    # their validation counterparts, from validation degradations only
    "val_joint_contrast_holes": "contrast:3+depth_holes:4",
    "val_joint_gaussian_holes": "gaussian_noise:3@patch50+depth_holes:4",
    "val_joint_shot_quantization": "shot_noise:3@patch50+depth_quantization:2@patch50",
    "val_joint_occlusion_quantization": "occlusion:4+depth_quantization:2@patch50",
    "val_comp_signal_loss_lr": "signal_loss:5@left_moving+depth_signal_loss:5@right_moving",
    "val_comp_flatline_tb": "depth_flatline:5@top_moving+flatline:5@bottom_moving",
})
"""Named composite conditions -> their parts (``uno_gym.conditions.composite``: ``<part>[:<severity>][@<region>]``
joined by ``+``; regions ``uno_gym.conditions.REGIONS``)."""

PROTOCOL_GRIDS: Mapping[str, Mapping[str, tuple[str, ...]]] = MappingProxyType({
    "v1": MappingProxyType({
        "clean": ("fog_0", "fog_50"),
        "rgb": ("fog_100", "motion_blur", "frost", "snow", "brightness", "blackout", "impulse_noise",
                "fog_rolling_in", "rgb_camera_failing"),
        "depth": ("depth_gaussian_noise", "depth_shot_noise", "depth_impulse_noise", "depth_sensor_failing"),
        "joint": ("joint_snow_shot", "joint_frost_impulse", "joint_impulse_dropout", "joint_snow_gaussian"),
        "complementary": ("comp_blackout_lr", "comp_blackout_tb"),
    }),
})
"""Study grids by version: family -> condition (or schedule) names. ``clean``: in distribution; ``rgb`` / ``depth``:
one sensor fails; ``joint``: both sensors partly degraded; ``complementary``: each sensor dead in a different region
that moves between episodes, so any whole-frame choice of one sensor loses part of the scene."""

VALIDATION_GRIDS: Mapping[str, Mapping[str, tuple[str, ...]]] = MappingProxyType({
    "v1": MappingProxyType({
        "rgb": tuple(n for n in (*VALIDATION_DEGRADATIONS, *VALIDATION_SENSOR_FAILURES) if not n.startswith("depth_")),
        "depth": tuple(n for n in (*VALIDATION_DEGRADATIONS, *VALIDATION_SENSOR_FAILURES) if n.startswith("depth_")),
        "joint": ("val_joint_contrast_holes", "val_joint_gaussian_holes", "val_joint_shot_quantization",
                  "val_joint_occlusion_quantization"),
        "complementary": ("val_comp_signal_loss_lr", "val_comp_flatline_tb"),
    }),
})
"""The validation counterpart of each study grid (same families, validation degradations only): free parameters
meant for robustness are chosen here, never on the study grid."""


def protocol_grid(version: str = "v1", validation: bool = False) -> tuple[str, ...]:
    """Every condition name of a grid version (study or validation), family by family."""
    grids = VALIDATION_GRIDS if validation else PROTOCOL_GRIDS
    if version not in grids:
        raise ValueError(f"unknown grid version {version!r}; valid: {list(grids)}")
    return tuple(n for names in grids[version].values() for n in names)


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
from its own block (``uno-gym perception collect`` seeds scene j of a split ``block.start + 100000 * seed + j``)."""


def seed_block(name: str) -> SeedBlock:
    """The block ``name``; ValueError naming the blocks."""
    if name not in SEED_BLOCKS:
        raise ValueError(f"unknown seed block {name!r}; valid: {list(SEED_BLOCKS)}")
    return SEED_BLOCKS[name]

# ---------------------------------------------------------------------- moved modules
MOVED_MODULES: Mapping[str, str] = MappingProxyType({
    "uno_gym.agents.study.plan": "uno_gym.agents.engine.plan",
    "uno_gym.agents.study.worker": "uno_gym.agents.engine.worker",
    "uno_gym.agents.study.backends": "uno_gym.agents.engine.backends",
    "uno_gym.agents.study.ray_backend": "uno_gym.agents.engine.ray_backend",
    "uno_gym.agents.study.store": "uno_gym.agents.engine.store",
    "uno_gym.agents.study.run": "uno_gym.agents.engine.run",
    "uno_gym.agents.study.merge": "uno_gym.agents.engine.merge",
    "uno_gym.agents.study.video": "uno_gym.agents.engine.video",
    "uno_gym.agents.study.stats": "uno_gym.agents.report.stats",
    "uno_gym.agents.study.report": "uno_gym.agents.report.report",
    "uno_gym.agents.study.report_build": "uno_gym.agents.report.report_build",
    "uno_gym.agents.study.report_markdown": "uno_gym.agents.report.report_markdown",
    "uno_gym.agents.study.report_figures": "uno_gym.agents.report.report_figures",
    "uno_gym.agents.study.headline": "uno_gym.agents.report.headline",
    "uno_gym.agents.study.protocol": "uno_gym.agents.benchmark.protocol",
    "uno_gym.agents.study.endpoints": "uno_gym.agents.benchmark.endpoints",
    "uno_gym.agents.study.noninferiority": "uno_gym.agents.benchmark.noninferiority",
    "uno_gym.agents.study.leaderboard": "uno_gym.agents.benchmark.leaderboard",
    "uno_gym.agents.study.benchmark": "uno_gym.agents.benchmark.benchmark",
    "uno_gym.agents.study.calibrate_loop": "uno_gym.agents.calibrate.loop",
    "uno_gym.agents.study.calibrate_consistency": "uno_gym.agents.calibrate.consistency",
    "uno_gym.agents.study.choose_link": "uno_gym.agents.calibrate.choose_link",
    "uno_gym.agents.study.link_candidates": "uno_gym.agents.calibrate.link_candidates",
    "uno_gym.agents.study.diagnose": "uno_gym.agents.inspect.diagnose",
    "uno_gym.agents.study.delta_profile": "uno_gym.agents.inspect.delta_profile",
})
"""Module paths that results recorded before the study code moved into rooms (``agents/engine``, ``report``,
``benchmark``, ``calibrate``, ``inspect``) -> their home now, so a recorded plugin reference (a results file's
``"plugins"``) still loads (``uno_gym.plugins.load_plugins``)."""
