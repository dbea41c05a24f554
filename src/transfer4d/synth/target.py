"""Another member of a synthetic capture's family under the same motion: the truth for a bear→cow transfer.

The target gets the SAME local joint rotations as the source (creature frame) and its own bone lengths; its
root trajectory is the source's displacement from its rest root, scaled by the ratio of rest root heights.
It is placed with the source's ``camera_from_creature`` so both ground truths share the camera frame.
"""

from __future__ import annotations

import numpy as np

from transfer4d.errors import InputError
from transfer4d.records import GroundTruth
from transfer4d.synth.capture import animated_ground_truth


def target_ground_truth(
    source_gt: GroundTruth, *, preset: str, vertices: int = 20000, seed: int | None = None
):
    """(target creature, its GroundTruth in the source's camera frame)."""
    from transfer4d.synth.creatures import make_creature

    meta = source_gt.metadata
    if meta.get("source") != "synth" or not source_gt.has_skeleton:
        raise InputError(f"{meta.get('path', 'gt.npz')}: --target-of needs a capture made by `t4d synth`")
    seed = meta.get("seed", 0) if seed is None else seed
    target = make_creature(meta["family"], preset=preset, seed=seed, vertices=vertices)
    if target.joint_names != tuple(source_gt.joint_names):
        raise InputError(f"preset {preset!r} does not share the source's skeleton ({meta['family']})")
    M = np.asarray(meta["camera_from_creature"], dtype=np.float64)
    R, b = M[:3, :3], M[:3, 3]
    local_creature = R.T @ source_gt.local_rotations @ R
    root_src = (source_gt.root_translations - b) @ R  # back to the creature frame
    rest_root_src = (source_gt.rest_joint_positions[0] - b) @ R
    scale = target.rest_joint_positions[0, 1] / rest_root_src[1]
    root_tgt = target.rest_joint_positions[0] + (root_src - rest_root_src) * scale
    metadata = {
        **{k: v for k, v in meta.items() if k != "path"},
        "preset": target.preset,
        "target_of": meta.get("path", ""),
        "root_scale": float(scale),
        "vertices_requested": vertices,
    }
    return target, animated_ground_truth(target, local_creature, root_tgt, M, metadata)
