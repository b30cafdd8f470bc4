"""Loading trained policies for inference.

Policies are Stable-Baselines3 zips. **Loading one unpickles Python objects (cloudpickle) from it, which can
run arbitrary code**: load only files you trust. Before loading, ``load_policy`` checks the file against the
``"sha256"`` map of the ``manifest.json`` beside it where one lists it (always for the shipped policies in
``uno_gym/agents/weights/``, which must have the record), so a damaged or swapped file is refused.
"""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path

from stable_baselines3 import PPO

from uno_gym import catalog
from uno_gym.catalog import shipped_policies_root
from uno_gym.perception.weights import verify_sha256

from . import features

# Policy zips pickle the features extractor by module path; the shipped ones were saved when it lived in
# ``uno_gym.agents.features``, so that name stays an alias of its new home.
sys.modules.setdefault("uno_gym.agents.features", features)

SHIPPED_POLICIES = shipped_policies_root()
"""Directory of the shipped policies (one folder per environment, each with policy.zip and manifest.json)."""


def _is_shipped(path: Path) -> bool:
    try:
        path.resolve().relative_to(SHIPPED_POLICIES)
    except ValueError:
        return False
    return True


def verify_policy_file(path: str | Path) -> None:
    """Check a policy zip against the sha256 record in the ``manifest.json`` beside it (ValueError on mismatch).

    Files without a manifest, or whose manifest has no ``sha256`` map, pass unless they are shipped ones.
    """
    path = Path(path)
    manifest_file = path.parent / "manifest.json"
    shipped = _is_shipped(path)
    manifest: dict = {}
    if manifest_file.is_file():
        try:
            manifest = json.loads(manifest_file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"corrupted manifest {manifest_file}: {err}") from err
        if not isinstance(manifest, dict):
            raise ValueError(f"corrupted manifest {manifest_file}: expected a JSON object")
    elif shipped:
        raise ValueError(f"shipped policy {path} has no manifest.json beside it; refusing to load it unverified")
    hashes = manifest.get("sha256")
    if shipped or (isinstance(hashes, dict) and path.name in hashes):
        verify_sha256(path.parent, manifest, [path.name], required=True)


def load_policy(path: str | Path, device: str = "cpu") -> PPO:
    """Load a PPO zip (``policy.zip`` or a checkpoint) without an environment; use ``.predict(obs, deterministic=True)``.

    ``path`` may also be a run directory holding ``policy.zip``, or an environment of the suite: its Gymnasium id
    (``"uno_gym/Drive-v0"``) or family (``"Drive"``), exactly as the catalogue spells it, for its shipped policy
    (``uno_gym.load_policy``). The zip is verified against the sha256 record of the ``manifest.json`` beside it
    (mandatory for the shipped policies) before it is opened; SB3 zips unpickle code on load, so only load files
    you trust. Missing, damaged or mismatching files raise ``ValueError``.
    """
    if isinstance(path, str) and (path in catalog.ENV_IDS or path in catalog.FAMILIES):
        path = catalog.env_entry(path).policy_file
    path = Path(path)
    if path.is_dir():
        path = path / "policy.zip"
    if not path.is_file():
        raise ValueError(f"no policy at {path}: pass a policy zip or a run directory holding policy.zip "
                         "(written by `uno-gym policy train`)")
    verify_policy_file(path)
    try:
        return PPO.load(path, device=device)
    except (zipfile.BadZipFile, EOFError, KeyError, ValueError) as err:
        raise ValueError(f"cannot load policy file {path} (damaged, or not an SB3 PPO zip): {err}") from err
