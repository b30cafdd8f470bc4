"""Train the one shared policy by DAgger on perceived maps, in distribution only (fog 0 / 50).

Each iteration rolls out the current learner through ``PerceptionObservation`` with a front-end drawn per
episode from a mix over front-ends (default: every learned one and the oracle, so none is favoured),
under a training condition drawn per episode from ``uno_gym.conditions.TRAIN_CONDITIONS`` (never a test
condition). Every visited state is labelled with the environment's policy expert (``policy_expert``:
Navigate's route on the policy's own map, else the privileged autopilot); the executed action is the
expert's with probability beta (beta0 * beta_decay^iteration, so iteration 0 is behaviour cloning) and
the learner's otherwise. Samples are aggregated into a preallocated dataset and the SB3 policy's actor
is refitted by supervised regression on all of it (``uno_gym.agents.policy.bc.behavior_clone``).

Writes OUT/policy.zip and OUT/manifest.json (command, seed, config, per-iteration figures, validation
success per front-end on held-out seeds 500+ that the study never uses); per-iteration checkpoints in
OUT/checkpoints/iter_NNN/ (policy, that iteration's samples, figures) make a stopped run resume at the
first unfinished iteration.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.catalog import ORACLE
from uno_gym.intervals import wilson_interval
from uno_gym.options import add_env, add_frames, add_out, add_resume, add_seeds, add_weights
from uno_gym.provenance import command_line, sha256_file, versions, write_json_atomic
from uno_gym.wrappers import PerceptionObservation, check_front_end_name

from .config import PolicyConfig, config_for
from .load import load_policy

__all__ = ["DaggerConfig", "DaggerDataset", "add_arguments", "beta_at", "collect_iteration", "run", "train_dagger",
           "validate_policy"]

TRAIN_SEEDS = catalog.seed_block("policy_training")
"""Training episodes draw their seeds from this block: disjoint from validation and study seeds."""
DEFAULT_FRONT_ENDS: tuple[str, ...] = tuple(n for n in catalog.front_ends()
                                            if catalog.front_end(n).builtin and not catalog.loop_calibrated(n))
"""The training mix: the oracle and the built-in learned front-ends, less the ones calibrated on the policy's
own rollouts (``-cl``: they need a policy first)."""
STORE_DTYPES = ("float16", "float32")


@dataclass
class DaggerConfig:
    """Everything that decides a DAgger run; saved verbatim in ``manifest.json``."""

    env_id: str = "uno_gym/Drive-v0"
    """Gymnasium id of the environment."""
    seed: int = 0
    """Seed of the policy initialisation, the episode/front-end/condition draws and the regression."""
    iterations: int = 8
    """DAgger iterations (resuming with a larger value continues the run)."""
    steps_per_iteration: int = 5000
    """Environment steps (= labelled samples) collected per iteration."""
    front_ends: tuple[str, ...] = DEFAULT_FRONT_ENDS
    """Front-ends drawn uniformly per episode for the rollouts."""
    conditions: tuple[str, ...] = tuple(c.name for c in cond_lib.TRAIN_CONDITIONS)
    """Training conditions drawn uniformly per episode; only in-distribution ones are accepted."""
    beta0: float = 1.0
    """Probability of executing the expert's action in iteration 0."""
    beta_decay: float = 0.5
    """Beta is multiplied by this each iteration (beta_i = beta0 * beta_decay**i)."""
    action_noise: float = 0.1
    """Std of Gaussian noise on every executed action (labels stay clean): more recovery states."""
    epochs: int = 4
    """Regression epochs over the whole aggregated dataset per iteration."""
    batch_size: int = 256
    """Regression minibatch size."""
    learning_rate: float = 1e-3
    """Adam learning rate of the regression."""
    log_std: float = -1.0
    """Exploration log-std written into the policy after each fit (for a later PPO fine-tune)."""
    semantic_size: int = 32
    """Side of the square semantic map the policy sees."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra ``gym.make`` arguments (e.g. width/height for tests)."""
    weights: str | None = None
    """Perception weights directory (None: the environment's shipped weights)."""
    init_policy: str | None = None
    """Start from this policy zip instead of a fresh network (same architecture as ``PolicyConfig``)."""
    val_episodes: int = 30
    """Validation episodes per front-end at the end (clean condition, seeds ``val_seed``+)."""
    val_seed: int = 500
    """First validation seed; validation seeds must avoid every other seed block (``uno_gym.catalog.SEED_BLOCKS``)."""
    val_condition: str = "fog_0"
    """Condition of the validation episodes (a training condition: validation is in distribution)."""
    val_front_ends: tuple[str, ...] | None = None
    """Front-ends validated (None: every front-end of the mix)."""
    perception_device: str = "cpu"
    """torch device of the learned front-ends ("cpu", "cuda", "auto", ...); outputs are NumPy either way."""
    store_dtype: str = "float16"
    """dtype of the stored semantic maps (float16 halves the memory; probabilities lose < 1e-3)."""
    torch_threads: int = 1
    """torch threads for perception and regression."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly copy."""
        return dataclasses.asdict(self)


