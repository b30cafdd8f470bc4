"""A benchmark protocol as data: the grid by family, the front-ends, the seed block, the endpoints, the multiplicity
rule, declared before its run and read by the report, the leaderboard and ``uno-gym benchmark``.

A protocol file is Markdown for people with one fenced ```` ```json ```` block that is the protocol itself; the
prose is rendered from that block (``render_markdown``), so the two never disagree. ``load_protocol`` parses and
checks it (``ValueError`` naming what is wrong or missing); ``check_runnable`` adds what a run needs (a frozen
commit, no placeholder conditions, every condition and front-end known, the seeds inside the confirmatory block).

The endpoints are listed one by one in the file, each with its test, so the report evaluates exactly those and
nothing is picked by hand:

* ``superiority``: pooled success of ``a`` above ``b`` over a scope, one-sided paired seed sign-flip permutation test
  of the per-seed mean differences (for one condition this is the exact one-sided McNemar / sign test).
* ``non_inferiority``: ``success(a) >= margin * success(b)`` under one condition (scope ``condition:NAME``), the
  exact unconditional paired score test of ``noninferiority`` (valid at the ceiling); the ratio's one-sided 95 %
  lower bound from inverting the same test is reported beside it.

``b = "best_learned"`` is resolved by the declared rule (``best_learned``: the candidate with the higher pooled OOD
success in this run; a tie goes to the first listed). Scopes: ``"ood"`` (every condition of the OOD families),
``"family:NAME"`` or ``"condition:NAME"``. The multiplicity rule is Holm at ``alpha`` over the endpoints of its
``scope`` (``MULTIPLICITY_SCOPES``), decided in the data before the run.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uno_gym import catalog
from uno_gym.agents.benchmark import subject_rule
from uno_gym.project_files import docs_path

FORMAT = "uno-gym protocol"
"""The ``format`` field every protocol file carries."""
PLACEHOLDER = "PLACEHOLDER"
"""Prefix of a condition name that is not decided yet: the loader accepts it, ``check_runnable`` refuses it."""
TBD = "TBD"
"""The frozen commit before the freeze."""
BEST_LEARNED = "best_learned"
BEST_SWITCH = "best_switch"
"""Endpoint opponents resolved in the run by a declared rule: the best learned fusion, and (optional) the best
switch among declared ones."""
RESOLVED = (BEST_LEARNED, BEST_SWITCH)
ENDPOINT_TYPES = ("superiority", "non_inferiority")
STATUSES = ("draft", "frozen", "test")
"""``draft``: not run yet; ``frozen``: its code is frozen and it may run once; ``test``: a tiny protocol for tests and
smoke runs, exempt from the confirmatory rules (seed block, episodes)."""
MULTIPLICITY_SCOPES = {
    "env": "each environment's declared endpoints are one family (the environments are separate studies)",
}
"""What one Holm family holds, by the name the protocol's ``multiplicity.scope`` gives it."""
MIN_EPISODES = 30
MIN_SEED = 100_000
FENCE = re.compile(r"```json[ \t]*\n(.*?)\n```", re.S)
PROTOCOLS_DIR = docs_path("docs/protocols")
"""The protocol files: the checkout's ``docs/protocols``, or the installed copy's (``uno_gym.project_files``)."""
CURRENT = PROTOCOLS_DIR / "v1.md"
"""The protocol ``uno-gym benchmark`` runs unless told another."""


@dataclass(frozen=True)
class Family:
    """A family of conditions."""

    name: str
    conditions: tuple[str, ...]
    ood: bool
    """Whether its conditions are out of distribution (they then enter the pooled OOD scope)."""
    doc: str = ""


@dataclass(frozen=True)
class Endpoint:
    """One declared endpoint."""

    id: str
    type: str
    a: str
    b: str
    scope: str
    primary: bool
    margin: float | None = None
    doc: str = ""


