"""Where the project's committed data lives, in a checkout and in an installed copy alike.

Protocols name their files as ``docs/...`` paths (``docs/protocols/v1.md``, ``docs/results/protocol/v1/Drive-v0``).
In a checkout (or an editable install) those are the checkout's ``docs/`` folder; a regular install ships the parts
``uno-gym benchmark`` needs as the data package ``uno_gym/docs`` (``pyproject.toml``). ``docs_path`` maps such a path
onto whichever is present, so the benchmark runs from any folder.
"""

from __future__ import annotations

from pathlib import Path

DOCS = "docs"
"""The first part of every project-data path a protocol or result records."""


def docs_root() -> Path:
    """The installed copy's ``uno_gym/docs`` when present, else the checkout's ``docs/`` beside the package."""
    pkg = Path(__file__).resolve().parent
    installed = pkg / DOCS
    return installed if installed.is_dir() else pkg.parent / DOCS


def docs_path(path: str | Path) -> Path:
    """``path`` with a leading ``docs/`` resolved against ``docs_root()``; any other path unchanged."""
    p = Path(path)
    if not p.is_absolute() and p.parts[:1] == (DOCS,):
        return docs_root().joinpath(*p.parts[1:])
    return p


def recorded_path(path: str | Path) -> str:
    """How a result records ``path``: ``docs/...`` when it lies under ``docs_root()`` (so the record means the same on
    every machine), else the path as given."""
    p = Path(path)
    try:
        rel = p.resolve().relative_to(docs_root().resolve())
    except ValueError:
        return str(path)
    return Path(DOCS, rel).as_posix()
