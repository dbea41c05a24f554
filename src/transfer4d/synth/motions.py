"""Procedural motions for the synthetic creatures: walk, nod, jump, turn, spin.

``make_motion(creature, motion, frames, fps=30, seed=0)`` returns ``local_rotations (T, J, 3, 3)`` and
``root_translations (T, 3)`` in the creature frame, in the skeleton convention of ``transfer4d.records``
(joint frames axis-aligned at rest; rotations are relative to the rest pose; the root translation is the root
joint's position). Feed them to ``kinematics.forward_kinematics`` with ``creature.joint_parents`` and
``creature.rest_joint_positions``.

Joints are addressed by role (``creature_rig``), never by index, so every motion works for every family. Frame
0 is the rest pose for every motion; amplitudes ramp in over the first 0.4 s. Ground contact: the root height
is set per frame so the lowest foot (toe or ankle joint, less its rest height) touches y = 0, which also gives
the walk its body bob and the jump its crouch; only the jump's flight phase leaves the ground.

- walk : gait of the family (quadruped lateral-sequence walk, biped alternating legs with counter-swinging
  arms, hexapod alternating tripod) at a stride frequency ``0.85 · sqrt(0.9 m / leg length)`` Hz (≈ 1 Hz for a
  bear, 0.9 Hz for a human, 1.7 Hz for the bug); forward progress along +x capped at 0.25 m over the sequence
  (a near-treadmill walk, as in most 4D animal datasets, so a fixed camera can frame the animal closely; feet
  slide when the cap is below the gait's natural speed).
- nod  : head (and neck) nods down and up at 0.7 Hz, tail / abdomen wags at 1.5 Hz, biped arms sway.
- jump : cycles of crouch → push-off → flight (root rises ``clip(0.4 · leg + 0.05, 0.2, 0.4)`` m) → landing →
  recovery, one cycle per ~2.4 s of sequence (at least one).
- turn : root yaw about +y through 75° (seed 0; other seeds: ±60–90°) about the body centre, legs stepping.
- spin : the turn's construction through a half turn: root yaw about +y through 180° (seed 0; other seeds:
  ±170–190°) in place about the body centre, legs stepping, so a fixed camera sees both sides of the animal.

``seed = 0`` gives the nominal motion; other seeds jitter amplitudes and speed by ±10 % and pick the turn
(and spin) direction.
"""

from __future__ import annotations

import logging

import numpy as np

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.synth.creatures import Creature, LegChain, creature_rig

log = logging.getLogger(__name__)

MOTIONS: tuple[str, ...] = ("walk", "nod", "jump", "turn", "spin")

MAX_TRAVEL_M = 0.25
RAMP_S = 0.4
X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])


