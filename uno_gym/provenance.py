"""Provenance helpers used by every job that writes results: hashes, atomic writes, library versions.

One implementation each, so a policy manifest, a perception manifest and a study's results record the same
things the same way.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (read in blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def short_file_hash(path: str | Path) -> str:
    """The first 16 hex digits of a file's SHA-256 (identifies a policy in a study's config)."""
    return sha256_file(path)[:16]


def config_hash(config: dict) -> str:
    """Stable short hash of a JSON-able config."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def source_root() -> Path:
    """The project's source root: the folder above the imported ``uno_gym`` package (the checkout whose code runs,
    which is not necessarily the working directory)."""
    return Path(__file__).resolve().parents[1]  # this file lies in the uno_gym package


def git_output(root: str | Path, *args: str, strip: bool = True) -> str | None:
    """``git -C root ARGS``'s stdout (``strip``: without surrounding whitespace), or None when git is missing,
    ``root`` is no repository or the command fails (non-zero exit)."""
    try:
        res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    if res.returncode != 0:
        return None
    return res.stdout.strip() if strip else res.stdout


GIT_DIRTY_LISTED = 20
"""How many uncommitted paths ``git_state`` lists."""


def git_dirty_paths(root: str | Path, exclude: Sequence[str | Path] = ()) -> list[str] | None:
    """Every path ``git status --porcelain`` reports under ``root``'s repository (modified, staged, deleted and
    untracked files, relative to the repository's top), less those under a folder of ``exclude``; None without git
    or a repository."""
    top = git_output(root, "rev-parse", "--show-toplevel")
    raw = None if top is None else git_output(root, "status", "--porcelain", "-z", "--untracked-files=all",
                                          strip=False)
    if top is None or raw is None:
        return None
    skip = [Path(e).resolve() for e in exclude]
    top_path, out = Path(top).resolve(), []
    entries = raw.split("\0")
    i = 0
    while i < len(entries):
        entry = entries[i]
        i += 1
        if len(entry) < 4:
            continue
        if entry[0] in "RC":  # a rename or copy: the source path follows
            i += 1
        path = entry[3:]
        full = top_path / path
        if not any(full == s or full.is_relative_to(s) for s in skip):
            out.append(path)
    return out


def git_state(root: str | Path, exclude: Sequence[str | Path] = ()) -> dict[str, Any]:
    """The code a run ran: ``{"commit": HEAD's 40-hex hash, "clean": no uncommitted change, "dirty": the first
    GIT_DIRTY_LISTED uncommitted paths}`` of the git checkout at ``root`` (``source_root()`` for the project's code).
    Untracked files count as dirty; paths under a folder of ``exclude`` (the run's own output) do not. Without git or
    a repository: ``commit`` and ``clean`` None, never an exception."""
    commit = git_output(root, "rev-parse", "--verify", "--quiet", "HEAD")
    dirty = git_dirty_paths(root, exclude) if commit else None
    if not commit or dirty is None:
        return {"commit": None, "clean": None, "dirty": []}
    return {"commit": commit, "clean": not dirty, "dirty": dirty[:GIT_DIRTY_LISTED]}


def command_line(argv: Sequence[str] | None = None, prog: str = "uno-gym") -> str:
    """The command that wrote a result, as manifests and results record it: ``uno-gym <group> <cmd> ...``, the
    arguments shell-quoted. ``argv`` defaults to this process's arguments (``sys.argv[1:]``); a script passes its own
    ``prog`` (e.g. ``"python benchmarks/fuzz.py"``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    return f"{prog} {shlex.join(args)}" if args else prog


def write_json_atomic(path: str | Path, data: Any, *, indent: int | None = 2, sort_keys: bool = False,
                      newline: bool = False, default: Callable[[Any], Any] | None = None,
                      allow_nan: bool = True) -> None:
    """Write JSON via a temporary file and ``os.replace``: readers never see a half-written file. Every JSON file
    the project writes goes through here; the keywords are ``json.dump``'s (``indent`` 2 by default), and
    ``newline`` ends the file with one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=indent, sort_keys=sort_keys, default=default, allow_nan=allow_nan)
            if newline:
                f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def replace_atomic(write: Any, path: str | Path, suffix: str = ".partial") -> None:
    """Call ``write(tmp_path)`` then move the result onto ``path`` (a crash never leaves a half-written file).

    ``suffix`` goes before the extension, since some writers (SB3's ``save``) insist on theirs.
    """
    path = Path(path)
    tmp = path.with_name(path.stem + suffix + path.suffix)
    write(tmp)
    os.replace(tmp, path)