@dataclass(frozen=True)
class Protocol:
    """A parsed protocol (``load_protocol``); ``data`` is the JSON block it came from."""

    version: str
    status: str
    frozen_commit: str
    envs: tuple[str, ...]
    reference_runs: dict[str, str]
    seed_block: str
    seed_start: int
    episodes: int
    env_kwargs: dict[str, Any]
    subject: str
    front_ends: tuple[str, ...]
    privileged: tuple[str, ...]
    best_learned_candidates: tuple[str, ...]
    best_learned_rule: str
    families: tuple[Family, ...]
    endpoints: tuple[Endpoint, ...]
    alpha: float
    multiplicity: str
    multiplicity_scope: str
    n_boot: int
    n_perm: int
    bootstrap_seed: int
    data: dict = field(repr=False, compare=False, default_factory=dict)
    best_switch_candidates: tuple[str, ...] = ()
    """Optional: the switches ``best_switch`` is resolved among (by ``best_learned``'s rule)."""
    best_switch_rule: str = ""
    plugins: tuple[str, ...] = ()
    """Plugin modules the protocol's front-ends need (``uno_gym.plugins.load_plugins``), loaded before any check."""

    def candidates(self, opponent: str) -> tuple[str, ...]:
        """The candidates a resolved opponent (``BEST_LEARNED`` or ``BEST_SWITCH``) is chosen among."""
        if opponent == BEST_LEARNED:
            return self.best_learned_candidates
        if opponent == BEST_SWITCH:
            return self.best_switch_candidates
        raise ValueError(f"{opponent!r} is not a resolved opponent; valid: {list(RESOLVED)}")

    @property
    def seeds(self) -> range:
        return range(self.seed_start, self.seed_start + self.episodes)

    @property
    def conditions(self) -> tuple[str, ...]:
        """Every condition, in family order, each once."""
        return tuple(dict.fromkeys(c for f in self.families for c in f.conditions))

    @property
    def ranked(self) -> tuple[str, ...]:
        """The front-ends a leaderboard ranks (the privileged ones are references, never ranked)."""
        return tuple(f for f in self.front_ends if f not in self.privileged)

    def family(self, name: str) -> Family:
        for f in self.families:
            if f.name == name:
                return f
        raise ValueError(f"protocol {self.version}: no family {name!r}; valid: {[f.name for f in self.families]}")

    def scope_conditions(self, scope: str) -> tuple[str, ...]:
        """The conditions of a scope: ``"ood"``, ``"family:NAME"`` or ``"condition:NAME"``."""
        if scope == "ood":
            return tuple(dict.fromkeys(c for f in self.families if f.ood for c in f.conditions))
        kind, _, name = scope.partition(":")
        if kind == "family":
            return self.family(name).conditions
        if kind == "condition" and name in self.conditions:
            return (name,)
        raise ValueError(f"protocol {self.version}: unknown scope {scope!r}; valid: 'ood', 'family:<one of "
                         f"{[f.name for f in self.families]}>', 'condition:<one of its conditions>'")

    def reference_run(self, env_id: str, root: str | Path | None = None) -> Path:
        """The directory of this protocol's run on ``env_id`` (its results.json and episodes.jsonl): under ``root``
        if given, else a ``docs/...`` path resolved by ``project_files.docs_path`` (checkout or installed copy) and
        any other path relative to the working directory."""
        if env_id not in self.reference_runs:
            raise ValueError(f"protocol {self.version} has no run for {env_id!r}; it names {list(self.reference_runs)}")
        rel = self.reference_runs[env_id]
        return Path(root) / rel if root is not None else docs_path(rel)


