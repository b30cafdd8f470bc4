"""Shared option builders and parsers of the uno-gym commands: one spelling, one parser and one help text per
concept (an environment, episode seeds, input weights, an output folder, frame sizes, resuming).

Every command's ``add_arguments`` builds its common options here, and ``FLAGS`` is the vocabulary every flag of
every command must come from (tests/test_cli.py holds it). Cheap to import: nothing here imports torch,
Stable-Baselines3, MuJoCo or Gymnasium at module level.
"""

from __future__ import annotations

import argparse
import re
import shutil
from pathlib import Path

PLUGIN_HELP = ("comma-separated modules to import first, in this process and every worker; they register front-ends "
               "and degradations (uno_gym.register_front_end / register_degradation)")

FLAGS: dict[str, str] = {
    # the options built below, shared by many commands
    "--seeds": "episode seeds A-B (inclusive)",
    "--seed": "one random seed",
    "--seed-runs": "evaluations of the same recipe's other training seeds (a perception report's spread)",
    "--frame-width": "camera frame width in pixels",
    "--frame-height": "camera frame height in pixels",
    "--weights": "input perception weights directory",
    "--out": "output folder",
    "--resume": "resume an interrupted run (on by default)",
    "--plugins": "plugin modules to import first",
    # one concept each, possibly in several commands
    "--conditions": "conditions (comma-separated)",
    "--condition": "one condition",
    "--severity": "corruption severity",
    "--front-ends": "front-ends (comma-separated)",
    "--front-end": "one front-end",
    "--data": "perception dataset directory",
    "--workers": "worker processes",
    "--threads": "torch CPU threads",
    "--device": "torch device",
    "--readme": "README whose generated block is rewritten",
    "--protocol": "protocol file",
    "--policy": "policy zip to evaluate",
    "--init-policy": "policy zip to start training from",
    "--progress": "progress bars",
    "--stride": "keep every N-th frame",
    "--net-width": "segmentation network width (channels)",
    "--tempnet-width": "TempNet width",
    "--fusenet-width": "FuseNet width",
    "--ssma-width": "SSMA width",
    "--semantic-size": "side of the semantic map",
    "--learning-rate": "learning rate",
    "--batch-size": "minibatch size",
    "--epochs": "training epochs",
    "--tempnet-epochs": "TempNet training epochs",
    "--class-weighting": "segmentation loss class weights",
    "--max-train-frames": "cap on training frames",
    "--max-frames": "cap on frames per condition",
    "--patches": "patch sizes of the region front-ends' local statistics",
    "--frames": "frames in a dataset split",
    "--chunk-frames": "frames per HDF5 chunk",
    "--scene-frames": "frames per scene",
    "--split": "dataset split",
    # the study
    "--backend": "where study workers run",
    "--ray-address": "Ray cluster address",
    "--video": "side-by-side episode GIF",
    "--perception-backend": "how learned front-ends run",
    "--reference": "reference run of a protocol",
    "--make-reference": "run a protocol's reference",
    "--block": "README block name",
    "--a": "front-end compared against the others",
    "--n-boot": "bootstrap resamples",
    "--link-candidates": "candidate link powers",
    # policies
    "--timesteps": "total environment steps",
    "--n-envs": "parallel environments",
    "--vec-env": "vector environment kind",
    "--n-steps": "PPO rollout length",
    "--n-epochs": "PPO epochs per rollout",
    "--augment-strength": "perception-noise strength",
    "--checkpoint-freq": "checkpoint interval",
    "--bc-steps": "behaviour-cloning demonstration steps",
    "--bc-epochs": "behaviour-cloning epochs",
    "--iterations": "DAgger iterations",
    "--steps-per-iteration": "DAgger labelled steps per iteration",
    "--beta0": "DAgger expert probability at first",
    "--beta-decay": "DAgger expert probability decay",
    "--action-noise": "noise on executed actions",
    "--val-seeds": "validation episode seeds A-B",
    "--val-front-ends": "front-ends to validate",
}
"""The vocabulary of flags: flag -> the one concept it names. A flag of a command outside it (or a second flag for a
concept already here) fails tests/test_cli.py; ``--no-X`` of a boolean ``--X`` and ``-h/--help`` come with them."""

REFUSED: dict[str, str] = {
    "--frame-size": "--frame-width / --frame-height", "--width": "--frame-width or --net-width",
    "--height": "--frame-height", "--size": "--frame-width / --frame-height", "--weights-dir": "--weights",
    "--output": "--out", "--output-dir": "--out", "--out-dir": "--out", "--seed-range": "--seeds",
    "--episodes": "--seeds A-B", "--continue": "--resume", "--lr": "--learning-rate", "--env": "the ENV argument",
}
"""Other spellings of the concepts above, never to be a flag: spelling -> the flag to use."""