def _rot(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) by ``angle`` (T,) radians about unit ``axis`` (3,)."""
    return axis_angle_to_matrix(np.asarray(angle, dtype=np.float64)[:, None] * axis[None, :])


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Pose:
    """Accumulates local rotations (T, J, 3, 3); ``turn(name, axis, angle)`` right-multiplies a rotation."""

    def __init__(self, creature: Creature, T: int):
        self.index = {name: i for i, name in enumerate(creature.joint_names)}
        self.R = np.broadcast_to(np.eye(3), (T, len(creature.joint_names), 3, 3)).copy()

    def turn(self, name: str, axis: np.ndarray, angle: np.ndarray) -> None:
        j = self.index[name]
        self.R[:, j] = self.R[:, j] @ _rot(axis, angle)


def _leg_length(creature: Creature, leg: LegChain) -> float:
    i = creature.joint_names.index
    rest = creature.rest_joint_positions
    return float(rest[i(leg.joints[0]), 1] - rest[i(leg.joints[3]), 1])


def _step(pose: _Pose, leg: LegChain, swing: np.ndarray, lift: np.ndarray) -> None:
    """Walking leg: ``swing`` (T,) radians forward at the base joint, ``lift`` (T,) ≥ 0 radians of flexion."""
    base, mid, low, _ = leg.joints
    if leg.kind in ("hind", "leg"):
        pose.turn(base, Z, swing)
        pose.turn(mid, Z, -lift)
        pose.turn(low, Z, (0.5 if leg.kind == "hind" else 0.3) * lift)
    elif leg.kind == "front":
        pose.turn(base, Z, swing)
        pose.turn(mid, Z, 0.3 * lift)
        pose.turn(low, Z, -1.0 * lift)
    elif leg.kind == "insect":
        pose.turn(base, Y, leg.side * swing)
        pose.turn(base, X, -leg.side * 0.6 * lift)
        pose.turn(mid, X, leg.side * 0.3 * lift)
    elif leg.kind == "arm":
        pose.turn(base, Z, swing)
        pose.turn(mid, Z, lift)
    else:  # pragma: no cover - a rig bug, not a user mistake
        raise ValueError(f"unknown leg kind {leg.kind!r}")


def _crouch(pose: _Pose, leg: LegChain, amount: np.ndarray) -> None:
    """Flex a leg by ``amount`` (T,) radians so the body lowers with the feet kept in place (zig-zag)."""
    base, mid, low, _ = leg.joints
    if leg.kind in ("hind", "leg"):
        pose.turn(base, Z, amount)
        pose.turn(mid, Z, -2.0 * amount)
        pose.turn(low, Z, amount)
    elif leg.kind == "front":
        pose.turn(base, Z, -amount)
        pose.turn(mid, Z, 2.0 * amount)
        pose.turn(low, Z, -amount)
    elif leg.kind == "insect":
        pose.turn(base, X, -leg.side * amount)
        pose.turn(mid, X, leg.side * amount)
    elif leg.kind == "arm":
        pose.turn(base, Z, 0.6 * amount)
        pose.turn(mid, Z, 0.8 * amount)


def _ground_offset(creature: Creature, rotations: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Height (T,) of the lowest foot above its rest height, for the given root translations (T, 3)."""
    rig = creature_rig(creature)
    rest = creature.rest_joint_positions
    contacts = []
    for leg in rig.legs:
        toe = creature.joint_names.index(leg.joints[3])
        ankle = creature.joint_names.index(leg.joints[2])
        contacts += [(toe, rest[toe, 1]), (ankle, rest[toe, 1])]
    world = forward_kinematics(creature.joint_parents, rest, rotations, root)
    idx = np.array([c[0] for c in contacts])
    off = np.array([c[1] for c in contacts])
    return (world[:, idx, 1, 3] - off[None, :]).min(axis=1)


def _validate(creature, motion: str, frames: int, fps: float) -> None:
    if not isinstance(creature, Creature):
        raise InputError(f"make_motion needs a Creature, got {type(creature).__name__}")
    if motion not in MOTIONS:
        raise InputError(f"unknown motion {motion!r}; valid: {', '.join(MOTIONS)}")
    if not isinstance(frames, (int, np.integer)) or frames < 1:
        raise InputError(f"frames must be a positive integer, got {frames!r}")
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be positive, got {fps!r}")


