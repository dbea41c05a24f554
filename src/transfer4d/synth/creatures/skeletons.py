"""Parametric skeletons and body primitives of the creature families (creature frame, metres).

Creature frame: right-handed, +x forward (towards the head), +y up, +z the creature's right side, ground at y
= 0. Every family is one builder ``_build_<family>(params)`` returning a :class:`Blueprint`: joints (names,
parents, rest positions) plus the implicit-surface primitives that clothe the bones, each owned by the joint
whose rotation moves it (a primitive along the segment hip → knee belongs to the hip). Presets are parameter
dictionaries; the joint names and topology of a family never depend on the preset.

Primitive: a scaled round cone — the points within radius ``ra + t (rb − ra)`` of the segment ``a → b`` —
measured in a space divided per axis by ``scale`` (so ``a = b`` with radii 1 and ``scale = (rx, ry, rz)`` is
an ellipsoid). ``blend_m`` is the smooth-union radius used when the primitive joins the surface built before it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEFT = -1  # left side is −z
RIGHT = 1


@dataclass(frozen=True)
class LegChain:
    """One leg (or arm) as four joint names: base (hip/shoulder), middle (knee/elbow), lower (ankle/wrist),
    end.

    kind     : "hind" | "front" | "leg" (biped leg) | "arm" | "insect"
    side     : −1 left (−z) or +1 right (+z)
    phase    : walk-cycle phase in [0, 1) (gait pattern of the family)
    """

    joints: tuple[str, str, str, str]
    kind: str
    side: int
    phase: float


@dataclass(frozen=True)
class Rig:
    """Roles of a family's joints, by name, for the motion generator.

    spine : root → chest chain (root included)
    neck  : neck joints (may be empty), head : the head joint, head_end : its end joint
    tail  : tail / abdomen chain without its end joint (may be empty)
    legs  : ground-contact legs; arms : non-contact limbs (biped)
    """

    spine: tuple[str, ...]
    neck: tuple[str, ...]
    head: str
    head_end: str
    tail: tuple[str, ...]
    legs: tuple[LegChain, ...]
    arms: tuple[LegChain, ...] = ()


@dataclass
class Blueprint:
    """Joints and primitives of one creature before meshing (mutable while being built)."""

    names: list
    parents: list
    positions: list
    prim_owner: list
    prim_a: list
    prim_b: list
    prim_ra: list
    prim_rb: list
    prim_scale: list
    prim_blend: list

    @classmethod
    def empty(cls) -> Blueprint:
        return cls([], [], [], [], [], [], [], [], [], [])

    def joint(self, name: str, parent: str | None, position) -> int:
        self.names.append(name)
        self.parents.append(-1 if parent is None else self.names.index(parent))
        self.positions.append(np.asarray(position, dtype=np.float64))
        return len(self.names) - 1

    def pos(self, name: str) -> np.ndarray:
        return self.positions[self.names.index(name)]

    def prim(
        self, owner: str, a, b, ra: float, rb: float, *, scale=(1.0, 1.0, 1.0), blend: float | None = None
    ):
        """Add a round cone a → b (points or joint names) owned by joint ``owner``."""
        a = self.pos(a) if isinstance(a, str) else np.asarray(a, dtype=np.float64)
        b = self.pos(b) if isinstance(b, str) else np.asarray(b, dtype=np.float64)
        self.prim_owner.append(self.names.index(owner))
        self.prim_a.append(a)
        self.prim_b.append(b)
        self.prim_ra.append(float(ra))
        self.prim_rb.append(float(rb))
        self.prim_scale.append(np.asarray(scale, dtype=np.float64))
        self.prim_blend.append(float(0.6 * min(ra, rb) if blend is None else blend))

    def arrays(self) -> dict:
        return {
            "names": tuple(self.names),
            "parents": np.asarray(self.parents, dtype=np.int64),
            "positions": np.stack(self.positions),
            "owner": np.asarray(self.prim_owner, dtype=np.int64),
            "a": np.stack(self.prim_a),
            "b": np.stack(self.prim_b),
            "ra": np.asarray(self.prim_ra),
            "rb": np.asarray(self.prim_rb),
            "scale": np.stack(self.prim_scale),
            "blend": np.asarray(self.prim_blend),
        }


def _dir(angle_deg: float) -> np.ndarray:
    """Unit vector in the x–y plane at ``angle_deg`` above +x."""
    a = np.deg2rad(angle_deg)
    return np.array([np.cos(a), np.sin(a), 0.0])


# ----------------------------------------------------------------------------------------------------
# Quadruped
# ----------------------------------------------------------------------------------------------------

QUADRUPED_PRESETS: dict[str, dict[str, float]] = {
    # body_len: pelvis → chest joint; *_height: hip / shoulder joint heights; r_*: radii;
    # *_len: chain lengths;
    # *_deg: angles above horizontal; width: torso z-scale; paw_fwd: toe ahead of the ankle.
    "bear": dict(
        body_len=0.80,
        hind_height=0.55,
        front_height=0.57,
        r_pelvis=0.28,
        r_belly=0.33,
        r_chest=0.33,
        width=0.95,
        r_thigh=0.16,
        r_knee=0.10,
        r_ankle=0.085,
        r_toe=0.08,
        neck_len=0.30,
        neck_deg=20.0,
        r_neck=0.19,
        head_len=0.34,
        head_deg=-15.0,
        r_head=0.18,
        r_muzzle=0.085,
        tail_len=0.16,
        tail_deg=-20.0,
        r_tail=0.06,
        paw_fwd=0.07,
    ),
    "cow": dict(
        body_len=1.10,
        hind_height=0.98,
        front_height=0.95,
        r_pelvis=0.30,
        r_belly=0.40,
        r_chest=0.35,
        width=0.85,
        r_thigh=0.15,
        r_knee=0.08,
        r_ankle=0.06,
        r_toe=0.065,
        neck_len=0.45,
        neck_deg=25.0,
        r_neck=0.17,
        head_len=0.45,
        head_deg=-40.0,
        r_head=0.15,
        r_muzzle=0.10,
        tail_len=0.80,
        tail_deg=-80.0,
        r_tail=0.045,
        paw_fwd=0.02,
    ),
    "dog": dict(
        body_len=0.55,
        hind_height=0.44,
        front_height=0.45,
        r_pelvis=0.12,
        r_belly=0.14,
        r_chest=0.16,
        width=0.85,
        r_thigh=0.075,
        r_knee=0.045,
        r_ankle=0.035,
        r_toe=0.035,
        neck_len=0.24,
        neck_deg=45.0,
        r_neck=0.075,
        head_len=0.24,
        head_deg=-10.0,
        r_head=0.085,
        r_muzzle=0.04,
        tail_len=0.36,
        tail_deg=25.0,
        r_tail=0.03,
        paw_fwd=0.03,
    ),
    "horse": dict(
        body_len=1.00,
        hind_height=1.12,
        front_height=1.10,
        r_pelvis=0.30,
        r_belly=0.34,
        r_chest=0.33,
        width=0.85,
        r_thigh=0.15,
        r_knee=0.075,
        r_ankle=0.055,
        r_toe=0.065,
        neck_len=0.80,
        neck_deg=50.0,
        r_neck=0.15,
        head_len=0.58,
        head_deg=-55.0,
        r_head=0.12,
        r_muzzle=0.08,
        tail_len=0.70,
        tail_deg=-60.0,
        r_tail=0.06,
        paw_fwd=0.02,
    ),
}


def _quad_leg(bp: Blueprint, prefix: str, parent: str, top, p: dict, blend_body: float) -> None:
    """Straight-down leg: base at ``top``, knee, ankle, toe on the ground ahead by ``paw_fwd``."""
    top = np.asarray(top, dtype=np.float64)
    length = top[1] - p["r_toe"]
    kind = "hip" if prefix.startswith("hind") else "shoulder"
    mid = "knee" if kind == "hip" else "elbow"
    low = "ankle" if kind == "hip" else "wrist"
    y_knee = top[1] - 0.42 * length
    y_ankle = top[1] - 0.80 * length
    bp.joint(f"{prefix}_{kind}", parent, top)
    bp.joint(f"{prefix}_{mid}", f"{prefix}_{kind}", [top[0], y_knee, top[2]])
    bp.joint(f"{prefix}_{low}", f"{prefix}_{mid}", [top[0], y_ankle, top[2]])
    bp.joint(f"{prefix}_toe", f"{prefix}_{low}", [top[0] + p["paw_fwd"], p["r_toe"], top[2]])
    bp.prim(
        f"{prefix}_{kind}", f"{prefix}_{kind}", f"{prefix}_{mid}", p["r_thigh"], p["r_knee"], blend=blend_body
    )
    bp.prim(f"{prefix}_{mid}", f"{prefix}_{mid}", f"{prefix}_{low}", p["r_knee"], p["r_ankle"])
    bp.prim(f"{prefix}_{low}", f"{prefix}_{low}", f"{prefix}_toe", p["r_ankle"], p["r_toe"])


def _build_quadruped(p: dict) -> Blueprint:
    bp = Blueprint.empty()
    L = p["body_len"]
    x_p, x_c = -0.5 * L, 0.5 * L
    y_p = p["hind_height"] + 0.35 * p["r_pelvis"]
    y_c = p["front_height"] + 0.35 * p["r_chest"]
    arch = 0.04 * L
    sz = (1.0, 1.0, p["width"])
    bp.joint("pelvis", None, [x_p, y_p, 0.0])
    bp.joint("spine1", "pelvis", [x_p + L / 3, y_p + (y_c - y_p) / 3 + arch, 0.0])
    bp.joint("spine2", "spine1", [x_p + 2 * L / 3, y_p + 2 * (y_c - y_p) / 3 + arch, 0.0])
    bp.joint("spine3", "spine2", [x_c, y_c, 0.0])
    neck_dir = _dir(p["neck_deg"])
    neck1 = np.array([x_c + 0.55 * p["r_chest"], y_c + 0.30 * p["r_chest"], 0.0])
    bp.joint("neck1", "spine3", neck1)
    bp.joint("neck2", "neck1", neck1 + 0.5 * p["neck_len"] * neck_dir)
    bp.joint("head", "neck2", neck1 + p["neck_len"] * neck_dir)
    bp.joint("head_end", "head", bp.pos("head") + p["head_len"] * _dir(p["head_deg"]))
    tail1 = np.array([x_p - 0.80 * p["r_pelvis"], y_p + 0.25 * p["r_pelvis"], 0.0])
    bp.joint("tail1", "pelvis", tail1)
    seg = p["tail_len"] / 3
    d1, d2, d3 = _dir(0.6 * p["tail_deg"]), _dir(p["tail_deg"]), _dir(1.1 * p["tail_deg"])  # droops along
    flip = np.array([-1.0, 1.0, 1.0])  # tail points backwards (−x)
    bp.joint("tail2", "tail1", tail1 + seg * d1 * flip)
    bp.joint("tail3", "tail2", bp.pos("tail2") + seg * d2 * flip)
    bp.joint("tail_end", "tail3", bp.pos("tail3") + seg * d3 * flip)

    rb = p["r_belly"]
    bp.prim("pelvis", "pelvis", "spine1", p["r_pelvis"], 0.5 * (p["r_pelvis"] + rb), scale=sz, blend=0.1 * L)
    bp.prim("spine1", "spine1", "spine2", 0.5 * (p["r_pelvis"] + rb), rb, scale=sz, blend=0.1 * L)
    bp.prim("spine2", "spine2", "spine3", rb, p["r_chest"], scale=sz, blend=0.1 * L)
    bp.prim("spine3", "spine3", "neck1", p["r_chest"], 1.1 * p["r_neck"], scale=sz, blend=0.5 * p["r_neck"])
    bp.prim("neck1", "neck1", "neck2", 1.1 * p["r_neck"], p["r_neck"], blend=0.5 * p["r_neck"])
    bp.prim("neck2", "neck2", "head", p["r_neck"], 0.9 * p["r_neck"], blend=0.5 * p["r_neck"])
    bp.prim("head", "head", "head_end", p["r_head"], p["r_muzzle"], blend=0.6 * p["r_neck"])
    bp.prim("pelvis", "pelvis", "tail1", 0.9 * p["r_pelvis"], 1.4 * p["r_tail"], scale=sz, blend=0.1 * L)
    bp.prim("tail1", "tail1", "tail2", 1.3 * p["r_tail"], 1.1 * p["r_tail"], blend=0.8 * p["r_tail"])
    bp.prim("tail2", "tail2", "tail3", 1.1 * p["r_tail"], 0.9 * p["r_tail"])
    bp.prim("tail3", "tail3", "tail_end", 0.9 * p["r_tail"], 0.8 * p["r_tail"])

    z_h = 0.55 * p["r_pelvis"] * p["width"]
    z_f = 0.55 * p["r_chest"] * p["width"]
    blend_leg = 0.8 * p["r_thigh"]
    for side, name in ((LEFT, "left"), (RIGHT, "right")):
        _quad_leg(
            bp, f"front_{name}", "spine3", [x_c - 0.05 * L, p["front_height"], side * z_f], p, blend_leg
        )
    for side, name in ((LEFT, "left"), (RIGHT, "right")):
        _quad_leg(bp, f"hind_{name}", "pelvis", [x_p + 0.05 * L, p["hind_height"], side * z_h], p, blend_leg)
    return bp


QUADRUPED_RIG = Rig(
    spine=("pelvis", "spine1", "spine2", "spine3"),
    neck=("neck1", "neck2"),
    head="head",
    head_end="head_end",
    tail=("tail1", "tail2", "tail3"),
    legs=(
        # lateral-sequence walk: LH → LF → RH → RF
        LegChain(
            ("front_left_shoulder", "front_left_elbow", "front_left_wrist", "front_left_toe"),
            "front",
            LEFT,
            0.25,
        ),
        LegChain(
            ("front_right_shoulder", "front_right_elbow", "front_right_wrist", "front_right_toe"),
            "front",
            RIGHT,
            0.75,
        ),
        LegChain(("hind_left_hip", "hind_left_knee", "hind_left_ankle", "hind_left_toe"), "hind", LEFT, 0.0),
        LegChain(
            ("hind_right_hip", "hind_right_knee", "hind_right_ankle", "hind_right_toe"), "hind", RIGHT, 0.5
        ),
    ),
)

# ----------------------------------------------------------------------------------------------------
# Biped
# ----------------------------------------------------------------------------------------------------

BIPED_PRESETS: dict[str, dict[str, float]] = {
    # height: top of head; hip_height: hip joint; shoulder_half: half shoulder width; arm_deg: arm angle from
    # vertical (A-pose); r_*: radii; torso_depth: x/z ratio of the torso cross-section.
    "human": dict(
        height=1.75,
        hip_height=0.92,
        shoulder_height=1.44,
        shoulder_half=0.19,
        hip_half=0.10,
        arm_deg=40.0,
        upper_arm=0.29,
        forearm=0.26,
        hand=0.18,
        r_pelvis=0.15,
        r_waist=0.13,
        r_chest=0.16,
        torso_depth=0.65,
        r_neck=0.055,
        r_head=0.105,
        r_thigh=0.085,
        r_knee=0.055,
        r_calf=0.055,
        r_ankle=0.04,
        r_toe=0.03,
        foot_len=0.16,
        r_shoulder=0.055,
        r_elbow=0.042,
        r_wrist=0.032,
        r_hand=0.035,
    ),
    "child": dict(
        height=1.15,
        hip_height=0.55,
        shoulder_height=0.90,
        shoulder_half=0.13,
        hip_half=0.072,
        arm_deg=40.0,
        upper_arm=0.18,
        forearm=0.16,
        hand=0.12,
        r_pelvis=0.105,
        r_waist=0.10,
        r_chest=0.11,
        torso_depth=0.75,
        r_neck=0.042,
        r_head=0.095,
        r_thigh=0.06,
        r_knee=0.042,
        r_calf=0.042,
        r_ankle=0.032,
        r_toe=0.025,
        foot_len=0.11,
        r_shoulder=0.04,
        r_elbow=0.032,
        r_wrist=0.026,
        r_hand=0.028,
    ),
    "stocky": dict(
        height=1.70,
        hip_height=0.84,
        shoulder_height=1.40,
        shoulder_half=0.23,
        hip_half=0.125,
        arm_deg=42.0,
        upper_arm=0.28,
        forearm=0.25,
        hand=0.18,
        r_pelvis=0.19,
        r_waist=0.19,
        r_chest=0.20,
        torso_depth=0.75,
        r_neck=0.07,
        r_head=0.11,
        r_thigh=0.11,
        r_knee=0.07,
        r_calf=0.07,
        r_ankle=0.048,
        r_toe=0.035,
        foot_len=0.17,
        r_shoulder=0.07,
        r_elbow=0.055,
        r_wrist=0.04,
        r_hand=0.042,
    ),
}


def _build_biped(p: dict) -> Blueprint:
    bp = Blueprint.empty()
    y_hip, y_sh = p["hip_height"], p["shoulder_height"]
    y_pelvis = y_hip + 0.05 * p["height"]
    y_chest = y_sh - 0.08 * p["height"]
    torso = (p["torso_depth"], 1.0, 1.0)
    bp.joint("pelvis", None, [0.0, y_pelvis, 0.0])
    bp.joint("spine1", "pelvis", [0.0, y_pelvis + (y_chest - y_pelvis) / 3, 0.0])
    bp.joint("spine2", "spine1", [0.0, y_pelvis + 2 * (y_chest - y_pelvis) / 3, 0.0])
    bp.joint("spine3", "spine2", [0.0, y_chest, 0.0])
    y_neck = y_sh + 0.02 * p["height"]
    bp.joint("neck", "spine3", [0.0, y_neck, 0.0])
    y_head = p["height"] - 1.6 * p["r_head"]
    bp.joint("head", "neck", [0.0, y_head, 0.0])
    bp.joint("head_end", "head", [0.0, p["height"], 0.0])
    # torso: pelvis → waist → chest, widest across (z) — round cones in a space squashed along x
    bp.prim("pelvis", "pelvis", "spine1", p["r_pelvis"], p["r_waist"], scale=torso, blend=0.04 * p["height"])
    bp.prim(
        "spine1",
        "spine1",
        "spine2",
        p["r_waist"],
        0.5 * (p["r_waist"] + p["r_chest"]),
        scale=torso,
        blend=0.04 * p["height"],
    )
    bp.prim(
        "spine2",
        "spine2",
        "spine3",
        0.5 * (p["r_waist"] + p["r_chest"]),
        p["r_chest"],
        scale=torso,
        blend=0.04 * p["height"],
    )
    bp.prim(
        "spine3",
        "spine3",
        [0.0, y_sh - 0.3 * p["r_chest"], 0.0],
        p["r_chest"],
        0.8 * p["r_chest"],
        scale=torso,
        blend=0.04 * p["height"],
    )
    bp.prim("neck", "neck", "head", p["r_neck"], p["r_neck"], blend=0.6 * p["r_neck"])
    head_c = np.array([0.01 * p["height"], p["height"] - p["r_head"] * 1.12, 0.0])
    bp.prim(
        "head",
        head_c,
        head_c,
        1.0,
        1.0,
        scale=(p["r_head"] * 1.05, p["r_head"] * 1.12, p["r_head"] * 0.9),
        blend=0.6 * p["r_neck"],
    )
    arm = np.deg2rad(p["arm_deg"])
    for side, name in ((LEFT, "left"), (RIGHT, "right")):
        sh = np.array([0.0, y_sh, side * p["shoulder_half"]])
        d = np.array([0.0, -np.cos(arm), side * np.sin(arm)])
        bp.joint(f"{name}_shoulder", "spine3", sh)
        bp.joint(f"{name}_elbow", f"{name}_shoulder", sh + p["upper_arm"] * d)
        bp.joint(f"{name}_wrist", f"{name}_elbow", sh + (p["upper_arm"] + p["forearm"]) * d)
        bp.joint(f"{name}_hand", f"{name}_wrist", sh + (p["upper_arm"] + p["forearm"] + p["hand"]) * d)
        bp.prim(
            "spine3",
            [0.0, y_sh - 0.02, 0.0],
            sh,
            0.9 * p["r_chest"] * p["torso_depth"],
            p["r_shoulder"],
            blend=0.5 * p["r_shoulder"],
        )
        bp.prim(
            f"{name}_shoulder",
            f"{name}_shoulder",
            f"{name}_elbow",
            p["r_shoulder"],
            p["r_elbow"],
            blend=0.5 * p["r_shoulder"],
        )
        bp.prim(f"{name}_elbow", f"{name}_elbow", f"{name}_wrist", p["r_elbow"], p["r_wrist"])
        bp.prim(
            f"{name}_wrist", f"{name}_wrist", f"{name}_hand", p["r_wrist"], p["r_hand"], scale=(0.7, 1.0, 1.0)
        )
    for side, name in ((LEFT, "left"), (RIGHT, "right")):
        hip = np.array([0.0, y_hip, side * p["hip_half"]])
        ankle_y = p["r_ankle"] + 0.4 * p["r_toe"]
        knee_y = 0.5 * (y_hip + ankle_y) + 0.01
        bp.joint(f"{name}_hip", "pelvis", hip)
        bp.joint(f"{name}_knee", f"{name}_hip", [0.0, knee_y, hip[2]])
        bp.joint(f"{name}_ankle", f"{name}_knee", [0.0, ankle_y, hip[2]])
        bp.joint(f"{name}_toe", f"{name}_ankle", [p["foot_len"], p["r_toe"], hip[2]])
        bp.prim(
            f"{name}_hip", f"{name}_hip", f"{name}_knee", p["r_thigh"], p["r_knee"], blend=0.35 * p["r_thigh"]
        )
        bp.prim(f"{name}_knee", f"{name}_knee", f"{name}_ankle", p["r_calf"], p["r_ankle"])
        # foot: heel behind the ankle to the toe, flat on the ground
        bp.prim(
            f"{name}_ankle",
            [-0.25 * p["foot_len"], p["r_ankle"], hip[2]],
            f"{name}_toe",
            p["r_ankle"],
            p["r_toe"],
            scale=(1.0, 1.0, 1.0),
        )
    return bp


BIPED_RIG = Rig(
    spine=("pelvis", "spine1", "spine2", "spine3"),
    neck=("neck",),
    head="head",
    head_end="head_end",
    tail=(),
    legs=(
        LegChain(("left_hip", "left_knee", "left_ankle", "left_toe"), "leg", LEFT, 0.0),
        LegChain(("right_hip", "right_knee", "right_ankle", "right_toe"), "leg", RIGHT, 0.5),
    ),
    arms=(
        LegChain(("left_shoulder", "left_elbow", "left_wrist", "left_hand"), "arm", LEFT, 0.5),
        LegChain(("right_shoulder", "right_elbow", "right_wrist", "right_hand"), "arm", RIGHT, 0.0),
    ),
)

# ----------------------------------------------------------------------------------------------------
# Hexapod (six-legged bug, scaled up to toy/robot size so a depth camera resolves it)
# ----------------------------------------------------------------------------------------------------

HEXAPOD_PRESETS: dict[str, dict[str, float]] = {
    # thorax_len: thorax length; body_height: thorax joint height; abdomen_len / r_abdomen;
    # femur/tibia/tarsus: leg segment lengths; spread: hip fore-aft spacing;
    # waist: radius of the petiole joining abdomen and thorax.
    "ant": dict(
        thorax_len=0.20,
        body_height=0.20,
        r_thorax=0.055,
        abdomen_len=0.26,
        r_abdomen=0.10,
        waist=0.025,
        head_len=0.12,
        r_head=0.07,
        femur=0.17,
        tibia=0.20,
        tarsus=0.08,
        r_leg=0.024,
        spread=0.075,
        femur_deg=35.0,
    ),
    "beetle": dict(
        thorax_len=0.22,
        body_height=0.14,
        r_thorax=0.10,
        abdomen_len=0.30,
        r_abdomen=0.16,
        waist=0.10,
        head_len=0.08,
        r_head=0.065,
        femur=0.12,
        tibia=0.13,
        tarsus=0.06,
        r_leg=0.026,
        spread=0.09,
        femur_deg=20.0,
    ),
}


def _build_hexapod(p: dict) -> Blueprint:
    bp = Blueprint.empty()
    y = p["body_height"]
    half = 0.5 * p["thorax_len"]
    bp.joint("thorax", None, [0.0, y, 0.0])
    bp.joint("head", "thorax", [half + 0.3 * p["r_head"], y + 0.02, 0.0])
    bp.joint("head_end", "head", bp.pos("head") + p["head_len"] * _dir(-15.0))
    a1 = np.array([-half - 0.01, y + 0.01, 0.0])
    bp.joint("abdomen1", "thorax", a1)
    bp.joint("abdomen2", "abdomen1", a1 + 0.45 * p["abdomen_len"] * _dir(180 - 8.0))
    bp.joint("abdomen_end", "abdomen2", bp.pos("abdomen2") + 0.55 * p["abdomen_len"] * _dir(180 - 15.0))
    bp.prim(
        "thorax",
        [-half, y, 0.0],
        [half, y, 0.0],
        p["r_thorax"],
        0.85 * p["r_thorax"],
        scale=(1.0, 0.85, 1.0),
        blend=0.3 * p["r_thorax"],
    )
    bp.prim("head", "head", "head_end", p["r_head"], 0.6 * p["r_head"], blend=0.5 * p["waist"])
    bp.prim("thorax", [-half, y, 0.0], "abdomen1", p["waist"], p["waist"], blend=0.5 * p["waist"])
    ac = 0.5 * (bp.pos("abdomen2") + a1)
    bp.prim(
        "abdomen1",
        "abdomen1",
        ac + 0.2 * (bp.pos("abdomen2") - a1),
        0.6 * p["r_abdomen"],
        p["r_abdomen"],
        scale=(1.0, 0.85, 1.0),
        blend=0.5 * p["waist"],
    )
    bp.prim(
        "abdomen2",
        ac + 0.2 * (bp.pos("abdomen2") - a1),
        "abdomen_end",
        p["r_abdomen"],
        0.45 * p["r_abdomen"],
        scale=(1.0, 0.85, 1.0),
        blend=0.5 * p["r_abdomen"],
    )
    femur = np.deg2rad(p["femur_deg"])
    r = p["r_leg"]
    for pair, (dx, yaw_deg) in zip(
        ("front", "middle", "hind"), ((1.0, 40.0), (0.0, 0.0), (-1.0, -40.0)), strict=True
    ):
        for side, name in ((LEFT, "left"), (RIGHT, "right")):
            pre = f"{pair}_{name}"
            yaw = np.deg2rad(yaw_deg)
            out = np.array([np.sin(yaw), 0.0, side * np.cos(yaw)])  # horizontal direction of the leg
            hip = np.array([dx * p["spread"], y - 0.2 * p["r_thorax"], side * 0.8 * p["r_thorax"]])
            knee = hip + p["femur"] * (np.cos(femur) * out + np.array([0.0, np.sin(femur), 0.0]))
            toe = hip + (p["femur"] * np.cos(femur) + 0.55 * p["tibia"] + 0.15 * p["tarsus"]) * out
            toe[1] = 0.6 * r
            ankle = toe + np.array([0.0, p["tarsus"], 0.0]) - 0.15 * p["tarsus"] * out
            bp.joint(f"{pre}_hip", "thorax", hip)
            bp.joint(f"{pre}_knee", f"{pre}_hip", knee)
            bp.joint(f"{pre}_ankle", f"{pre}_knee", ankle)
            bp.joint(f"{pre}_toe", f"{pre}_ankle", toe)
            bp.prim(f"{pre}_hip", f"{pre}_hip", f"{pre}_knee", 1.15 * r, 1.0 * r, blend=0.8 * r)
            bp.prim(f"{pre}_knee", f"{pre}_knee", f"{pre}_ankle", 1.0 * r, 0.8 * r, blend=0.4 * r)
            bp.prim(f"{pre}_ankle", f"{pre}_ankle", f"{pre}_toe", 0.8 * r, 0.6 * r, blend=0.4 * r)
    return bp


def _hex_leg(pair: str, side: int, phase: float) -> LegChain:
    name = "left" if side == LEFT else "right"
    pre = f"{pair}_{name}"
    return LegChain((f"{pre}_hip", f"{pre}_knee", f"{pre}_ankle", f"{pre}_toe"), "insect", side, phase)


HEXAPOD_RIG = Rig(
    spine=("thorax",),
    neck=(),
    head="head",
    head_end="head_end",
    tail=("abdomen1", "abdomen2"),
    legs=(  # alternating tripod gait: (front-left, middle-right, hind-left) against the other three
        _hex_leg("front", LEFT, 0.0),
        _hex_leg("front", RIGHT, 0.5),
        _hex_leg("middle", LEFT, 0.5),
        _hex_leg("middle", RIGHT, 0.0),
        _hex_leg("hind", LEFT, 0.0),
        _hex_leg("hind", RIGHT, 0.5),
    ),
)

BUILDERS = {"quadruped": _build_quadruped, "biped": _build_biped, "hexapod": _build_hexapod}
PRESETS = {"quadruped": QUADRUPED_PRESETS, "biped": BIPED_PRESETS, "hexapod": HEXAPOD_PRESETS}
RIGS = {"quadruped": QUADRUPED_RIG, "biped": BIPED_RIG, "hexapod": HEXAPOD_RIG}
