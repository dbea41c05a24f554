"""Procedural articulated, skinned creatures with ground-truth skeletons.

``make_creature(family, preset=..., seed=..., vertices=...)`` builds a :class:`Creature` in the CREATURE
FRAME: right-handed, metres, +x forward (towards the head), +y up, +z the creature's right side, feet on y =
0, body roughly centred on x = z = 0, neutral standing rest pose (legs straight down; the biped in an A-pose).
Joint frames are axis-aligned at rest (see ``transfer4d.records``), so ``forward_kinematics`` with identity
local rotations and ``root_translations = rest_joint_positions[0]`` reproduces the rest pose.

Families (joint names and topology identical for all presets of a family):

- ``quadruped`` (28 joints) presets ``bear`` (default), ``cow``, ``dog``, ``horse``
- ``biped`` (23 joints) presets ``human`` (default), ``child``, ``stocky``
- ``hexapod`` (30 joints, six-legged bug scaled up to ~0.7 m long) presets ``ant`` (default), ``beetle``

``seed = 0`` gives the preset's nominal proportions; any other seed multiplies every proportion by an
independent factor in [0.92, 1.08] (deterministic in the seed).

Surface: smooth union of round cones / ellipsoids around the bones, meshed by marching cubes on a grid whose
spacing is chosen from the measured surface area so the vertex count lands near ``vertices`` (see ``surface``
module). Skin weights: soft-min over the primitives each joint owns (``skinning`` module); a primitive along a
segment belongs to the joint at the segment's start.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from transfer4d.errors import InputError
from transfer4d.synth.creatures.skeletons import BUILDERS, PRESETS, RIGS, LegChain, Rig
from transfer4d.synth.creatures.skinning import skin_weights
from transfer4d.synth.creatures.surface import mesh_with_vertex_count

log = logging.getLogger(__name__)

__all__ = ["FAMILIES", "Creature", "LegChain", "Rig", "creature_rig", "make_creature"]

FAMILIES: dict[str, tuple[str, ...]] = {family: tuple(presets) for family, presets in PRESETS.items()}

MIN_VERTICES = 1000
MAX_VERTICES = 300_000  # the dense float32 grid is ~1 GB at 300k vertices
JITTER = 0.08


@dataclass(frozen=True)
class Creature:
    """A skinned creature in its rest pose (creature frame, metres; see module docstring).

    family               : "quadruped" | "biped" | "hexapod"
    preset               : preset name within the family
    joint_names          : (J,) names, identical for every preset of a family
    joint_parents        : (J,) int64, −1 for the root (joint 0), parents before children
    rest_joint_positions : (J, 3) float64 metres
    rest_vertices        : (V, 3) float64 metres
    faces                : (F, 3) int64 — closed, manifold, one component, outward-oriented
    skin_weights         : (V, J) float64 — ≥ 0, rows sum to 1, ≤ 4 non-zeros per row
    """

    family: str
    preset: str
    joint_names: tuple[str, ...]
    joint_parents: np.ndarray
    rest_joint_positions: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    skin_weights: np.ndarray

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; InputError if the creature has no such joint."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise InputError(f"{self.family}/{self.preset}: no joint named {name!r}") from None


def _params(family: str, preset: str, seed: int) -> dict[str, float]:
    nominal = PRESETS[family][preset]
    if seed == 0:
        return dict(nominal)
    rng = np.random.default_rng([int(seed), 0x5EED])
    factors = rng.uniform(1.0 - JITTER, 1.0 + JITTER, size=len(nominal))
    # angles are jittered additively (± 8 % of 30°) so a zero angle may still move a little
    out = {}
    for (key, value), f in zip(nominal.items(), factors, strict=True):
        out[key] = value + (f - 1.0) * 30.0 if key.endswith("_deg") else value * f
    return out


def creature_rig(creature_or_family: Creature | str) -> Rig:
    """Joint roles (spine, neck, head, tail, legs with gait phases, arms) of a creature's family."""
    family = creature_or_family if isinstance(creature_or_family, str) else creature_or_family.family
    if family not in RIGS:
        raise InputError(f"unknown creature family {family!r}; valid: {', '.join(FAMILIES)}")
    return RIGS[family]


def make_creature(
    family: str, *, preset: str | None = None, seed: int = 0, vertices: int = 20000
) -> Creature:
    """Build a skinned creature.

    family   : one of ``FAMILIES``
    preset   : a preset of that family (None = the family's first preset)
    seed     : 0 = nominal proportions, otherwise a deterministic ±8 % proportion jitter
    vertices : target vertex count (MIN_VERTICES … MAX_VERTICES); the mesh lands within about ±10 % of it
    returns  : Creature (see class docstring for shapes)
    """
    if family not in FAMILIES:
        raise InputError(f"unknown creature family {family!r}; valid: {', '.join(FAMILIES)}")
    if preset is None:
        preset = FAMILIES[family][0]
    if preset not in FAMILIES[family]:
        raise InputError(f"unknown {family} preset {preset!r}; valid: {', '.join(FAMILIES[family])}")
    if not isinstance(vertices, (int, np.integer)) or not MIN_VERTICES <= vertices <= MAX_VERTICES:
        raise InputError(f"vertices must be an integer in [{MIN_VERTICES}, {MAX_VERTICES}], got {vertices!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    blueprint = BUILDERS[family](_params(family, preset, int(seed)))
    arrays = blueprint.arrays()
    verts, faces, spacing = mesh_with_vertex_count(arrays, int(vertices))
    weights = skin_weights(verts, arrays, len(arrays["names"]))
    # centre the body's extent on x = z = 0 (heads and tails make the raw skeleton lopsided)
    shift = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    shift[1] = 0.0
    verts = verts - shift
    arrays["positions"] = arrays["positions"] - shift
    log.info(
        "creature %s/%s: %d vertices, %d faces, grid %.4f m", family, preset, len(verts), len(faces), spacing
    )
    return Creature(
        family=family,
        preset=preset,
        joint_names=arrays["names"],
        joint_parents=arrays["parents"],
        rest_joint_positions=arrays["positions"],
        rest_vertices=verts,
        faces=faces,
        skin_weights=weights,
    )
