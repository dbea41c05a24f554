"""glTF 2.0 binary (``.glb``) export of a skinned, animated mesh (pygltflib), and a re-import summary.

Frames: our data is in the camera frame (x right, y down, z forward); glTF is +Y up, right-handed, so every
position and rotation is converted with ``C = diag(1, −1, −1)`` (a rotation by 180° about x): ``p' = C p``,
``R' = C R C``. Seen from the glTF origin looking down −Z, the scene then looks as the camera saw it.

Skin: one node per joint, parented as the skeleton; rest node transform = (rest offset, identity rotation) as
in ``transfer4d.records``; inverse bind matrix of joint j = translate(−rest_j). The animation has one rotation
and one translation channel per joint (LINEAR, keyframes at ``t / fps``). Checked by the Khronos validator and
by Blender's importer in tests.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from transfer4d.artefacts import atomic_path
from transfer4d.errors import InputError, ShapeError
from transfer4d.records import MotionSkeleton

log = logging.getLogger(__name__)

GLTF_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations → (..., 4) unit quaternions (x, y, z, w), sign made continuous along axis 0."""
    from scipy.spatial.transform import Rotation

    shape = R.shape[:-2]
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(*shape, 4)
    if q.ndim >= 2 and q.shape[0] > 1:  # avoid the long way round between keyframes
        for t in range(1, q.shape[0]):
            flip = (q[t] * q[t - 1]).sum(-1) < 0
            q[t][flip] *= -1
    return q


