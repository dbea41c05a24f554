"""The skeleton stage: curve skeleton, joints, motion-based splitting, skinning decomposition, skeletal motion.

The stage's entry points, importable from the package (``from transfer4d.skeleton import skeletonize``);
loaded on first use, so that importing one module of the package does not load the whole stage.
"""

from __future__ import annotations

from transfer4d._entry_points import lazy_attributes

_ENTRY_POINTS = {
    "SkeletonSettings": "transfer4d.skeleton.skeleton",
    "skeletonize": "transfer4d.skeleton.skeleton",
    "save_skeleton": "transfer4d.skeleton.skeleton",
    "load_motion_skeleton": "transfer4d.skeleton.skeleton",
}

__all__ = sorted(_ENTRY_POINTS)
__getattr__ = lazy_attributes(__name__, _ENTRY_POINTS)