def _check(cfg: DaggerConfig) -> None:
    """ValueError, naming the valid choices, for anything a run would trip over later."""
    if cfg.env_id not in gym.registry:
        raise ValueError(f"unknown environment id {cfg.env_id!r}; valid: "
                         f"{', '.join(k for k in gym.registry if k.startswith('uno_gym/'))}")
    if not cfg.front_ends:
        raise ValueError(f"front_ends must not be empty; valid: {', '.join(DEFAULT_FRONT_ENDS)}")
    for name in cfg.front_ends:
        check_front_end_name(name)
    if cfg.val_front_ends is not None:
        bad = [f for f in cfg.val_front_ends if f not in cfg.front_ends]
        if bad or not cfg.val_front_ends:
            raise ValueError(f"val_front_ends {list(cfg.val_front_ends)} must be a non-empty subset of the mix; "
                             f"valid: {', '.join(cfg.front_ends)}")
    train = [c.name for c in cond_lib.TRAIN_CONDITIONS]
    if not cfg.conditions:
        raise ValueError(f"conditions must not be empty; valid: {train}")
    for name in (*cfg.conditions, cfg.val_condition):
        if name not in train:
            raise ValueError(f"DAgger trains in distribution only: {name!r} is not a training condition; valid: {train}")
    for name in ("iterations", "steps_per_iteration", "epochs", "batch_size", "semantic_size", "torch_threads"):
        if int(getattr(cfg, name)) < 1:
            raise ValueError(f"{name} must be positive, got {getattr(cfg, name)!r}")
    if cfg.val_episodes < 0:
        raise ValueError(f"val_episodes must be >= 0, got {cfg.val_episodes}")
    val = range(cfg.val_seed, cfg.val_seed + cfg.val_episodes)
    reserved = [b for name, b in catalog.SEED_BLOCKS.items() if name != "policy_validation"]
    clash = [b.name for b in reserved if val and max(val.start, b.start) < min(val.stop, b.stop)]
    if cfg.val_seed < 0 or clash:
        raise ValueError(f"validation seeds {val.start}..{val.stop - 1} must avoid the seed blocks "
                         f"{', '.join(f'{b.name} {b.start}..{b.stop - 1}' for b in reserved)} (clash: {clash})")
    if not (0 <= cfg.beta0 <= 1 and 0 <= cfg.beta_decay <= 1):
        raise ValueError(f"beta0 and beta_decay must lie in [0, 1], got {cfg.beta0}, {cfg.beta_decay}")
    if cfg.action_noise < 0:
        raise ValueError(f"action_noise must be >= 0, got {cfg.action_noise}")
    if cfg.store_dtype not in STORE_DTYPES:
        raise ValueError(f"store_dtype must be one of {STORE_DTYPES}, got {cfg.store_dtype!r}")


def beta_at(cfg: DaggerConfig, iteration: int) -> float:
    """Probability of executing the expert's action in ``iteration``."""
    return float(cfg.beta0 * cfg.beta_decay**iteration)