def versions() -> dict[str, str]:
    """The versions that decide a run's numbers (recorded in every manifest)."""
    import gymnasium
    import numpy as np
    import stable_baselines3
    import torch

    from uno_gym.catalog import VERSION

    return {"python": platform.python_version(), "uno_gym": VERSION, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__}


VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
                "avx512_bf16", "amx_tile", "amx_bf16", "asimd", "sve", "sve2")
"""CPU features that change which float kernels torch, oneDNN and ONNX Runtime pick (x86 and ARM names)."""


def cpu() -> dict[str, Any]:
    """The CPU model and its vector features (from /proc/cpuinfo where there is one), torch's kernel level."""
    import torch

    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "cpu model") and model in ("", platform.machine(), platform.processor()):
                    model = value.strip()
                elif key in ("flags", "features") and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return {"model": model, "machine": platform.machine(), "vector_flags": [f for f in VECTOR_FLAGS if f in flags],
            "torch_capability": torch.backends.cpu.get_cpu_capability(),
            "onednn": bool(torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled)}


def environment(backend: str | None = None, threads: int | None = None) -> dict[str, Any]:
    """What decides a perception result's floats: library versions (torch, onnxruntime, mujoco, numpy, gymnasium
    and the rest of ``versions``), the CPU and its vector flags, the resolved perception backend and the thread
    count (torch's current one unless given). Recorded with every study and perception evaluation."""
    import torch

    out = dict(versions())
    for package in ("onnxruntime", "mujoco"):
        try:
            out[package] = __import__(package).__version__
        except ImportError:
            out[package] = None
    return {"versions": out, "cpu": cpu(), "perception_backend": backend,
            "threads": int(torch.get_num_threads() if threads is None else threads)}


ENVIRONMENT_KEYS = ("versions", "cpu", "perception_backend", "threads")
"""The parts of ``environment()`` a resumed run must match."""


def environment_differences(recorded: dict | None, current: dict) -> list[str]:
    """Human-readable differences between a recorded ``environment()`` and the current one ("key: a -> b");
    empty when they agree. A record without an environment (older runs) differs in every key."""
    if not recorded:
        return ["the run recorded no environment (versions, CPU, backend, threads)"]

    def flat(d: dict, prefix: str = "") -> dict[str, Any]:
        items: dict[str, Any] = {}
        for k, v in d.items():
            items.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return items

    a = flat({k: recorded.get(k) for k in ENVIRONMENT_KEYS})
    b = flat({k: current.get(k) for k in ENVIRONMENT_KEYS})
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def environment_lines(env: dict) -> list[str]:
    """A recorded ``provenance.environment()`` as Markdown bullets: versions, CPU and its vector flags, the
    resolved perception backend, threads (what another machine must match to reproduce the episodes)."""
    versions = ", ".join(f"{k} {v}" for k, v in (env.get("versions") or {}).items())
    cpu = env.get("cpu") or {}
    return [f"- versions: {versions}",
            f"- CPU: {cpu.get('model')} ({cpu.get('machine')}); vector flags: {' '.join(cpu.get('vector_flags') or [])}; "
            f"torch kernels: {cpu.get('torch_capability')}; oneDNN: {cpu.get('onednn')}",
            f"- perception backend: {env.get('perception_backend')}; threads: {env.get('threads')}"]
