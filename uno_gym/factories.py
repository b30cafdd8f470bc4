"""Factories by name: a callable, or a ``"module:attr"`` string any process (forkserver or Ray worker) imports again,
so plugins, regions and front-ends are rebuilt without pickling closures. Imports no other project module."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def resolve_factory(factory: Callable[..., Any] | str) -> Callable[..., Any]:
    """A callable, or a ``"module:attr"`` string imported now (so any process can rebuild it by name)."""
    if callable(factory):
        return factory
    if isinstance(factory, str) and factory.count(":") == 1:
        module, attr = factory.split(":")
        try:
            obj = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot import factory {factory!r}: {err}") from err
        if callable(obj):
            return obj
    raise ValueError(f"factory must be a callable or a 'module:attr' string naming one, got {factory!r}")