# ---------------------------------------------------------------------- the aggregated dataset
class DaggerDataset:
    """Preallocated (observation, expert action) arrays plus where each sample came from."""

    def __init__(self, capacity: int, semantic_shape: tuple[int, ...], state_dim: int, dtype: str = "float16") -> None:
        self.semantic = np.zeros((capacity, *semantic_shape), dtype)
        self.state = np.zeros((capacity, state_dim), np.float32)
        self.actions = np.zeros((capacity, 2), np.float32)
        self.condition = np.zeros(capacity, np.int16)
        self.front_end = np.zeros(capacity, np.int16)
        self.iteration = np.zeros(capacity, np.int16)
        self.size = 0

    def add(self, obs: Mapping[str, np.ndarray], action: np.ndarray, condition: int, front_end: int,
            iteration: int) -> None:
        """Append one labelled sample."""
        if self.size >= len(self.actions):
            raise RuntimeError(f"dataset full ({len(self.actions)} samples)")
        i = self.size
        self.semantic[i], self.state[i], self.actions[i] = obs["semantic"], obs["state"], action
        self.condition[i], self.front_end[i], self.iteration[i] = condition, front_end, iteration
        self.size += 1

    def observations(self) -> dict[str, np.ndarray]:
        """Views of the filled part, as the policy's observation dict."""
        return {"semantic": self.semantic[: self.size], "state": self.state[: self.size]}

    def save_chunk(self, path: Path, start: int, names: dict[str, Sequence[str]]) -> None:
        """Write samples ``start..size`` (one iteration's) to ``path`` (.npz), with the index -> name tables."""
        s = slice(start, self.size)
        np.savez(path, semantic=self.semantic[s], state=self.state[s], actions=self.actions[s],
                 condition=self.condition[s], front_end=self.front_end[s], iteration=self.iteration[s],
                 condition_names=np.array(names["conditions"]), front_end_names=np.array(names["front_ends"]))

    def load_chunk(self, path: Path) -> None:
        """Append a chunk written by ``save_chunk``."""
        with np.load(path) as z:
            n = len(z["actions"])
            if self.size + n > len(self.actions):
                raise RuntimeError(f"dataset full: cannot load {n} samples from {path}")
            s = slice(self.size, self.size + n)
            for key in ("semantic", "state", "actions", "condition", "front_end", "iteration"):
                getattr(self, key)[s] = z[key]
            self.size += n


# ---------------------------------------------------------------------- environments and policy
class _SpacesEnv(gym.Env):
    """A never-stepped env carrying only the spaces, so SB3 can build a policy for them."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):  # pragma: no cover - never called
        raise RuntimeError("_SpacesEnv is not an environment")

    def step(self, action):  # pragma: no cover - never called
        raise RuntimeError("_SpacesEnv is not an environment")


def _make_envs(cfg: DaggerConfig, overrides: Mapping[str, Any] | None) -> tuple[gym.Env, dict[str, PerceptionObservation]]:
    """One raw env and a ``PerceptionObservation`` per front-end, all sharing it."""
    import uno_gym  # noqa: F401  (registers the ids)

    kwargs = dict(cfg.env_kwargs)
    if all(f == ORACLE for f in cfg.front_ends):
        kwargs.setdefault("render_rgbd", False)  # the oracle reads segmentation only
    raw = gym.make(cfg.env_id, **kwargs)
    family = catalog.env_family(cfg.env_id)
    wrapped = {}
    for name in dict.fromkeys(cfg.front_ends):
        fe: Any = name
        if overrides and name in overrides:
            fe = overrides[name]
        elif name != ORACLE:
            from uno_gym.perception import load_front_end

            fe = load_front_end(name, env=family, weights=cfg.weights, device=cfg.perception_device)
        wrapped[name] = PerceptionObservation(raw, fe, (cfg.semantic_size, cfg.semantic_size))
    return raw, wrapped


def _new_model(cfg: DaggerConfig, env: gym.Env):
    """A PPO model (the shipped policy format) with ``PolicyConfig``'s architecture, or ``init_policy``."""
    from stable_baselines3.common.utils import set_random_seed

    from .model import new_ppo

    if cfg.init_policy:
        return load_policy(cfg.init_policy)  # SB3 zips unpickle code: load only policies you trust
    set_random_seed(cfg.seed)
    return new_ppo(_SpacesEnv(env.observation_space, env.action_space), _policy_config(cfg), device="cpu")


def _policy_config(cfg: DaggerConfig) -> PolicyConfig:
    return config_for(cfg.env_id, seed=cfg.seed, semantic_size=cfg.semantic_size, env_kwargs=dict(cfg.env_kwargs))


