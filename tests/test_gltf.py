"""glTF export: Khronos validator (node), pure-Python re-import, and the node hierarchy reproducing our FK."""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.io.gltf import GLTF_FROM_CAMERA, Skin, build_gltf, read_glb_summary, write_glb
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.records import MotionSkeleton
from transfer4d.transfer.bone_heat import bone_heat_weights, limit_influences
from transfer_fixtures import bend_motion, chain_skeleton, tube_mesh

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / "node_modules" / "gltf-validator"
SCRIPT = ROOT / "tests" / "gltf_validate.mjs"
T = 12


@pytest.fixture(scope="module")
def rig():
    V, F = tube_mesh(length=2.0, radius=0.2, max_edge=0.15)
    P, parents = chain_skeleton(2.0, 3)
    P = P + np.array([0.1, -0.2, 2.5])  # somewhere in front of the camera
    V = V + np.array([0.1, -0.2, 2.5])
    W = bone_heat_weights(V, F, P, parents).weights
    joints, weights = limit_influences(W, 4)
    L = bend_motion(T, 3, joint=1, max_angle=1.2)
    L[:, 0] = axis_angle_to_matrix(np.linspace(0, 0.5, T)[:, None] * np.array([0.0, 1.0, 0.0]))
    root = P[0] + np.linspace(0, 1, T)[:, None] * np.array([0.3, 0.0, 0.1])
    skeleton = MotionSkeleton(("hip", "knee", "foot"), parents, P, L, root,
                              forward_kinematics(parents, P, L, root)[..., :3, 3])  # fmt: skip
    return dict(vertices=V, faces=F, skeleton=skeleton, skin=Skin(joints, weights))


@pytest.fixture(scope="module")
def glb(rig, tmp_path_factory):
    return write_glb(tmp_path_factory.mktemp("glb") / "rig.glb", fps=30.0, **rig)


def test_khronos_validator_reports_no_errors(glb):
    if not VALIDATOR.is_dir():
        pytest.skip("node_modules/gltf-validator absent: run `npm ci` at the repository root")
    node = shutil.which("node")
    if node is None:
        pytest.fail("node_modules is installed but `node` is not on PATH")
    run = subprocess.run([node, str(SCRIPT), str(glb)], capture_output=True, text=True, timeout=120)
    assert run.returncode in (0, 1), run.stderr
    report = json.loads(run.stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]
    info = report["info"]
    assert info["animationCount"] == 1 and info["hasSkins"] and info["drawCallCount"] == 1
    assert info["maxInfluences"] == 4


def test_reimport_joints_weights_frames(glb, rig):
    s = read_glb_summary(glb)
    assert s["joint_count"] == 3 and s["joint_names"] == ["hip", "knee", "foot"]
    assert s["vertex_count"] == rig["vertices"].shape[0]
    assert np.allclose(s["weights"].sum(1), 1.0, atol=1e-6)
    assert np.array_equal(s["joints"], rig["skin"].joints)
    assert s["frame_count"] == T and np.allclose(s["keyframe_times"], np.arange(T) / 30.0)
    assert s["channel_count"] == 2 * 3
    rest_g = rig["skeleton"].rest_joint_positions @ GLTF_FROM_CAMERA.T
    assert np.allclose(s["inverse_bind_matrices"][:, :3, 3], -rest_g, atol=1e-6)
    assert np.allclose(s["inverse_bind_matrices"][:, :3, :3], np.eye(3))


