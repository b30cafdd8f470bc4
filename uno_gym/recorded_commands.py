"""The commands recorded in the project's JSON records (manifests, calibrations), found and split.

A record's command should be one a user can type today: ``uno-gym <group> <cmd> ...`` that today's parser accepts
(``uno_gym.cli.check_recorded_command`` parses it; nothing is run).
"""

from __future__ import annotations

import shlex
from typing import Any

__all__ = ["PROG", "as_typed_today", "recorded_commands", "split_command"]

PROG = "uno-gym"


def recorded_commands(record: Any, path: str = "") -> list[tuple[str, str]]:
    """Every ``(json path, command)`` in ``record``: each string, or string of a list, under a key containing
    "command" (``"data/commands[0]"``), in document order, at any depth."""
    found: list[tuple[str, str]] = []
    if isinstance(record, dict):
        for key, value in record.items():
            where = f"{path}/{key}" if path else str(key)
            if "command" in str(key).lower():
                if isinstance(value, str):
                    found.append((where, value))
                elif isinstance(value, list):
                    found.extend((f"{where}[{i}]", v) for i, v in enumerate(value) if isinstance(v, str))
            found.extend(recorded_commands(value, where))
    elif isinstance(record, list):
        for i, value in enumerate(record):
            found.extend(recorded_commands(value, f"{path}[{i}]"))
    return found


def split_command(command: str) -> tuple[list[str], list[str]]:
    """``command``'s tokens up to and including the one naming ``uno-gym``, and the arguments after it."""
    tokens = shlex.split(command)
    for i, token in enumerate(tokens):
        if token == PROG or token.endswith("/" + PROG):
            return tokens[:i + 1], tokens[i + 1:]
    raise ValueError(f"recorded command {command!r} does not run {PROG}")


def as_typed_today(command: str) -> list[str]:
    """The arguments after ``uno-gym`` in ``command``: any interpreter or path before it (``/venv/bin/python
    /venv/bin/uno-gym ...``) is dropped; ValueError when no token names ``uno-gym``."""
    return split_command(command)[1]