_MARKUP = re.compile(r"\*\*|`+")


def plain(text: str | None) -> str:
    """``text`` without reStructuredText / Markdown markup (backticks, ``**``): how docstrings become help."""
    return _MARKUP.sub("", text or "")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help that names a default only where it means something: not for ``None``, a plain switch, or a help text
    that already speaks of its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.default is None or action.default is argparse.SUPPRESS or "default" in text
                or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))):
            return text
        return super()._get_help_string(action)


# ---------------------------------------------------------------------- parsers
def comma_list(value: str | None, all_values: tuple[str, ...]) -> tuple[str, ...]:
    """A CLI list: ``"all"`` is ``all_values``, else the comma-separated names (blanks dropped, order kept)."""
    if value is None or value.strip() == "all":
        return tuple(all_values)
    return tuple(v.strip() for v in value.split(",") if v.strip())


def seed_range(text: str) -> range:
    """The command-line form of the one parser of episode seeds (``catalog.parse_seeds``): ``A-B`` (inclusive) or
    ``A`` as a range (ArgumentTypeError if malformed)."""
    from uno_gym import catalog

    try:
        return catalog.parse_seeds(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def seed_range_or_none(text: str) -> range:
    """``seed_range``, or the empty range for ``none``."""
    return range(0) if str(text).strip().lower() == "none" else seed_range(text)


def seeds_text(seeds: range) -> str:
    """``range`` -> ``"A-B"`` (the inverse of ``seed_range``; ``catalog.seeds_text``), for defaults and help."""
    from uno_gym import catalog

    return catalog.seeds_text(seeds)


def env_id(text: str) -> str:
    """An environment argument: a Gymnasium id or a family name (``Drive``, ``navigate``) -> the full id."""
    from uno_gym import catalog

    try:
        return catalog.env_entry(text).id
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def new_weights_folder(weights: str | Path | None, out: str | Path, env: str) -> Path:
    """``--weights DIR --out DIR`` of the commands that update weights: copy the input weights (default: the
    shipped ones of ``env``) into the new folder ``out`` and return it; the update is then written there.
    ``out`` equal to the input updates it in place (only when the user names that folder)."""
    from uno_gym.perception.weights import shipped_dir

    src = Path(weights) if weights else shipped_dir(env)
    out = Path(out)
    if not src.is_dir():
        raise ValueError(f"--weights {src}: no such weights directory")
    if out.resolve() != src.resolve():
        shutil.copytree(src, out, dirs_exist_ok=True)
    return out


# ---------------------------------------------------------------------- builders
def add_env(p: argparse.ArgumentParser, help: str = "environment: an id such as uno_gym/Drive-v0, or its family "
            "Drive / Navigate") -> None:
    """The positional ``env_id`` (``args.env_id`` is always the full id)."""
    p.add_argument("env_id", type=env_id, metavar="ENV", help=help)


def add_seeds(p: argparse.ArgumentParser, default: range, help: str = "episode seeds A-B (inclusive)", *,
              flag: str = "--seeds", none: bool = False) -> None:
    """``--seeds A-B`` (``args.seeds``: a range; ``flag="--val-seeds"`` for another set); ``none=True`` also takes
    ``none`` (the empty range)."""
    p.add_argument(flag, type=seed_range_or_none if none else seed_range, default=seeds_text(default), metavar="A-B",
                   help=help)


def add_weights(p: argparse.ArgumentParser, help: str = "perception weights directory (default: the shipped ones)",
                ) -> None:
    """``--weights DIR``, the input weights (``None``: the shipped weights of the environment)."""
    p.add_argument("--weights", default=None, metavar="DIR", help=help)


def add_out(p: argparse.ArgumentParser, help: str, **kwargs) -> None:
    """``--out DIR``, the output folder (``kwargs``: ``default``, ``required``, ``type`` as the command needs)."""
    p.add_argument("--out", metavar=kwargs.pop("metavar", "DIR"), help=help, **kwargs)


def add_frames(p: argparse.ArgumentParser, default: int | None = None) -> None:
    """``--frame-width`` / ``--frame-height`` in pixels (``args.width`` / ``args.height``; ``None``: the
    environment's default)."""
    unset = " (environment default if unset)" if default is None else ""
    for side in ("width", "height"):
        p.add_argument(f"--frame-{side}", dest=side, metavar="PIXELS", type=int, default=default,
                       help=f"camera frame {side} in pixels{unset}")


def add_resume(p: argparse.ArgumentParser, help: str) -> None:
    """``--resume`` / ``--no-resume``, on by default."""
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True, help=help)