def make_motion(
    creature: Creature, motion: str, frames: int, *, fps: float = 30.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Local joint rotations and root translations of a procedural motion (see module docstring).

    creature : from ``make_creature``
    motion   : one of ``MOTIONS``
    frames   : T ≥ 1
    fps      : frames per second
    seed     : 0 = nominal; other seeds jitter amplitudes / speed ±10 % and pick the turn / spin direction
    returns  : local_rotations (T, J, 3, 3) float64 (proper rotations),
               root_translations (T, 3) float64 metres,
               creature frame
    """
    _validate(creature, motion, frames, fps)
    rig = creature_rig(creature)
    T = int(frames)
    t = np.arange(T) / float(fps)
    duration = max(T / float(fps), 1e-9)
    rng = np.random.default_rng([int(seed), 0x40710])
    jitter = (lambda: 1.0) if seed == 0 else (lambda: float(rng.uniform(0.9, 1.1)))
    ramp = _smoothstep(t / RAMP_S)
    leg_len = np.mean([_leg_length(creature, leg) for leg in rig.legs])
    stride_hz = 0.85 * np.sqrt(0.9 / leg_len) * jitter()
    pose = _Pose(creature, T)
    rest_root = creature.rest_joint_positions[0]
    root = np.broadcast_to(rest_root, (T, 3)).copy()
    family = creature.family
    swing_amp = {"quadruped": 0.26, "biped": 0.38, "hexapod": 0.35}[family] * jitter()
    lift_amp = {"quadruped": 0.42, "biped": 0.70, "hexapod": 0.45}[family] * jitter()
    tail_amp = {"quadruped": 0.12, "biped": 0.0, "hexapod": 0.04}[family]
    flight = np.zeros(T, dtype=bool)
    lift_m = np.zeros(T)

    def gait(scale: float) -> None:
        for leg in rig.legs:
            theta = 2 * np.pi * (stride_hz * t - leg.phase)
            _step(
                pose,
                leg,
                scale * swing_amp * ramp * np.sin(theta),
                scale * lift_amp * ramp * np.maximum(0.0, np.cos(theta)) ** 1.5,
            )
        for arm in rig.arms:
            theta = 2 * np.pi * (stride_hz * t - arm.phase)
            _step(pose, arm, scale * 0.8 * swing_amp * ramp * np.sin(theta), 0.25 * ramp)
        phase2 = 2 * np.pi * 2 * stride_hz * t
        for j, name in enumerate(rig.spine[1:]):
            pose.turn(name, Z, scale * 0.02 * ramp * np.sin(phase2 - j))
        if family == "biped" and len(rig.spine) > 2:
            pose.turn(rig.spine[2], Y, scale * 0.06 * ramp * np.sin(2 * np.pi * stride_hz * t))
        for name in rig.neck + (rig.head,):
            pose.turn(name, Z, -scale * 0.03 * ramp * np.sin(phase2))
        for j, name in enumerate(rig.tail):
            pose.turn(name, Y, scale * tail_amp * ramp * np.sin(2 * np.pi * stride_hz * t - 0.6 * j))

    if motion == "walk":
        gait(1.0)
        natural = 2.0 * leg_len * np.sin(swing_amp) * stride_hz
        speed = min(natural, 0.95 * MAX_TRAVEL_M / duration)
        root[:, 0] += speed * np.concatenate([[0.0], np.cumsum(0.5 * (ramp[1:] + ramp[:-1]) / fps)])
    elif motion == "nod":
        nod = 0.45 * jitter() * (0.5 - 0.5 * np.cos(2 * np.pi * 0.7 * t))
        chain = rig.neck + (rig.head,)
        for name in chain:
            pose.turn(name, Z, -nod / len(chain))
        wag = {"quadruped": 0.30, "biped": 0.0, "hexapod": 0.12}[family] * jitter()
        for j, name in enumerate(rig.tail):
            pose.turn(name, Y, wag * ramp * np.sin(2 * np.pi * 1.5 * t - 0.7 * j))
        for arm in rig.arms:
            pose.turn(arm.joints[0], Z, 0.2 * ramp * np.sin(2 * np.pi * 0.5 * t) * arm.side)
    elif motion == "jump":
        height = float(np.clip(0.4 * leg_len + 0.05, 0.2, 0.4)) * jitter()
        cycles = max(1, int(round(duration / 2.4)))
        u = (t / duration * cycles) % 1.0
        # crouch 0.05–0.30, push-off 0.30–0.40, flight 0.40–0.62 (tucked), land 0.62–0.75, recover 0.75–0.95
        crouch = np.interp(
            u,
            [0.0, 0.05, 0.30, 0.40, 0.51, 0.62, 0.75, 0.95, 1.0],
            [0.0, 0.0, 1.0, 0.0, 0.3, 0.0, 0.8, 0.0, 0.0],
        )
        amp = {"quadruped": 0.38, "biped": 0.55, "hexapod": 0.40}[family] * jitter()
        for leg in rig.legs + rig.arms:
            _crouch(pose, leg, amp * crouch)
        if family == "biped":
            pose.turn(rig.spine[1], Z, -0.35 * amp * crouch)
        flight = (u > 0.40) & (u < 0.62)
        s = np.clip((u - 0.40) / 0.22, 0.0, 1.0)
        lift_m = np.where(flight, height * 4.0 * s * (1.0 - s), 0.0)
        for name in rig.neck:
            pose.turn(name, Z, 0.15 * crouch)
    elif motion in ("turn", "spin"):
        nominal, low, high = (75.0, 60.0, 90.0) if motion == "turn" else (180.0, 170.0, 190.0)
        total = (
            np.deg2rad(nominal) if seed == 0 else rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(low, high))
        )
        yaw = total * _smoothstep(t / duration)
        gait(0.6)
        R_yaw = _rot(Y, yaw)
        pose.R[:, 0] = R_yaw @ pose.R[:, 0]
        centre = np.array([0.0, rest_root[1], 0.0])
        root = centre + np.einsum("tab,b->ta", R_yaw, rest_root - centre)
    ground = _ground_offset(creature, pose.R, root)
    root[:, 1] -= np.where(flight, 0.0, ground)
    root[:, 1] += lift_m
    log.debug("motion %s for %s/%s: %d frames at %.1f fps", motion, creature.family, creature.preset, T, fps)
    return pose.R, root
