"""Train a PPO driving/navigation policy on semantic maps (oracle + perception noise by default), resumable.

Writes OUT/policy.zip, OUT/manifest.json (with the policy's sha256), checkpoints in OUT/checkpoints
(``bc_policy.zip`` after the behaviour-cloning warm start, ``ppo_<steps>_steps.zip`` during PPO) and
TensorBoard logs in OUT/tb. A rerun resumes from the latest PPO checkpoint, else from the warm start.
Training episodes draw their fog from the in-distribution levels (0 and 50); the same policy is later
evaluated with every perception front-end (see ``uno_gym.agents.policy.augment`` for why).

Checkpoints are Stable-Baselines3 zips, which unpickle code when loaded: resume only from run
directories you trust.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import re
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from uno_gym.catalog import ORACLE, TRAIN_FOGS
from uno_gym.options import add_env, add_frames, add_out, add_resume
from uno_gym.perception.frontend import check_device
from uno_gym.provenance import command_line, replace_atomic, sha256_file, versions, write_json_atomic
from uno_gym.wrappers import PerceptionObservation, check_front_end_name

from .augment import PerceptionNoise
from .config import PolicyConfig, config_for
from .load import load_policy

__all__ = ["FogChoice", "add_arguments", "latest_checkpoint", "load_policy", "make_env_fn", "run", "train_policy"]

CHECKPOINT_PREFIX = "ppo"
BC_CHECKPOINT = "bc_policy.zip"
"""The warm-start checkpoint in OUT/checkpoints (its loss statistics beside it in ``bc_policy.json``)."""
VEC_ENV_KINDS = ("auto", "dummy", "subproc")


class FogChoice(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Draw each episode's fog from ``fogs`` (reset option ``fog``), from a generator seeded by the reset seed.

    An explicit ``options["fog"]`` wins.
    """

    def __init__(self, env: gym.Env, fogs: Sequence[float] = TRAIN_FOGS) -> None:
        if len(fogs) == 0:
            raise ValueError("fogs must not be empty")
        gym.utils.RecordConstructorArgs.__init__(self, fogs=tuple(fogs))
        gym.Wrapper.__init__(self, env)
        self.fogs = tuple(float(f) for f in fogs)
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([int(seed) % 2**63, 0xF06])
        options = dict(options or {})
        options.setdefault("fog", self.fogs[int(self._rng.integers(len(self.fogs)))])
        return self.env.reset(seed=seed, options=options)


def _accepts_kwarg(env_id: str, name: str) -> bool:
    """Whether the environment class behind ``env_id`` (or one of its bases) takes keyword ``name``."""
    entry = gym.spec(env_id).entry_point
    if isinstance(entry, str):
        module, _, attr = entry.partition(":")
        entry = getattr(__import__(module, fromlist=[attr]), attr)
    for cls in getattr(entry, "__mro__", ()):
        init = cls.__dict__.get("__init__")
        if init is not None and name in inspect.signature(init).parameters:
            return True
    return False


def make_env_fn(cfg: PolicyConfig, front_end: str, rank: int, torch_threads: int | None = None
                ) -> Callable[[], gym.Env]:
    """Factory for environment ``rank``: make -> random fog -> perception -> (noise if oracle) -> Monitor.

    ``torch_threads``: if set, the factory first calls ``torch.set_num_threads`` with it (subprocess workers use
    1: a learned front-end in each of n workers at torch's default thread count oversubscribes the cores).
    """

    def _make() -> gym.Env:
        if torch_threads is not None:
            import torch

            torch.set_num_threads(int(torch_threads))
        from stable_baselines3.common.monitor import Monitor

        import uno_gym  # noqa: F401  (registers the ids in subprocesses)

        kwargs = dict(cfg.env_kwargs)
        if front_end == ORACLE and "render_rgbd" not in kwargs and _accepts_kwarg(cfg.env_id, "render_rgbd"):
            kwargs["render_rgbd"] = False  # the oracle reads segmentation only: skip rendering RGB-D
        env = gym.make(cfg.env_id, **kwargs)
        env = FogChoice(env, cfg.train_fogs)
        env = PerceptionObservation(env, front_end, size=(cfg.semantic_size, cfg.semantic_size))
        if front_end == ORACLE and cfg.augment_strength > 0:
            env = PerceptionNoise(env, cfg.augment_strength)
        return Monitor(env)

    return _make


