"""BVH (Biovision hierarchy) writer and reader for ``records.MotionSkeleton``.

Format written by ``write_bvh``:
- units: metres × ``scale`` (default 1, i.e. metres); coordinates as stored in the skeleton (for transfer4d
  skeletons: the camera frame, x right, y down, z forward — in Blender's importer choose Up = −Y, Forward =
  Z);
- ``ROOT`` OFFSET = the rest root position; every other OFFSET = rest position minus the parent's;
- root CHANNELS ``Xposition Yposition Zposition Zrotation Yrotation Xrotation``, other joints
  ``Zrotation Yrotation Xrotation``: the local rotation is R = Rz(z) · Ry(y) · Rx(x) (degrees; channels listed
  left to right multiply left to right, as in every BVH reader); root position channels are the absolute root
  position per frame (``root_translations``), as Blender and most tools read them;
- a joint without children gets an ``End Site`` a quarter of its parent bone's length further along that bone
  (joints stay joints, with their rotations; the end site is cosmetic and ignored when reading).

The BVH transform chain M[j] = M[parent] · translate(OFFSET_j) · R_j is the ``MotionSkeleton`` convention
(``transfer4d.records``), so no conversion is needed. ``read_bvh`` accepts any rotation channel order and
ignores position channels of non-root joints.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from transfer4d.artefacts import atomic_path
from transfer4d.errors import InputError
from transfer4d.kinematics import forward_kinematics
from transfer4d.records import MotionSkeleton

log = logging.getLogger(__name__)


def _bvh_name(name: str) -> str:
    return re.sub(r"\s+", "_", str(name)) or "joint"


def write_bvh(
    path: str | os.PathLike, motion_skeleton: MotionSkeleton, *, fps: float = 30.0, scale: float = 1.0
) -> Path:
    """Write ``motion_skeleton`` as BVH (see the module docstring); atomic (temp file, then rename)."""
    ms = motion_skeleton
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}")
    parents = np.asarray(ms.joint_parents, dtype=np.int64)
    rest = np.asarray(ms.rest_joint_positions, dtype=np.float64) * scale
    J = len(parents)
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[parents[j]].append(j)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "  " * depth
        offset = rest[j] if parents[j] < 0 else rest[j] - rest[parents[j]]
        lines.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {_bvh_name(ms.joint_names[j])}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        if parents[j] < 0:
            lines.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{ind}  CHANNELS 3 Zrotation Yrotation Xrotation")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            end = 0.25 * offset if parents[j] >= 0 and np.linalg.norm(offset) > 0 else np.array([0.0, 0.0, 0.0])
            if not np.any(end):
                end = np.array([0.0, 0.0, 0.01 * scale])
            lines.append(f"{ind}  End Site")
            lines.append(f"{ind}  {{")
            lines.append(f"{ind}    OFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}")
            lines.append(f"{ind}  }}")
        lines.append(f"{ind}}}")

    emit(0, 0)
    T = ms.local_rotations.shape[0]
    # Depth-first order of the hierarchy = channel order in each MOTION line.
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for c in children[j]:
            visit(c)

    visit(0)
    euler = Rotation.from_matrix(ms.local_rotations.reshape(-1, 3, 3)).as_euler("ZYX", degrees=True)
    euler = euler.reshape(T, J, 3)[:, order]
    root_pos = np.asarray(ms.root_translations, dtype=np.float64) * scale
    values = np.concatenate([root_pos, euler.reshape(T, -1)], axis=1)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path


def read_bvh(path: str | os.PathLike, *, scale: float = 1.0, return_fps: bool = False):
    """Read a BVH file into a ``MotionSkeleton`` (positions divided by ``scale``).

    returns : ``MotionSkeleton``, or (``MotionSkeleton``, fps) with ``return_fps``
    Raises ``InputError`` naming the file when it is not a readable BVH.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    tokens = text.split()
    pos = 0

    def bad(what: str):
        return InputError(f"{path}: not a valid BVH file ({what})")

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise bad("unexpected end of file")
        pos += 1
        return tokens[pos - 1]

    if take() != "HIERARCHY":
        raise bad("no HIERARCHY")
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    current = -1
    kw = take()
    if kw != "ROOT":
        raise bad("no ROOT")
    while True:
        if kw in ("ROOT", "JOINT"):
            name = take()
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(np.zeros(3))
            channels.append([])
            current = len(names) - 1
            if take() != "{":
                raise bad(f"missing '{{' after {name}")
            stack.append(current)
        elif kw == "End":
            take()  # "Site"
            if take() != "{":
                raise bad("missing '{' after End Site")
            depth = 1
            while depth:
                t = take()
                depth += {"{": 1, "}": -1}.get(t, 0)
        elif kw == "OFFSET":
            try:
                offsets[stack[-1]] = np.array([float(take()) for _ in range(3)])
            except (ValueError, IndexError):
                raise bad("bad OFFSET") from None
        elif kw == "CHANNELS":
            try:
                n = int(take())
            except ValueError:
                raise bad("bad CHANNELS count") from None
            channels[stack[-1]] = [take() for _ in range(n)]
        elif kw == "}":
            stack.pop()
            if not stack:
                break
        else:
            raise bad(f"unexpected token {kw!r}")
        kw = take()
    if take() != "MOTION":
        raise bad("no MOTION section")
    try:
        if take() != "Frames:":
            raise bad("no 'Frames:'")
        T = int(take())
        if take() != "Frame" or take() != "Time:":
            raise bad("no 'Frame Time:'")
        frame_time = float(take())
        n_values = sum(len(c) for c in channels)
        data = np.array(tokens[pos : pos + T * n_values], dtype=np.float64)
    except ValueError:
        raise bad("non-numeric motion data") from None
    if data.size != T * n_values:
        raise bad(f"expected {T} frames × {n_values} values, found {data.size} values")
    data = data.reshape(T, n_values)
    J = len(names)
    parents_a = np.asarray(parents, dtype=np.int64)
    local = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    root_t = np.broadcast_to(offsets[0], (T, 3)).copy()
    col = 0
    for j in range(J):  # channels are listed in hierarchy (depth-first) order = joint index order here
        rot = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        for ch in channels[j]:
            axis = ch[0].lower()
            v = data[:, col]
            col += 1
            if ch.endswith("rotation"):
                rot = rot @ Rotation.from_euler(axis, np.radians(v)[:, None]).as_matrix()
            elif ch.endswith("position"):
                if parents_a[j] < 0:
                    root_t[:, "xyz".index(axis)] = v
                else:
                    log.debug("%s: ignoring position channel of joint %s", path, names[j])
            else:
                raise bad(f"unknown channel {ch!r}")
        local[:, j] = rot
    rest = np.zeros((J, 3))
    for j in range(J):
        rest[j] = offsets[j] if parents_a[j] < 0 else rest[parents_a[j]] + offsets[j]
    rest /= scale
    root_t /= scale
    world = forward_kinematics(parents_a, rest, local, root_t)
    ms = MotionSkeleton(
        joint_names=tuple(names),
        joint_parents=parents_a,
        rest_joint_positions=rest,
        local_rotations=local,
        root_translations=root_t,
        joint_positions=world[:, :, :3, 3].copy(),
    )
    if return_fps:
        return ms, (1.0 / frame_time if frame_time > 0 else float("nan"))
    return ms
