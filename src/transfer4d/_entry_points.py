"""Lazy package-level entry points: ``from transfer4d.track import run_track`` without loading the whole stage
when one of its modules is imported."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_attributes(package: str, entry_points: dict[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` that imports ``entry_points[name]`` (a module path) on first use of ``name``.

    Names of submodules cannot be entry points: importing the submodule binds the name to it."""

    def __getattr__(name: str):
        if name in entry_points:
            return getattr(importlib.import_module(entry_points[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