def test_node_hierarchy_reproduces_forward_kinematics(glb, rig):
    """Evaluate the glTF nodes (T·R per node, parent chain) at every keyframe; compare with our FK."""
    from pygltflib import GLTF2
    from scipy.spatial.transform import Rotation

    gltf = GLTF2().load_binary(str(glb))
    blob = gltf.binary_blob()
    from transfer4d.io.gltf import _accessor_array

    anim = gltf.animations[0]
    joint_nodes = gltf.skins[0].joints
    rot = {}
    tra = {}
    for ch in anim.channels:
        out = _accessor_array(gltf, blob, anim.samplers[ch.sampler].output)
        (rot if ch.target.path == "rotation" else tra)[ch.target.node] = np.asarray(out, dtype=np.float64)
    parent_of = {c: n for n, node in enumerate(gltf.nodes) for c in (node.children or [])}
    sk = rig["skeleton"]
    world_ref = forward_kinematics(sk.joint_parents, sk.rest_joint_positions, sk.local_rotations, sk.root_translations)
    C = GLTF_FROM_CAMERA
    for t in range(T):
        world = {}
        for node in joint_nodes:  # parents first (skeleton order)
            M = np.eye(4)
            M[:3, :3] = Rotation.from_quat(rot[node][t]).as_matrix()
            M[:3, 3] = tra[node][t]
            p = parent_of.get(node)
            world[node] = world[p] @ M if p in world else M
        for j, node in enumerate(joint_nodes):
            ref = np.eye(4)
            ref[:3, :3] = C @ world_ref[t, j, :3, :3] @ C
            ref[:3, 3] = C @ world_ref[t, j, :3, 3]
            assert np.allclose(world[node], ref, atol=1e-5)


def test_quaternions_continuous_and_unit(glb):
    from pygltflib import GLTF2

    from transfer4d.io.gltf import _accessor_array

    gltf = GLTF2().load_binary(str(glb))
    blob = gltf.binary_blob()
    anim = gltf.animations[0]
    for ch in anim.channels:
        if ch.target.path != "rotation":
            continue
        q = np.asarray(_accessor_array(gltf, blob, anim.samplers[ch.sampler].output), dtype=np.float64)
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        assert np.all((q[1:] * q[:-1]).sum(1) >= 0)


def test_errors(rig, tmp_path):
    with pytest.raises(InputError, match=r"\.glb"):
        write_glb(tmp_path / "x.gltf", **rig)
    bad = dict(rig, skin=Skin(rig["skin"].joints, rig["skin"].weights[:, :3]))
    with pytest.raises(ShapeError):
        build_gltf(**bad)
    with pytest.raises(ShapeError):  # the record refuses a skeleton whose names do not fit
        replace(rig["skeleton"], joint_names=("a", "b"))


_BLENDER_CHECK = """
import sys, bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[1])
arm = [o for o in bpy.data.objects if o.type == "ARMATURE"][0]
mesh = max((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: len(o.data.vertices))
sums = [sum(g.weight for g in v.groups) for v in mesh.data.vertices]
act = bpy.data.actions[0]
fps = bpy.context.scene.render.fps
print("RESULT", len(arm.data.bones), len(mesh.data.vertices), min(sums), max(sums),
      (act.frame_range[1] - act.frame_range[0]) / fps)
"""


@pytest.mark.slow
def test_blender_imports_armature_weights_and_action(glb, rig, tmp_path):
    """Import into Blender (``bpy``, 374 MB wheel, not a project dependency): set T4D_BPY_PYTHON to a Python
    that has it, or install bpy into the environment running the tests."""
    import importlib.util
    import os
    import sys

    python = sys.executable if importlib.util.find_spec("bpy") else os.environ.get("T4D_BPY_PYTHON")
    if not python:
        pytest.skip("bpy not installed here and T4D_BPY_PYTHON not set")
    script = tmp_path / "check.py"
    script.write_text(_BLENDER_CHECK)
    run = subprocess.run([python, str(script), str(glb)], capture_output=True, text=True, timeout=300)
    line = [x for x in run.stdout.splitlines() if x.startswith("RESULT")]
    assert line, run.stdout + run.stderr
    bones, verts, wmin, wmax, seconds = line[0].split()[1:]
    assert int(bones) == 3 and int(verts) == rig["vertices"].shape[0]
    assert abs(float(wmin) - 1) < 1e-5 and abs(float(wmax) - 1) < 1e-5
    assert abs(float(seconds) - (T - 1) / 30.0) < 1e-3
