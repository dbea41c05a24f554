"""The skeleton stage: curve skeleton, joints, motion-based splitting, skinning decomposition, skeletal motion.

The stage's entry points, importable from the package (``from transfer4d.skeleton import skeletonize``);
loaded on first use, so that importing one module of the package does not load the whole stage.
"""

from __future__ import annotations

import importlib

# names of submodules (``track``, ``transfer``) are not entry points: importing the submodule binds the name to it

_ENTRY_POINTS = {
    "SkeletonSettings": "transfer4d.skeleton.skeleton",
    "skeletonize": "transfer4d.skeleton.skeleton",
    "save_skeleton": "transfer4d.skeleton.skeleton",
    "load_motion_skeleton": "transfer4d.skeleton.skeleton",
}

__all__ = sorted(_ENTRY_POINTS)


def __getattr__(name: str):
    if name in _ENTRY_POINTS:
        return getattr(importlib.import_module(_ENTRY_POINTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