def _make_vec_env(cfg: PolicyConfig, front_end: str):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kind = cfg.vec_env if cfg.vec_env != "auto" else ("subproc" if cfg.n_envs > 1 else "dummy")
    if kind == "dummy":
        return DummyVecEnv([make_env_fn(cfg, front_end, i) for i in range(cfg.n_envs)])
    if kind == "subproc":
        # Build one environment here first: bad kwargs or an unfit front-end then raise a clear ValueError in this
        # process instead of killing a worker.
        make_env_fn(cfg, front_end, 0)().close()
        return SubprocVecEnv([make_env_fn(cfg, front_end, i, torch_threads=1) for i in range(cfg.n_envs)])
    raise ValueError(f"vec_env must be one of {', '.join(VEC_ENV_KINDS)}, got {cfg.vec_env!r}")


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The checkpoint in ``OUT/checkpoints`` with the most timesteps, or ``None``."""
    found = []
    for p in (Path(out_dir) / "checkpoints").glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        m = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found)[1] if found else None


def _progress_callback(total: int):
    """A tqdm progress bar as an SB3 callback (SB3's own needs ``rich``, which may be missing)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class TqdmCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step", desc="train-policy",
                            dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return TqdmCallback()


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)) \
        and math.isfinite(float(value))


def validate_config(cfg: PolicyConfig) -> None:
    """ValueError, naming the valid values, for any field of ``cfg`` that training cannot use."""
    if not isinstance(cfg.env_id, str) or cfg.env_id not in gym.registry:
        raise ValueError(f"unknown environment id {cfg.env_id!r}; registered uno-gym ids: "
                         f"{', '.join(k for k in gym.registry if k.startswith('uno_gym/'))}")
    for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "checkpoint_freq", "semantic_size",
                 "cnn_dim", "state_dim"):
        value = getattr(cfg, name)
        if not _is_int(value) or value < 1:
            raise ValueError(f"{name} must be a positive integer (1, 2, ...), got {value!r}")
    for name in ("bc_steps", "bc_epochs", "seed"):
        value = getattr(cfg, name)
        if not _is_int(value) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer (0, 1, ...), got {value!r}")
    if cfg.bc_steps > 0 and cfg.bc_epochs < 1:
        raise ValueError(f"bc_epochs must be at least 1 when bc_steps > 0, got {cfg.bc_epochs!r}")
    if cfg.features_dim is not None and (not _is_int(cfg.features_dim) or cfg.features_dim < 1):
        raise ValueError(f"features_dim must be None or a positive integer, got {cfg.features_dim!r}")
    positive = ("learning_rate", "clip_range", "max_grad_norm")
    non_negative = ("augment_strength", "bc_noise", "ent_coef", "vf_coef")
    unit = ("gamma", "gae_lambda")
    for name in (*positive, *non_negative, *unit):
        value = getattr(cfg, name)
        if not _is_real(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
        if name in positive and not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
        if name in non_negative and value < 0:
            raise ValueError(f"{name} must be >= 0, got {value!r}")
        if name in unit and not 0 <= value <= 1:
            raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    if cfg.vec_env not in VEC_ENV_KINDS:
        raise ValueError(f"vec_env must be one of {', '.join(VEC_ENV_KINDS)}, got {cfg.vec_env!r}")
    if not isinstance(cfg.env_kwargs, dict):
        raise ValueError(f"env_kwargs must be a dict of gym.make keyword arguments, got {type(cfg.env_kwargs).__name__}")
    if not cfg.net_arch or not all(_is_int(v) and v >= 1 for v in cfg.net_arch):
        raise ValueError(f"net_arch must be a non-empty sequence of positive layer widths, got {cfg.net_arch!r}")
    if not cfg.train_fogs:
        raise ValueError("train_fogs must not be empty; valid fog levels are 0..100 (in distribution: 0 and 50)")
    bad = [f for f in cfg.train_fogs if not _is_real(f) or not 0 <= float(f) <= 100]
    if bad:
        raise ValueError(f"train_fogs must lie in 0..100, got {bad}")
    check_device(cfg.device)



def _stats(model) -> dict[str, Any]:
    eps = list(model.ep_info_buffer or [])
    succ = list(model.ep_success_buffer or [])
    return {
        "episodes_in_window": len(eps),
        "mean_episode_return": float(np.mean([e["r"] for e in eps])) if eps else None,
        "mean_episode_length": float(np.mean([e["l"] for e in eps])) if eps else None,
        "success_rate": float(np.mean(succ)) if succ else None,
    }


def _load_checkpoint(path: Path, venv, cfg: PolicyConfig, tb_dir: Path):
    """``PPO.load`` of a checkpoint (an SB3 zip: loading unpickles code, so only trusted run directories).

    A damaged or incompatible checkpoint raises ``ValueError`` naming it.
    """
    import zipfile

    from stable_baselines3 import PPO

    try:
        return PPO.load(path, env=venv, device=cfg.device, tensorboard_log=str(tb_dir))
    except (zipfile.BadZipFile, EOFError, KeyError, ValueError) as err:
        raise ValueError(f"cannot resume from checkpoint {path} (damaged, or saved for other settings): {err}; "
                         "delete it or pass --no-resume") from err


def _save_atomic(model, path: Path) -> None:
    """Save ``model`` to ``path`` through a temporary file, so a crash never leaves a half-written zip."""
    replace_atomic(model.save, path)


def _warm_start(model, cfg: PolicyConfig, progress: bool) -> dict[str, Any]:
    """Behaviour-clone the autopilot into ``model`` on oracle maps (+ perception noise) before PPO."""
    from .bc import behavior_clone, collect_demonstrations

    env = make_env_fn(cfg, ORACLE, 0)()
    try:
        obs, actions = collect_demonstrations(env, cfg.bc_steps, cfg.bc_noise, cfg.seed + 7919, progress)
    finally:
        env.close()
    return behavior_clone(model, obs, actions, epochs=cfg.bc_epochs, seed=cfg.seed, progress=progress)


def train_policy(cfg: PolicyConfig, out_dir: str | Path, front_end: str = ORACLE, progress: bool = True,
                 resume: bool = True, command: str | Sequence[str] | None = None) -> Path:
    """Train (or resume) a PPO policy with ``cfg``; return the path of ``OUT/policy.zip``.

    With ``resume`` and a checkpoint in ``OUT/checkpoints``, the latest is loaded and training continues up to
    ``cfg.timesteps`` total steps (the loaded model keeps its own PPO hyperparameters); with no PPO checkpoint
    but a finished warm start (``bc_policy.zip``), PPO starts from it without cloning again. Checkpoints are
    SB3 zips (they unpickle code on load): resume only from directories you trust. Bad settings, an unknown
    front-end or an ``out_dir`` that is a file raise ``ValueError``.
    """
    check_front_end_name(front_end)
    validate_config(cfg)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {out} is a file; pass a directory (created if missing)")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.utils import set_random_seed

    from .model import new_ppo

    ckpt_dir, tb_dir = out / "checkpoints", out / "tb"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    set_random_seed(cfg.seed)
    venv = _make_vec_env(cfg, front_end)
    start = time.time()
    try:
        ckpt = latest_checkpoint(out) if resume else None
        bc_file, bc_json = ckpt_dir / BC_CHECKPOINT, ckpt_dir / "bc_policy.json"
        bc_resume = ckpt is None and resume and cfg.bc_steps > 0 and bc_file.is_file()
        bc_stats = json.loads(bc_json.read_text()) if (ckpt is not None or bc_resume) and bc_json.is_file() else None
        if ckpt is not None:
            model = _load_checkpoint(ckpt, venv, cfg, tb_dir)
            model._last_obs = None  # fresh environments: force a reset before the first rollout
            venv.seed(cfg.seed + model.num_timesteps)  # new episodes rather than a replay of the first ones
        elif bc_resume:  # crashed after the warm start, before the first PPO checkpoint: keep the cloning
            model = _load_checkpoint(bc_file, venv, cfg, tb_dir)
            model._last_obs = None
            venv.seed(cfg.seed)
        else:
            model = new_ppo(venv, cfg, tensorboard_log=str(tb_dir))
        if ckpt is None and not bc_resume and cfg.bc_steps > 0:
            bc_stats = _warm_start(model, cfg, progress)
            _save_atomic(model, bc_file)
            write_json_atomic(bc_json, bc_stats, newline=True)
        resumed_from = ckpt if ckpt is not None else bc_file if bc_resume else None
        start_steps = int(model.num_timesteps)
        remaining = int(cfg.timesteps) - start_steps
        if remaining > 0:
            callbacks = [CheckpointCallback(max(cfg.checkpoint_freq // cfg.n_envs, 1), str(ckpt_dir),
                                            name_prefix=CHECKPOINT_PREFIX)]
            if progress:
                callbacks.append(_progress_callback(int(cfg.timesteps)))
            model.learn(remaining, callback=CallbackList(callbacks), tb_log_name="ppo",
                        reset_num_timesteps=ckpt is None)
            model.save(ckpt_dir / f"{CHECKPOINT_PREFIX}_{model.num_timesteps}_steps.zip")
        policy_path = out / "policy.zip"
        _save_atomic(model, policy_path)
        manifest = {
            "command": command if command is None or isinstance(command, str) else shlex.join(command),
            "python_executable": sys.executable,
            "env_id": cfg.env_id,
            "front_end": front_end,
            "seed": cfg.seed,
            "config": cfg.to_dict(),
            "timesteps_requested": int(cfg.timesteps),
            "timesteps_done": int(model.num_timesteps),
            "resumed_from": str(resumed_from) if resumed_from is not None else None,
            "timesteps_this_run": int(model.num_timesteps) - start_steps,
            "wall_time_s": round(time.time() - start, 2),
            "final_stats_last_100_episodes": _stats(model),
            "behaviour_cloning": bc_stats,
            "versions": versions(),
            "sha256": {policy_path.name: sha256_file(policy_path)},
        }
        write_json_atomic(out / "manifest.json", manifest, newline=True)
    finally:
        venv.close()
    return policy_path


# ---------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym policy train``; unset options take the per-environment config defaults."""
    add_env(parser)
    parser.add_argument("--front-end", default=ORACLE, help="perception front-end (oracle trains with perception noise)")
    parser.add_argument("--timesteps", type=int, default=None, help="total environment steps (config default if unset)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    add_out(parser, "run directory (default runs/policy/ENV/FRONT_END/seedS)", type=Path, default=None)
    parser.add_argument("--n-envs", type=int, default=None, help="parallel environments")
    parser.add_argument("--vec-env", choices=VEC_ENV_KINDS, default=None, help="vector env kind")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per environment")
    parser.add_argument("--batch-size", type=int, default=None, help="PPO minibatch size")
    parser.add_argument("--n-epochs", type=int, default=None, help="PPO epochs per rollout")
    parser.add_argument("--learning-rate", type=float, default=None, help="Adam learning rate")
    parser.add_argument("--augment-strength", type=float, default=None, help="perception-noise strength (oracle only)")
    parser.add_argument("--checkpoint-freq", type=int, default=None, help="checkpoint every N total steps")
    parser.add_argument("--semantic-size", type=int, default=None, help="side of the semantic map")
    parser.add_argument("--bc-steps", type=int, default=None, help="autopilot demonstration steps for the warm start")
    parser.add_argument("--bc-epochs", type=int, default=None, help="behaviour-cloning epochs")
    add_frames(parser)
    add_resume(parser, "continue from the latest checkpoint in OUT/checkpoints")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")


_CLI_FIELDS = ("timesteps", "n_envs", "vec_env", "n_steps", "batch_size", "n_epochs", "learning_rate", "augment_strength",
               "checkpoint_freq", "semantic_size", "bc_steps", "bc_epochs")


def config_from_args(args: argparse.Namespace) -> PolicyConfig:
    """The ``PolicyConfig`` for parsed CLI arguments."""
    overrides: dict[str, Any] = {k: getattr(args, k) for k in _CLI_FIELDS if getattr(args, k) is not None}
    env_kwargs = {k: getattr(args, k) for k in ("width", "height") if getattr(args, k) is not None}
    if env_kwargs:
        overrides["env_kwargs"] = env_kwargs
    return config_for(args.env_id, seed=args.seed, **overrides)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym policy train``."""
    import uno_gym  # noqa: F401  (registers the environments)

    check_front_end_name(args.front_end)
    cfg = config_from_args(args)
    out = args.out or Path("runs") / "policy" / cfg.env_id.replace("/", "_") / args.front_end / f"seed{cfg.seed}"
    path = train_policy(cfg, out, front_end=args.front_end, progress=args.progress, resume=args.resume,
                        command=command_line())
    print(f"policy: {path}")
    return 0