# ---------------------------------------------------------------------- parsing and checks
def _need(d: dict, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in d:
        raise ValueError(f"protocol: {where} is missing {key!r}")
    v = d[key]
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        name = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ValueError(f"protocol: {where}.{key} must be {name}, got {v!r}")
    return v


def _names(v: Any, where: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"protocol: {where} must be a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ValueError(f"protocol: {where} names {sorted({x for x in v if v.count(x) > 1})} more than once")
    return tuple(v)


def parse_protocol(data: dict) -> Protocol:
    """A ``Protocol`` from the JSON block's dict; ValueError naming the first thing wrong or missing."""
    if not isinstance(data, dict):
        raise ValueError(f"protocol: the JSON block must be an object, got {type(data).__name__}")
    if data.get("format") != FORMAT:
        raise ValueError(f"protocol: 'format' must be {FORMAT!r}, got {data.get('format')!r}")
    version = _need(data, "version", str, "the protocol")
    status = _need(data, "status", str, "the protocol")
    if status not in STATUSES:
        raise ValueError(f"protocol: status must be one of {list(STATUSES)}, got {status!r}")
    commit = _need(data, "frozen_commit", str, "the protocol")
    if commit != TBD and not re.fullmatch(r"[0-9a-f]{7,40}", commit):
        raise ValueError(f"protocol: frozen_commit must be {TBD!r} or a git commit hash, got {commit!r}")
    if status == "frozen" and commit == TBD:
        raise ValueError("protocol: a frozen protocol names its frozen_commit")
    envs = _names(_need(data, "envs", list, "the protocol"), "envs")
    for e in envs:
        catalog.env_entry(e)
    refs = _need(data, "reference_runs", dict, "the protocol")
    missing = [e for e in envs if not isinstance(refs.get(e), str)]
    if missing:
        raise ValueError(f"protocol: reference_runs names no directory for {missing}")
    seeds = _need(data, "seeds", dict, "the protocol")
    block = catalog.seed_block(_need(seeds, "block", str, "seeds"))
    start = _need(seeds, "start", int, "seeds")
    episodes = _need(data, "episodes_per_pair", int, "the protocol")
    if episodes < 1:
        raise ValueError(f"protocol: episodes_per_pair must be positive, got {episodes}")
    if start not in block or start + episodes - 1 not in block:
        raise ValueError(f"protocol: seeds {start}-{start + episodes - 1} must lie in the {block.name} block "
                         f"{block.start}..{block.stop - 1}")
    env_kwargs = data.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"protocol: env_kwargs must be an object, got {env_kwargs!r}")
    fes = _need(data, "front_ends", dict, "the protocol")
    subject = _need(fes, "subject", str, "front_ends")
    listed = _names(_need(fes, "all", list, "front_ends"), "front_ends.all")
    privileged = tuple(_need(fes, "privileged", list, "front_ends"))
    if subject not in listed or not set(privileged) <= set(listed) or subject in privileged:
        raise ValueError(f"protocol: front_ends.subject ({subject!r}) and every privileged one ({list(privileged)}) "
                         f"must be in front_ends.all, and the subject is not privileged")
    bl = _need(data, "best_learned", dict, "the protocol")
    cands = _names(_need(bl, "candidates", list, "best_learned"), "best_learned.candidates")
    if not set(cands) <= set(listed):
        raise ValueError(f"protocol: best_learned.candidates {list(cands)} must all be in front_ends.all")
    rule = _need(bl, "rule", str, "best_learned")
    switch_cands, switch_rule = (), ""
    if "best_switch" in data:
        bs = _need(data, "best_switch", dict, "the protocol")
        switch_cands = _names(_need(bs, "candidates", list, "best_switch"), "best_switch.candidates")
        if not switch_cands or not set(switch_cands) <= set(listed) or subject in switch_cands:
            raise ValueError(f"protocol: best_switch.candidates {list(switch_cands)} must be non-empty, all in "
                             "front_ends.all, and not the subject")
        switch_rule = _need(bs, "rule", str, "best_switch")
    plugins = data.get("plugins", [])
    if not isinstance(plugins, list) or not all(isinstance(m, str) and m.strip() for m in plugins):
        raise ValueError(f"protocol: plugins must be a list of module names, got {plugins!r}")
    fams = []
    for name, f in _need(data, "families", dict, "the protocol").items():
        if not isinstance(f, dict):
            raise ValueError(f"protocol: family {name!r} must be an object")
        fams.append(Family(name, _names(_need(f, "conditions", list, f"families.{name}"), f"families.{name}.conditions"),
                           _need(f, "ood", bool, f"families.{name}"), str(f.get("doc", ""))))
    if not fams:
        raise ValueError("protocol: families is empty")
    mult = _need(data, "multiplicity", dict, "the protocol")
    method = _need(mult, "method", str, "multiplicity")
    if method != "holm":
        raise ValueError(f"protocol: multiplicity.method must be 'holm', got {method!r}")
    alpha = float(_need(mult, "alpha", (int, float), "multiplicity"))
    if not 0 < alpha < 1:
        raise ValueError(f"protocol: multiplicity.alpha must be in (0, 1), got {alpha}")
    mult_scope = _need(mult, "scope", str, "multiplicity")
    if mult_scope not in MULTIPLICITY_SCOPES:
        raise ValueError(f"protocol: multiplicity.scope must be one of {list(MULTIPLICITY_SCOPES)}, got {mult_scope!r}")
    an = data.get("analysis", {})
    n_boot, n_perm, boot_seed = (int(an.get(k, d)) for k, d in (("n_boot", 10_000), ("n_perm", 100_000), ("seed", 0)))
    proto = Protocol(version, status, commit, envs, dict(refs), block.name, start, episodes, dict(env_kwargs), subject,
                     listed, privileged, cands, rule, tuple(fams), (), alpha, method, mult_scope, n_boot, n_perm, boot_seed,
                     data, switch_cands, switch_rule, tuple(plugins))
    eps = []
    ends = _need(data, "endpoints", dict, "the protocol")
    for group in ("primary", "secondary"):
        for i, e in enumerate(_need(ends, group, list, "endpoints")):
            where = f"endpoints.{group}[{i}]"
            if not isinstance(e, dict):
                raise ValueError(f"protocol: {where} must be an object")
            kind = _need(e, "type", str, where)
            if kind not in ENDPOINT_TYPES:
                raise ValueError(f"protocol: {where}.type must be one of {list(ENDPOINT_TYPES)}, got {kind!r}")
            a, b, scope = (_need(e, k, str, where) for k in ("a", "b", "scope"))
            for who in (a, b):
                if who not in RESOLVED and who not in listed:
                    raise ValueError(f"protocol: {where} compares {who!r}, which is not in front_ends.all")
            if b == BEST_SWITCH and not switch_cands:
                raise ValueError(f"protocol: {where} compares with {BEST_SWITCH!r}, but the protocol declares no "
                                 "best_switch candidates")
            try:
                proto.scope_conditions(scope)
            except ValueError as err:
                raise ValueError(f"protocol: {where}: {err}") from None
            margin = e.get("margin")
            if (kind == "non_inferiority") != (margin is not None) or margin is not None and not (
                    isinstance(margin, (int, float)) and 0 < margin <= 1):
                raise ValueError(f"protocol: {where}: a non_inferiority endpoint has a margin in (0, 1], a "
                                 f"superiority one none; got {margin!r}")
            if kind == "non_inferiority" and not scope.startswith("condition:"):
                raise ValueError(f"protocol: {where}: a non_inferiority endpoint is tested under one condition "
                                 f"(scope 'condition:NAME': one paired outcome per seed), got {scope!r}")
            eps.append(Endpoint(_need(e, "id", str, where), kind, a, b, scope, group == "primary",
                                None if margin is None else float(margin), str(e.get("doc", ""))))
    if not any(e.primary for e in eps):
        raise ValueError("protocol: endpoints.primary is empty")
    ids = [e.id for e in eps]
    if len(set(ids)) != len(ids):
        raise ValueError(f"protocol: endpoint ids {sorted({i for i in ids if ids.count(i) > 1})} are used twice")
    return Protocol(**{**proto.__dict__, "endpoints": tuple(eps)})


def read_block(text: str, source: str = "protocol") -> dict:
    """The one fenced JSON block of a protocol file's text; ValueError if there is none, several, or bad JSON."""
    blocks = FENCE.findall(text)
    if len(blocks) != 1:
        raise ValueError(f"{source}: a protocol file holds exactly one ```json block, found {len(blocks)}")
    try:
        return json.loads(blocks[0])
    except json.JSONDecodeError as err:
        raise ValueError(f"{source}: its ```json block is not valid JSON: {err}") from None


def load_protocol(path: str | Path, runnable: bool = False) -> Protocol:
    """Parse and check the protocol file at ``path`` (``runnable``: also ``check_runnable``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no protocol file at {path}")
    try:
        proto = parse_protocol(read_block(path.read_text(), str(path)))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    if runnable:
        check_runnable(proto, str(path))
    return proto


def check_runnable(proto: Protocol, source: str = "protocol") -> None:
    """ValueError unless the protocol can be run: no placeholder condition, every condition and front-end known to
    the catalogue (plugins loaded), OOD flags that agree with the conditions, a frozen commit, and (unless its status
    is ``test``) the seeds in the confirmatory block (>= ``MIN_SEED``) and at least ``MIN_EPISODES`` episodes."""
    from uno_gym import conditions as cond_lib
    from uno_gym.agents.report.stats import condition_kind

    problems = []
    if proto.plugins:
        from uno_gym.plugins import load_plugins

        try:
            load_plugins(",".join(proto.plugins))
        except (ImportError, ValueError) as err:
            problems.append(f"its plugins {list(proto.plugins)} do not load ({err})")
    holes = [c for c in proto.conditions if c.startswith(PLACEHOLDER)]
    if holes:
        problems.append(f"placeholder conditions {holes} (the grid is not decided yet)")
    for c in proto.conditions:
        if c in holes:
            continue
        try:
            cond_lib.check_name(c)
        except ValueError:
            problems.append(f"unknown condition {c!r}")
    for f in proto.families:
        wrong = [c for c in f.conditions if not c.startswith(PLACEHOLDER) and
                 condition_kind(c) not in ("unknown", "ood" if f.ood else "clean", "ood" if f.ood else "in_distribution")]
        if wrong:
            problems.append(f"family {f.name!r} says ood={f.ood}, but {wrong} are not")
    known = catalog.front_ends()
    unknown = [f for f in proto.front_ends if f not in known]
    if unknown:
        problems.append(f"unknown front-ends {unknown} (register them, or pass --plugins)")
    flagged = [f for f in proto.front_ends if f in known and getattr(catalog.front_end(f), "privileged", False)
               and f not in proto.privileged]
    if flagged:
        problems.append(f"front-ends {flagged} read privileged information (the catalogue says so) but are not listed "
                        "as privileged")
    if proto.frozen_commit == TBD:
        problems.append("frozen_commit is TBD (the code is not frozen yet)")
    if proto.episodes < MIN_EPISODES and proto.status != "test":
        problems.append(f"episodes_per_pair {proto.episodes} < {MIN_EPISODES}")
    if proto.status != "test" and (proto.seed_block != "confirmatory_study" or proto.seed_start < MIN_SEED):
        problems.append(f"seeds must come from the confirmatory_study block (>= {MIN_SEED})")
    if problems:
        raise ValueError(f"{source}: protocol {proto.version} is not runnable: " + "; ".join(problems))


def used_seeds(root: str | Path = "docs/results", exclude: tuple[str | Path, ...] = ()) -> dict[str, range]:
    """Seeds of every committed study under ``root`` (results.json with a config), by directory; ``exclude``: the
    protocol's own runs."""
    skip = {Path(p).resolve() for p in exclude}
    out = {}
    for path in sorted(Path(root).rglob("results.json")):
        if path.parent.resolve() in skip:
            continue
        try:
            cfg = json.loads(path.read_text()).get("config") or {}
        except (json.JSONDecodeError, OSError):
            continue
        if isinstance(cfg.get("seed"), int) and isinstance(cfg.get("episodes"), int):
            out[str(path.parent)] = range(cfg["seed"], cfg["seed"] + cfg["episodes"])
    return out


def check_fresh_seeds(proto: Protocol, root: str | Path = "docs/results") -> None:
    """ValueError naming every committed study (outside the protocol's own runs) whose seeds overlap the protocol's."""
    mine = proto.seeds
    clash = [f"{d} ({r.start}-{r.stop - 1})" for d, r in used_seeds(root, tuple(proto.reference_runs.values())).items()
             if r.start < mine.stop and mine.start < r.stop]
    if clash:
        raise ValueError(f"protocol {proto.version}: seeds {mine.start}-{mine.stop - 1} were used by {clash}")


# ---------------------------------------------------------------------- the Markdown, from the data
def dumps(data: Any, indent: int = 0, width: int = 116) -> str:
    """JSON with objects one key a line and short lists of scalars on one line (readable in a Markdown file)."""
    pad = "  " * (indent + 1)
    scalar = (str, int, float, bool, type(None))
    if isinstance(data, dict) and data and all(isinstance(v, scalar) for v in data.values()) and \
            len(json.dumps(data)) + 2 * indent <= width + 40 and indent >= 3:  # an endpoint: one line
        return json.dumps(data)
    if isinstance(data, dict) and data:
        items = [f"{pad}{json.dumps(k)}: {dumps(v, indent + 1, width)}" for k, v in data.items()]
        return "{\n" + ",\n".join(items) + "\n" + "  " * indent + "}"
    if isinstance(data, list) and data and not all(isinstance(x, (str, int, float, bool)) or x is None for x in data):
        return "[\n" + ",\n".join(pad + dumps(v, indent + 1, width) for v in data) + "\n" + "  " * indent + "]"
    flat = json.dumps(data)
    if isinstance(data, list) and len(flat) + 2 * indent > width:  # a long list of names: wrapped
        lines: list[list[str]] = [[]]
        for x in data:
            item = json.dumps(x)
            if lines[-1] and len(pad) + sum(len(i) + 2 for i in lines[-1]) + len(item) > width:
                lines.append([])
            lines[-1].append(item)
        lines = [", ".join(ln) for ln in lines]
        return "[\n" + ",\n".join(pad + ln for ln in lines) + "\n" + "  " * indent + "]"
    return flat


def _scope_text(proto: Protocol, scope: str) -> str:
    if scope == "ood":
        return "pooled over every OOD condition"
    kind, _, name = scope.partition(":")
    return f"pooled over family `{name}`" if kind == "family" else f"under `{name}`"


def endpoint_text(proto: Protocol, e: Endpoint) -> str:
    """One endpoint in words."""
    groups = {BEST_LEARNED: "the best learned fusion", BEST_SWITCH: "the best switch"}
    b = f"{groups[e.b]} ({' or '.join(proto.candidates(e.b))})" if e.b in RESOLVED else f"`{e.b}`"
    if e.type == "superiority":
        return (f"**{e.id}**: success of `{e.a}` > {b}, {_scope_text(proto, e.scope)}; one-sided paired seed "
                "sign-flip permutation test, paired bootstrap interval over seeds")
    return (f"**{e.id}**: success of `{e.a}` >= {e.margin:g} x {b}, {_scope_text(proto, e.scope)}; one-sided exact "
            "unconditional paired score test of the success ratio, one-sided 95 % lower bound of the ratio from the "
            "same test")


def render_markdown(proto: Protocol) -> str:
    """The protocol file: prose rendered from the data, then the data as its ```json block."""
    lines = [f"# Benchmark protocol {proto.version} ({proto.status})", "",
             "Generated from the JSON block at the end by `agents/benchmark/protocol.py` (`write_protocol`): edit the block "
             "and regenerate, never the prose. `uno-gym study report --protocol`, the leaderboard and `uno-gym "
             "benchmark` read the block.", "",
             f"- **Environments**: {', '.join(f'`{e}`' for e in proto.envs)}; the protocol's runs: "
             + ", ".join(f"`{d}`" for d in proto.reference_runs.values()) + ".",
             f"- **Frozen commit**: `{proto.frozen_commit}`" + (" (set when the code is frozen; the protocol is not "
                                                               "runnable before)" if proto.frozen_commit == TBD else "")
             + ".",
             f"- **Seeds**: {proto.seeds.start}-{proto.seeds.stop - 1} (block `{proto.seed_block}`"
             + (", a test protocol: exempt from the confirmatory rules" if proto.status == "test" else
                ", used by no earlier committed run") +
             f"); {proto.episodes} paired episodes per (condition, front-end); every front-end runs the same seeds.",
             "- **Environment arguments**: " + (", ".join(f"`{k}={v!r}`" for k, v in proto.env_kwargs.items())
                                                 or "none (the shipped defaults)") + ".",
             f"- **Front-ends**: {', '.join(f'`{f}`' for f in proto.front_ends)}. Subject: `{proto.subject}`. "
             f"Privileged references, never ranked: {', '.join(f'`{f}`' for f in proto.privileged) or 'none'}."
             + (f" The subject's history: {proto.data['front_ends']['subject_history']}"
                if proto.data.get("front_ends", {}).get("subject_history") else ""),
             f"- **Best learned fusion**: {', '.join(f'`{c}`' for c in proto.best_learned_candidates)}; rule: "
             f"{proto.best_learned_rule}.",
             *([f"- **Best switch**: {', '.join(f'`{c}`' for c in proto.best_switch_candidates)}; rule: "
                f"{proto.best_switch_rule}."] if proto.best_switch_candidates else []),
             *([f"- **Plugins** (loaded before anything runs): {', '.join(f'`{m}`' for m in proto.plugins)}."]
               if proto.plugins else []),
             "", "## Conditions by family", ""]
    for f in proto.families:
        holes = any(c.startswith(PLACEHOLDER) for c in f.conditions)
        lines.append(f"- `{f.name}` ({'OOD' if f.ood else 'in distribution'}){': ' + f.doc if f.doc else ''}: "
                     + ", ".join(f"`{c}`" for c in f.conditions) + (" **(placeholder: not runnable)**" if holes else ""))
    lines += ["", "## Endpoints", "", "Primary:", ""]
    lines += [f"- {endpoint_text(proto, e)}" for e in proto.endpoints if e.primary]
    lines += ["", "Secondary:", ""]
    lines += [f"- {endpoint_text(proto, e)}" for e in proto.endpoints if not e.primary]
    lines += ["", "## Analysis", "",
              f"The unit is the seed (the scene). Multiplicity: {proto.multiplicity.capitalize()} at familywise alpha "
              f"= {proto.alpha:g} over the {len(proto.endpoints)} declared endpoints of each environment "
              f"(scope `{proto.multiplicity_scope}`: {MULTIPLICITY_SCOPES[proto.multiplicity_scope]}); an endpoint "
              "is met when its Holm-adjusted one-sided p is at most alpha. Non-inferiority: exact unconditional test "
              "(the supremum of the tail probability over the null boundary), valid where both arms succeed on every "
              "seed. Bootstrap (intervals): "
              f"{proto.n_boot} resamples of seeds (seed {proto.bootstrap_seed}); sign-flip test exact where the "
              f"distribution is small, else {proto.n_perm} seeded draws. One run per protocol version; a redesign "
              "after a look is a new version on a new seed block.", "", "## The protocol as data", "",
              "```json", dumps(proto.data), "```", ""]
    return "\n".join(lines)


def write_protocol(data: dict, path: str | Path) -> Protocol:
    """Check ``data`` and write it as a protocol file (Markdown rendered from it); returns the parsed protocol."""
    proto = parse_protocol(data)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(render_markdown(proto))
    again = load_protocol(path)
    if again.data != proto.data:  # the file reads back as the data it was written from
        raise ValueError(f"{path} does not read back as the data written")
    return proto


# ---------------------------------------------------------------------- the v1 draft
V1_FRONT_ENDS = ("oracle", "privileged-switch", "uno++-gdc", "uno++", "uno", "ssma", "fusenet", "softmult", "noisyor",
                 "delta-switch", "max-confidence", "rgb", "depth")
V1_SEED = 500_000
V1_SUBJECT_HISTORY = (
    "`uno++-gdc` (UNO++ with in-loop statistics and a consistency-sharpened relative Noisy-Or link) was designed on "
    "earlier looks at one-sensor grids: the second confirmatory run (seeds 300000-300029) and delta-profiles on "
    "development seeds 1000-1002, with only its link power chosen by closed-loop validation episodes on validation "
    "degradations; its own confirmatory runs (seeds 400000-400029) and the held-out check (2000-2029) came after. "
    "Nothing of it was designed or chosen on the joint or complementary families, nor on a v1 seed; it runs here on "
    "the shipped weights and policies as they stand, which predate the continuous pooling switches "
    "(docs/history.md).")
"""The subject's development history, declared in v1's data."""
def single_sensor_conditions(conditions: tuple[str, ...]) -> dict[str, str]:
    """OOD condition -> the healthy single expert, for each condition that degrades exactly one sensor
    (``uno_gym.conditions.degraded_sensors``)."""
    from uno_gym import conditions as cond_lib

    out = {}
    for c in conditions:
        if c.startswith(PLACEHOLDER) or cond_lib.condition_kind(c) != "ood":
            continue
        sensors = cond_lib.degraded_sensors(c)
        if len(sensors) == 1:
            out[c] = "depth" if sensors[0] == "rgb" else "rgb"
    return out


def endpoints_for(subject: str, families: dict[str, dict], privileged: tuple[str, ...],
                  switch: str = "delta-switch", oracle: str = catalog.ORACLE, clean: str = "fog_0",
                  margin: float = 0.9, clean_margin: float = 0.95) -> dict[str, list[dict]]:
    """The declared endpoints of a protocol from its families: primary = pooled OOD against the best learned fusion
    and against ``switch``; secondary = the same per OOD family, non-inferiority at ``margin`` to the healthy single
    expert under each single-sensor condition, and clean >= ``clean_margin`` x ``oracle``."""
    primary = [{"id": "P1", "type": "superiority", "a": subject, "b": BEST_LEARNED, "scope": "ood"},
               {"id": "P2", "type": "superiority", "a": subject, "b": switch, "scope": "ood"}]
    secondary = []
    for name, f in families.items():
        if f["ood"]:
            for b, tag in ((BEST_LEARNED, "BL"), (switch, "SW")):
                secondary.append({"id": f"F-{name}-{tag}", "type": "superiority", "a": subject, "b": b,
                                  "scope": f"family:{name}"})
    conds = tuple(c for f in families.values() for c in f["conditions"])
    for c, healthy in single_sensor_conditions(conds).items():
        if healthy == subject:  # a single expert as subject is not compared with itself
            continue
        secondary.append({"id": f"NI-{c}", "type": "non_inferiority", "a": subject, "b": healthy,
                          "scope": f"condition:{c}", "margin": margin})
    secondary.append({"id": "CLEAN-oracle", "type": "non_inferiority", "a": subject, "b": oracle,
                      "scope": f"condition:{clean}", "margin": clean_margin})
    return {"primary": primary, "secondary": secondary}


def v1_data() -> dict:
    """The v1 draft: its grid is ``uno_gym.catalog.PROTOCOL_GRIDS["v1"]``, family by family."""
    from uno_gym.conditions import condition_kind

    families = {name: {"conditions": list(conds), "ood": all(condition_kind(c) == "ood" for c in conds)}
                for name, conds in catalog.PROTOCOL_GRIDS["v1"].items()}
    privileged = ("oracle", "privileged-switch")
    return {
        "format": FORMAT, "version": "v1", "status": "draft", "frozen_commit": TBD,
        "envs": list(catalog.ENV_IDS),
        "reference_runs": {e: f"docs/results/protocol/v1/{e.split('/')[-1]}" for e in catalog.ENV_IDS},
        "seeds": {"block": "confirmatory_study", "start": V1_SEED}, "episodes_per_pair": 30, "env_kwargs": {},
        "front_ends": {"subject": "uno++-gdc", "all": list(V1_FRONT_ENDS), "privileged": list(privileged),
                       "subject_history": V1_SUBJECT_HISTORY},
        "best_learned": {"candidates": list(catalog.best_learned_candidates()),
                         "rule": "the candidate with the higher pooled OOD success in this run; a tie goes to the "
                                 "first listed"},
        "families": families,
        "endpoints": endpoints_for("uno++-gdc", families, privileged),
        "multiplicity": {"method": "holm", "alpha": 0.05, "scope": "env"},
        "analysis": {"unit": "seed", "n_boot": 10_000, "n_perm": 100_000, "seed": 0},
    }


V2_SEED = 600_000
"""v2's seeds, 600000-600029 of the confirmatory block (declared with the subject rule)."""
V2_REGION_FRONT_ENDS = tuple(n for n in (*subject_rule.CANDIDATES, *subject_rule.SWITCHES) if "region" in n)
"""Front-ends v2 adds to v1's (``uno_gym.region_front_ends``, loaded as the protocol's plugin)."""
V2_SWITCHES = subject_rule.SWITCHES
"""The switches v2's subject is compared with: ``best_switch`` is the best of them in the run."""


def v2_data(choice: dict, choice_file: str, choice_sha256: str) -> dict:
    """The v2 draft from the subject rule's pick (``select_subject``'s ``choice.json``): v1's families, references and
    endpoint forms, the pick as subject, compared with the best learned fusion and with the best of the switches
    (``V2_SWITCHES``), on seeds 600000-600029; the region front-ends come from their plugin."""
    from uno_gym.conditions import condition_kind

    subject = choice.get("pick")
    if not isinstance(subject, str) or not subject:
        raise ValueError(f"{choice_file}: a subject rule's choice names its 'pick', got {subject!r}")
    privileged = ("oracle", "privileged-switch")
    if subject in privileged:
        raise ValueError(f"{choice_file}: the pick {subject!r} is a privileged reference; the rule never picks one")
    families = {name: {"conditions": list(conds), "ood": all(condition_kind(c) == "ood" for c in conds)}
                for name, conds in catalog.PROTOCOL_GRIDS["v1"].items()}
    front_ends = list(dict.fromkeys([*V1_FRONT_ENDS, *V2_REGION_FRONT_ENDS, subject]))
    learned = [c for c in catalog.best_learned_candidates() if c != subject]
    switches = [c for c in V2_SWITCHES if c != subject]
    row = (choice.get("table") or {}).get(subject, {})
    history = (f"`{subject}` is the pick of the rule declared before its selection run (docs/protocols/declarations.md, "
               "\"Protocol v2's subject\"), on validation episodes only: the v1 validation grid, seeds 600-629, every "
               f"candidate and comparator in one run ({choice_file}, sha256 {choice_sha256[:12]}); pooled validation "
               f"success {row.get('pooled', float('nan')):.3f}. Its free parameters were chosen on validation "
               "degradations; nothing of it was designed or chosen on a confirmatory seed."
               + (f" {choice['note']}." if choice.get("note") else ""))
    rule = "the candidate with the higher pooled OOD success in this run; a tie goes to the first listed"
    return {
        "format": FORMAT, "version": "v2", "status": "draft", "frozen_commit": TBD,
        "envs": list(catalog.ENV_IDS),
        "reference_runs": {e: f"docs/results/protocol/v2/{e.split('/')[-1]}" for e in catalog.ENV_IDS},
        "seeds": {"block": "confirmatory_study", "start": V2_SEED}, "episodes_per_pair": 30, "env_kwargs": {},
        "plugins": ["uno_gym.region_front_ends:register"],
        "front_ends": {"subject": subject, "all": front_ends, "privileged": list(privileged),
                       "subject_history": history},
        "best_learned": {"candidates": learned, "rule": rule},
        "best_switch": {"candidates": switches, "rule": rule},
        "selection": {"file": choice_file, "sha256": choice_sha256, "pick": subject},
        "families": families,
        "endpoints": endpoints_for(subject, families, privileged, switch=BEST_SWITCH),
        "multiplicity": {"method": "holm", "alpha": 0.05, "scope": "env"},
        "analysis": {"unit": "seed", "n_boot": 10_000, "n_perm": 100_000, "seed": 0},
    }


def write_v2(choice_file: str | Path, path: str | Path = PROTOCOLS_DIR / "v2.md") -> Protocol:
    """Write the v2 draft from a committed subject choice; refuses to overwrite a v2 that is no longer a draft."""
    from uno_gym.provenance import sha256_file

    choice_file, path = Path(choice_file), Path(path)
    if not choice_file.is_file():
        raise ValueError(f"no subject choice at {choice_file} (write it with `python -m "
                         "uno_gym.agents.benchmark.select_subject`)")
    if path.exists() and read_block(path.read_text(), str(path)).get("status") != "draft":
        raise ValueError(f"{path} is no longer a draft; a new subject is a new protocol version")
    choice = json.loads(choice_file.read_text())
    return write_protocol(v2_data(choice, choice_file.as_posix(), sha256_file(choice_file)), path)


def _main(argv: list[str] | None = None) -> int:
    """``python -m uno_gym.agents.benchmark.protocol write-v1 [PATH]``: (re)write the v1 draft from the data;
    ``write-v2 CHOICE_JSON [PATH]``: the v2 draft with the subject rule's pick;
    ``check PATH``: load it and say whether it is runnable; ``freeze PATH COMMIT``: set its status to frozen at the
    code commit ``COMMIT`` (the commit that only changes the protocol file comes after it) and check it is runnable."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["write-v1"]:
        path = Path(args[1]) if len(args) > 1 else CURRENT
        proto = write_protocol(v1_data(), path)
        check_fresh_seeds(proto)
        print(f"wrote {path}")
        return 0
    if args[:1] == ["write-v2"] and len(args) in (2, 3):
        proto = write_v2(args[1], *args[2:3])
        check_fresh_seeds(proto)
        print(f"wrote {args[2] if len(args) == 3 else PROTOCOLS_DIR / 'v2.md'} (subject {proto.subject})")
        return 0
    if args[:1] == ["freeze"] and len(args) == 3:
        data = read_block(Path(args[1]).read_text(), args[1])
        if data.get("status") != "draft":
            print(f"{args[1]}: only a draft can be frozen (status {data.get('status')!r})")
            return 1
        proto = write_protocol({**data, "status": "frozen", "frozen_commit": args[2]}, args[1])
        check_runnable(proto, args[1])
        print(f"froze {args[1]} at {args[2]}")
        return 0
    if args[:1] == ["check"] and len(args) == 2:
        proto = load_protocol(args[1])
        try:
            check_runnable(proto, args[1])
        except ValueError as err:
            print(err)
            return 1
        print(f"{args[1]}: protocol {proto.version} is runnable")
        return 0
    print(_main.__doc__)
    return 2


if __name__ == "__main__":
    raise SystemExit(_main())
