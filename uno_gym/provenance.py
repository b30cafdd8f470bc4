"""Provenance helpers used by every job that writes results: hashes, atomic writes, library versions.

One implementation each, so a policy manifest, a perception manifest and a study's results record the same
things the same way.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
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


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON (indent 2) via a temporary file and ``os.replace``: readers never see a half-written file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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

    import uno_gym

    return {"python": platform.python_version(), "uno_gym": uno_gym.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__}