# ---------------------------------------------------------------------- one iteration
def collect_iteration(cfg: DaggerConfig, iteration: int, envs: Mapping[str, PerceptionObservation], model,
                      data: DaggerDataset, progress: bool = True) -> dict[str, Any]:
    """Roll out the beta-mixture of expert and learner for ``cfg.steps_per_iteration`` steps, labelling every
    visited state with the policy expert; returns the iteration's rollout figures."""
    from uno_gym.envs import policy_expert

    rng = np.random.default_rng([cfg.seed, iteration, 0xDA66E])  # per iteration: a resumed run draws the same
    beta = beta_at(cfg, iteration)
    fe_names = list(cfg.front_ends)
    cond_index = {c: i for i, c in enumerate(cfg.conditions)}
    episodes, successes, learner_steps, sq_err = 0, 0, 0, 0.0
    per_fe = {f: 0 for f in dict.fromkeys(fe_names)}
    env = obs = None
    fe_i = 0
    for _ in tqdm(range(cfg.steps_per_iteration), desc=f"dagger {iteration + 1}/{cfg.iterations} rollouts",
                  unit="step", disable=not progress, dynamic_ncols=True):
        if obs is None:
            fe_i = int(rng.integers(len(fe_names)))
            env = envs[fe_names[fe_i]]
            condition = cfg.conditions[int(rng.integers(len(cfg.conditions)))]
            obs, _ = env.reset(seed=int(rng.integers(TRAIN_SEEDS.start, TRAIN_SEEDS.stop)), options={"condition": condition})
        active = env.unwrapped.active_condition().name
        if active not in cond_index:  # the guard that no test condition ever enters the dataset
            raise RuntimeError(f"environment is under {active!r}, not a training condition {list(cond_index)}")
        label = np.asarray(policy_expert(env), np.float32)
        data.add(obs, label, cond_index[active], fe_i, iteration)
        per_fe[fe_names[fe_i]] += 1
        if rng.random() < beta:
            action = label
        else:
            action = np.asarray(model.predict(obs, deterministic=True)[0], np.float32)
            learner_steps += 1
            sq_err += float(np.sum((action - label) ** 2))
        if cfg.action_noise > 0:
            action = np.clip(action + rng.normal(0.0, cfg.action_noise, action.shape), -1, 1).astype(np.float32)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            episodes += 1
            successes += bool(info.get("is_success"))
            obs = None
    return {"iteration": iteration, "beta": beta, "samples": cfg.steps_per_iteration, "episodes_finished": episodes,
            "episode_success": successes / episodes if episodes else None, "learner_steps": learner_steps,
            "learner_action_mse": sq_err / learner_steps if learner_steps else None, "samples_per_front_end": per_fe}


def validate_policy(cfg: DaggerConfig, envs: Mapping[str, PerceptionObservation], model, progress: bool = True
                    ) -> dict[str, Any]:
    """Success per front-end on ``val_episodes`` held-out seeds under ``val_condition`` (deterministic actions)."""
    out: dict[str, Any] = {}
    seeds = list(range(cfg.val_seed, cfg.val_seed + cfg.val_episodes))
    for name, env in envs.items():
        if cfg.val_front_ends is not None and name not in cfg.val_front_ends:
            continue
        wins = 0
        for s in tqdm(seeds, desc=f"validate {name}", unit="episode", disable=not progress, dynamic_ncols=True):
            obs, _ = env.reset(seed=s, options={"condition": cfg.val_condition})
            while True:
                obs, _, term, trunc, info = env.step(model.predict(obs, deterministic=True)[0])
                if term or trunc:
                    wins += bool(info.get("is_success"))
                    break
        lo, hi = wilson_interval(wins, len(seeds))
        out[name] = {"successes": wins, "episodes": len(seeds), "success_rate": wins / len(seeds) if seeds else None,
                     "success_ci95": [lo, hi]}
    return {"condition": cfg.val_condition, "seeds": [seeds[0], seeds[-1]] if seeds else [], "front_ends": out}


# ---------------------------------------------------------------------- the run
def _iter_dir(out: Path, i: int) -> Path:
    return out / "checkpoints" / f"iter_{i:03d}"