class _Blob:
    """Accumulates 4-byte-aligned buffer views and accessors."""

    def __init__(self, gltf):
        self.gltf = gltf
        self.data = bytearray()

    def add(
        self, array: np.ndarray, *, component: int, kind: str, target: int | None = None, minmax: bool = False
    ) -> int:
        from pygltflib import Accessor, BufferView

        array = np.ascontiguousarray(array)
        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        raw = array.tobytes()
        self.data.extend(raw)
        view = BufferView(buffer=0, byteOffset=offset, byteLength=len(raw))
        if target is not None:
            view.target = target
        self.gltf.bufferViews.append(view)
        count = array.shape[0]
        acc = Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=count, type=kind)
        if minmax:
            flat = array.reshape(count, -1)
            acc.min = [float(x) for x in flat.min(0)]
            acc.max = [float(x) for x in flat.max(0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


@dataclass(frozen=True)
class Skin:
    """Four joint influences per vertex, as glTF stores a skin.

    joints  : (V, 4) int — joint indices (unused slots 0)
    weights : (V, 4) float — rows sum to 1
    """

    joints: np.ndarray
    weights: np.ndarray


def build_gltf(
    vertices: np.ndarray,
    faces: np.ndarray,
    skeleton: MotionSkeleton,
    skin: Skin,
    *,
    fps: float = 30.0,
    name: str = "transfer4d",
):
    """Build a ``pygltflib.GLTF2`` (binary blob attached) with mesh, skin and one animation.

    vertices : (V, 3) metres, camera frame, rest pose
    faces    : (F, 3) int
    skeleton : the joints and their motion (camera frame), root first
    skin     : the four influences of each vertex
    """
    from pygltflib import (
        GLTF2,
        Animation,
        AnimationChannel,
        AnimationChannelTarget,
        AnimationSampler,
        Asset,
        Attributes,
        Buffer,
        Mesh,
        Node,
        Primitive,
        Scene,
        Skin,
    )

    Vr = np.asarray(vertices, dtype=np.float64)
    Fc = np.asarray(faces, dtype=np.int64)
    parents = np.asarray(skeleton.joint_parents, dtype=np.int64)
    rest = np.asarray(skeleton.rest_joint_positions, dtype=np.float64)
    L = np.asarray(skeleton.local_rotations, dtype=np.float64)
    root_t = np.asarray(skeleton.root_translations, dtype=np.float64)
    joint_names = skeleton.joint_names
    sj = np.asarray(skin.joints)
    sw = np.asarray(skin.weights, dtype=np.float64)
    T, J = L.shape[:2]
    nV = Vr.shape[0]
    if sj.shape != (nV, 4) or sw.shape != (nV, 4):
        raise ShapeError(f"skin_joints and skin_weights must be (V={nV}, 4), got {sj.shape}, {sw.shape}")
    if J > 65535:
        raise ShapeError("more than 65535 joints")
    C = GLTF_FROM_CAMERA
    pos = (Vr @ C.T).astype(np.float32)
    rest_g = rest @ C.T
    offsets = rest_g.copy()
    offsets[1:] = rest_g[1:] - rest_g[parents[1:]]
    L_g = np.einsum("ab,tjbc,cd->tjad", C, L, C)
    root_g = root_t @ C.T

    from transfer4d.transfer.medial import vertex_normals

    normals = vertex_normals(Vr, Fc) @ C.T
    bad = np.linalg.norm(normals, axis=1) < 0.5
    normals[bad] = [0.0, 1.0, 0.0]
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)

    gltf = GLTF2(asset=Asset(generator="transfer4d", version="2.0"))
    blob = _Blob(gltf)
    a_pos = blob.add(pos, component=_FLOAT, kind="VEC3", target=_ARRAY_BUFFER, minmax=True)
    a_nrm = blob.add(normals, component=_FLOAT, kind="VEC3", target=_ARRAY_BUFFER)
    a_jnt = blob.add(sj.astype(np.uint16), component=_USHORT, kind="VEC4", target=_ARRAY_BUFFER)
    w32 = sw.astype(np.float32)
    w32[:, 0] += (1.0 - w32.sum(1, dtype=np.float64)).astype(np.float32)  # exact sum in float32
    a_wgt = blob.add(w32, component=_FLOAT, kind="VEC4", target=_ARRAY_BUFFER)
    a_idx = blob.add(
        Fc.astype(np.uint32).ravel(),
        component=_UINT,
        kind="SCALAR",
        target=_ELEMENT_ARRAY_BUFFER,
        minmax=True,
    )
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -rest_g
    # glTF matrices are column-major: write the transpose of each row-major matrix
    a_ibm = blob.add(
        np.ascontiguousarray(ibm.transpose(0, 2, 1)).astype(np.float32).reshape(J, 16),
        component=_FLOAT,
        kind="MAT4",
    )
    times = (np.arange(T) / float(fps)).astype(np.float32)
    a_time = blob.add(times, component=_FLOAT, kind="SCALAR", minmax=True)

    mesh_node = 0
    joint_node0 = 1
    gltf.meshes.append(
        Mesh(
            name=name,
            primitives=[
                Primitive(
                    attributes=Attributes(POSITION=a_pos, NORMAL=a_nrm, JOINTS_0=a_jnt, WEIGHTS_0=a_wgt),
                    indices=a_idx,
                    mode=4,
                )
            ],
        )
    )
    gltf.nodes.append(Node(name=name, mesh=0, skin=0))
    for j in range(J):
        kids = [joint_node0 + c for c in np.nonzero(parents == j)[0].tolist()]
        node = Node(
            name=str(joint_names[j]),
            translation=[float(x) for x in offsets[j]],
            rotation=[0.0, 0.0, 0.0, 1.0],
        )
        if kids:
            node.children = kids
        gltf.nodes.append(node)
    gltf.skins.append(
        Skin(
            name=f"{name}_skin",
            inverseBindMatrices=a_ibm,
            skeleton=joint_node0,
            joints=[joint_node0 + j for j in range(J)],
        )
    )
    quats = _quat_xyzw(L_g).astype(np.float32)  # (T, J, 4)
    samplers, channels = [], []
    for j in range(J):
        a_rot = blob.add(np.ascontiguousarray(quats[:, j]), component=_FLOAT, kind="VEC4")
        trans = root_g if j == 0 else np.broadcast_to(offsets[j], (T, 3))
        a_tr = blob.add(np.ascontiguousarray(trans, dtype=np.float32), component=_FLOAT, kind="VEC3")
        for acc, path in ((a_rot, "rotation"), (a_tr, "translation")):
            samplers.append(AnimationSampler(input=a_time, output=acc, interpolation="LINEAR"))
            channels.append(
                AnimationChannel(
                    sampler=len(samplers) - 1, target=AnimationChannelTarget(node=joint_node0 + j, path=path)
                )
            )
    gltf.animations.append(Animation(name="motion", samplers=samplers, channels=channels))
    gltf.scenes.append(Scene(nodes=[mesh_node, joint_node0]))
    gltf.scene = 0
    while len(blob.data) % 4:
        blob.data.append(0)
    gltf.buffers.append(Buffer(byteLength=len(blob.data)))
    gltf.set_binary_blob(bytes(blob.data))
    return gltf


def write_glb(
    path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, skeleton: MotionSkeleton, skin: Skin, **kwargs
) -> Path:
    """Write a skinned, animated ``.glb`` (arguments as ``build_gltf``), atomically."""
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise InputError(f"{path}: the result must be a .glb file")
    gltf = build_gltf(vertices, faces, skeleton, skin, **kwargs)
    with atomic_path(path) as tmp:
        gltf.save_binary(str(tmp))
    log.info("wrote %s", path)
    return path


def _accessor_array(gltf, blob: bytes, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = {_FLOAT: np.float32, _USHORT: np.uint16, _UINT: np.uint32, 5121: np.uint8}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    arr = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
    return arr.reshape(acc.count, width) if width > 1 else arr


def read_glb_summary(path: str | os.PathLike) -> dict:
    """Re-import a ``.glb`` with pygltflib and summarise what players will see.

    returns : dict with joint_count, joint_names, vertex_count, weights (V, 4) float32, joints (V, 4),
              inverse_bind_matrices (J, 4, 4) row-major, keyframe_times (T,), frame_count, channel_count
    """
    from pygltflib import GLTF2

    gltf = GLTF2().load_binary(str(path))
    blob = gltf.binary_blob()
    skin = gltf.skins[0]
    prim = gltf.meshes[0].primitives[0]
    anim = gltf.animations[0]
    times = _accessor_array(gltf, blob, anim.samplers[0].input)
    ibm = _accessor_array(gltf, blob, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    return {
        "joint_count": len(skin.joints),
        "joint_names": [gltf.nodes[n].name for n in skin.joints],
        "vertex_count": gltf.accessors[prim.attributes.POSITION].count,
        "weights": _accessor_array(gltf, blob, prim.attributes.WEIGHTS_0),
        "joints": _accessor_array(gltf, blob, prim.attributes.JOINTS_0),
        "inverse_bind_matrices": ibm,
        "keyframe_times": np.asarray(times),
        "frame_count": int(len(times)),
        "channel_count": len(anim.channels),
    }