def _completed(out: Path) -> int:
    """How many consecutive iterations from 0 have a finished checkpoint (``stats.json`` is written last)."""
    i = 0
    while (_iter_dir(out, i) / "stats.json").is_file():
        i += 1
    return i


def _check_resumable(cfg: DaggerConfig, out: Path) -> None:
    saved_path = out / "checkpoints" / "config.json"
    if not saved_path.is_file():
        return
    saved = json.loads(saved_path.read_text())
    now = json.loads(json.dumps(cfg.to_dict()))
    free = {"iterations", "val_episodes", "val_seed", "val_condition", "val_front_ends", "torch_threads",
            "perception_device"}
    diff = sorted(k for k in set(saved) | set(now) if k not in free and saved.get(k) != now.get(k))
    if diff:
        raise ValueError(f"{out} holds a DAgger run with other settings ({', '.join(diff)}); "
                         "use another --out or --no-resume")


def train_dagger(cfg: DaggerConfig, out_dir: str | Path, progress: bool = True, resume: bool = True,
                 command: str | Sequence[str] | None = None, front_end_overrides: Mapping[str, Any] | None = None) -> Path:
    """Run (or resume) DAgger with ``cfg``; return the path of ``OUT/policy.zip``.

    ``front_end_overrides`` maps a front-end name to an object to use instead of the shipped one (tests).
    """
    import torch
    from stable_baselines3 import PPO

    from .bc import behavior_clone

    _check(cfg)
    torch.set_num_threads(cfg.torch_threads)
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    if resume:
        _check_resumable(cfg, out)
    if not resume:  # a fresh run: earlier iterations in OUT must not be mistaken for this run's later
        for stale in (out / "checkpoints").glob("iter_*/stats.json"):
            stale.unlink()
    done = min(_completed(out), cfg.iterations)
    write_json_atomic(out / "checkpoints" / "config.json", cfg.to_dict())
    raw, envs = _make_envs(cfg, front_end_overrides)
    start = time.time()
    try:
        first = next(iter(envs.values()))
        sem = first.observation_space["semantic"].shape
        data = DaggerDataset(cfg.iterations * cfg.steps_per_iteration, sem, first.observation_space["state"].shape[0],
                             cfg.store_dtype)
        history = []
        for i in range(done):
            data.load_chunk(_iter_dir(out, i) / "data.npz")
            history.append(json.loads((_iter_dir(out, i) / "stats.json").read_text()))
        model = (PPO.load(_iter_dir(out, done - 1) / "policy.zip", device="cpu") if done
                 else _new_model(cfg, first))
        names = {"conditions": list(cfg.conditions), "front_ends": list(cfg.front_ends)}
        for i in range(done, cfg.iterations):
            t0 = time.time()
            begin = data.size
            figures = collect_iteration(cfg, i, envs, model, data, progress)
            t1 = time.time()
            fit = behavior_clone(model, data.observations(), data.actions[: data.size], epochs=cfg.epochs,
                                 batch_size=cfg.batch_size, lr=cfg.learning_rate, log_std=cfg.log_std,
                                 seed=cfg.seed + i, progress=progress)
            d = _iter_dir(out, i)
            d.mkdir(parents=True, exist_ok=True)
            data.save_chunk(d / "data.npz", begin, names)
            model.save(d / "policy.zip")
            figures.update(fit, dataset_size=data.size, rollout_s=round(t1 - t0, 2),
                           fit_s=round(time.time() - t1, 2), iteration_s=round(time.time() - t0, 2))
            write_json_atomic(d / "stats.json", figures)
            history.append(figures)
        validation = validate_policy(cfg, envs, model, progress) if cfg.val_episodes else None
        policy_path = out / "policy.zip"
        model.save(policy_path)
        manifest = {
            "command": command if command is None or isinstance(command, str) else shlex.join(command),
            "python_executable": sys.executable,
            "algorithm": "DAgger (beta-mixture of the policy expert and the learner, aggregated supervised regression)",
            "env_id": cfg.env_id, "seed": cfg.seed, "config": cfg.to_dict(),
            "policy_architecture": _policy_config(cfg).to_dict(),
            "iterations_done": len(history), "iterations_this_run": cfg.iterations - done,
            "resumed_from_iteration": done if done else None, "dataset_size": int(data.size),
            "history": history, "validation": validation, "wall_time_s_this_run": round(time.time() - start, 2),
            "policy_sha256": sha256_file(policy_path), "versions": versions(),
        }
        write_json_atomic(out / "manifest.json", manifest)
    finally:
        raw.close()
    return policy_path


# ---------------------------------------------------------------------- CLI
def _names(value: str, valid: tuple[str, ...]) -> tuple[str, ...]:
    if value == "all":
        return valid
    return tuple(v.strip() for v in value.split(",") if v.strip())


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym policy dagger``."""
    d = DaggerConfig()
    add_env(p)
    add_out(p, "run directory (default runs/dagger/ENV/seedS)", type=Path, default=None)
    p.add_argument("--seed", type=int, default=d.seed, help="random seed")
    p.add_argument("--iterations", type=int, default=d.iterations, help="DAgger iterations")
    p.add_argument("--steps-per-iteration", type=int, default=d.steps_per_iteration, help="labelled steps per iteration")
    p.add_argument("--front-ends", default="all", help="comma-separated front-end mix, or 'all' (learned + oracle)")
    p.add_argument("--conditions", default=",".join(d.conditions), help="training conditions (in distribution only)")
    p.add_argument("--beta0", type=float, default=d.beta0, help="expert-action probability in iteration 0")
    p.add_argument("--beta-decay", type=float, default=d.beta_decay, help="beta multiplier per iteration")
    p.add_argument("--action-noise", type=float, default=d.action_noise, help="std of noise on executed actions")
    p.add_argument("--epochs", type=int, default=d.epochs, help="regression epochs per iteration")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="regression minibatch size")
    p.add_argument("--learning-rate", type=float, default=d.learning_rate, help="regression learning rate")
    p.add_argument("--semantic-size", type=int, default=d.semantic_size, help="side of the semantic map")
    add_weights(p)
    p.add_argument("--init-policy", default=None, help="start from this policy zip (trusted files only: SB3 unpickles)")
    add_seeds(p, range(d.val_seed, d.val_seed + d.val_episodes),
              "validation episode seeds A-B per front-end (never the study's), or none", flag="--val-seeds", none=True)
    p.add_argument("--val-front-ends", default=None, help="comma-separated front-ends to validate (default: the mix)")
    p.add_argument("--device", default="cpu", help="torch device of the learned front-ends (cpu, cuda, auto)")
    add_frames(p)
    add_resume(p, "continue from the last finished iteration in OUT/checkpoints")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show progress bars")


def config_from_args(args: argparse.Namespace) -> DaggerConfig:
    """The ``DaggerConfig`` for parsed CLI arguments (validated)."""
    env_kwargs = {k: getattr(args, k) for k in ("width", "height") if getattr(args, k) is not None}
    cfg = DaggerConfig(env_id=args.env_id, seed=args.seed, iterations=args.iterations,
                       steps_per_iteration=args.steps_per_iteration, front_ends=_names(args.front_ends, DEFAULT_FRONT_ENDS),
                       conditions=_names(args.conditions, DaggerConfig.conditions), beta0=args.beta0,
                       beta_decay=args.beta_decay, action_noise=args.action_noise, epochs=args.epochs,
                       batch_size=args.batch_size, learning_rate=args.learning_rate, semantic_size=args.semantic_size,
                       env_kwargs=env_kwargs, weights=args.weights, init_policy=args.init_policy,
                       val_episodes=len(args.val_seeds),
                       val_seed=args.val_seeds.start if args.val_seeds else DaggerConfig.val_seed,
                       val_front_ends=_names(args.val_front_ends, DEFAULT_FRONT_ENDS) if args.val_front_ends else None,
                       perception_device=args.device)
    _check(cfg)
    return cfg


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym policy dagger``."""
    import uno_gym  # noqa: F401  (registers the environments)

    cfg = config_from_args(args)
    out = args.out or Path("runs") / "dagger" / cfg.env_id.split("/")[-1] / f"seed{cfg.seed}"
    path = train_dagger(cfg, out, progress=args.progress, resume=args.resume, command=command_line())
    print(f"policy: {path}")
    print(json.dumps(json.loads((Path(out) / "manifest.json").read_text())["validation"], indent=2))
    return 0
