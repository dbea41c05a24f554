"""Plausibility of an animated target: edge stretch against the bind pose, on a hand-made skinned bar."""

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.metrics.transfer import edge_stretch, mesh_edges, stretch_metrics
from transfer4d.records import MotionSkeleton
from transfer4d.transfer.retarget import deform

PARENTS = np.array([-1, 0, 1])
REST = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])


def _bar(n=41, radius=0.05, sides=8):
    """A closed square-ish tube along x from 0 to 1: (V, 3) vertices, (F, 3) faces, (V, 3) smooth LBS weights
    over the 3 joints (the leaf gets none)."""
    x = np.linspace(0.0, 1.0, n)
    a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    V = np.stack(
        [np.repeat(x, sides), radius * np.tile(np.cos(a), n), radius * np.tile(np.sin(a), n)], axis=1
    )
    faces = []
    for i in range(n - 1):
        for k in range(sides):
            p, q = i * sides + k, i * sides + (k + 1) % sides
            faces += [[p, q, q + sides], [p, q + sides, p + sides]]
    w1 = np.clip((V[:, 0] - 0.4) / 0.2, 0.0, 1.0)  # blend over 0.4–0.6 m around the middle joint
    W = np.stack([1.0 - w1, w1, np.zeros_like(w1)], axis=1)
    return V, np.array(faces), W


def _motion(angles_deg, root_offset=(0.0, 0.0, 0.0)):
    T = len(angles_deg)
    local = np.tile(np.eye(3), (T, 3, 1, 1))
    local[:, 1] = axis_angle_to_matrix(np.radians(angles_deg)[:, None] * np.array([0.0, 0.0, 1.0]))
    root = np.tile(REST[0] + np.asarray(root_offset), (T, 1))
    world = forward_kinematics(PARENTS, REST, local, root)
    return MotionSkeleton(
        joint_names=("root", "mid", "tip"),
        joint_parents=PARENTS,
        rest_joint_positions=REST,
        local_rotations=local,
        root_translations=root,
        joint_positions=world[..., :3, 3],
    )


def test_mesh_edges_are_unique_and_sorted():
    E = mesh_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    assert E.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]


def test_mesh_edges_match_row_unique_and_stretch_matches_the_log_form_on_a_random_mesh():
    rng = np.random.default_rng(3)
    F = rng.integers(0, 500, size=(900, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    rows = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    assert np.array_equal(mesh_edges(F), rows)
    V = rng.normal(size=(500, 3))
    moved = V[None] * rng.uniform(0.5, 2.0, size=(3, 500, 1))
    s = edge_stretch(V, F, moved)
    length = np.linalg.norm(moved[:, rows[:, 1]] - moved[:, rows[:, 0]], axis=2)
    factor = np.exp(np.abs(np.log(length / np.linalg.norm(V[rows[:, 1]] - V[rows[:, 0]], axis=1))))
    assert np.allclose(s.p99_per_frame, np.percentile(factor, 99, axis=1), rtol=1e-12)
    assert np.allclose(s.max_per_frame, factor.max(axis=1), rtol=1e-12)


def test_rigid_motion_and_rest_give_exactly_one():
    V, F, W = _bar()
    moved = deform(_motion([0.0, 0.0], root_offset=(0.3, -0.1, 2.0)), V, W)
    s = edge_stretch(V, F, moved)
    assert np.allclose(s.p99_per_frame, 1.0) and s.max == pytest.approx(1.0)
    assert np.allclose(s.vertex_stretch, 1.0)


def test_a_bend_stays_near_one_and_a_dragged_bone_is_large():
    V, F, W = _bar()
    bent = deform(_motion([0.0, 30.0, 60.0]), V, W)
    s = edge_stretch(V, F, bent)
    # LBS bend: mild compression on the inner side of the joint only (1.14× at 30°, 1.37× at 60°)
    assert s.worst_frame == 2 and 1.0 < s.p99_per_frame[1] < 1.2 and s.p99_worst < 1.5
    # a bone dragged away: the vertices it dominates are moved 0.3 m off the bar, the rest stay
    dragged = V.copy()[None].repeat(2, axis=0)
    dragged[1] += (W[:, 1:2] > 0.5) * np.array([0.0, 0.3, 0.0])
    d = edge_stretch(V, F, dragged)
    assert d.worst_frame == 1 and d.p99_worst > 3.0 and d.max > d.p99_worst
    assert d.p99_per_frame[0] == pytest.approx(1.0)
    # the spiked vertices are the blend region's, dominated by the joints around it
    dominant = np.argmax(W, axis=1)
    m = stretch_metrics(d, dominant, ("root", "mid", "tip"))
    assert m.stretch_p99_worst == pytest.approx(d.p99_worst) and m.stretch_worst_frame == 1
    assert set(m.stretch_worst_joints) <= {"root", "mid"} and m.stretch_worst_joints
    spiked = d.vertex_stretch > 2.0
    assert spiked.any() and np.all((V[spiked, 0] > 0.45) & (V[spiked, 0] < 0.55))  # at the cut
    assert m.stretched_vertices_pct == pytest.approx(100.0 * spiked.mean())


def test_shrinking_counts_like_stretching():
    V, F, _ = _bar()
    s = edge_stretch(V, F, (0.5 * V)[None])
    assert s.p99_worst == pytest.approx(2.0)


def test_shape_mismatch_is_an_error():
    V, F, _ = _bar()
    with pytest.raises(ShapeError):
        edge_stretch(V, F, V[None, :-1])


def test_transfer_metrics_record_round_trips_and_names_the_file_when_malformed(tmp_path):
    from transfer4d.artefacts import write_json
    from transfer4d.errors import ArtefactError
    from transfer4d.metrics.transfer import GroundTruthComparison, TransferMetrics, load_transfer_metrics

    V, F, W = _bar()
    d = edge_stretch(V, F, V[None].repeat(2, axis=0))
    gt = V[None].repeat(2, axis=0)
    record = TransferMetrics(
        joints_embedded_pct=75.0, seconds={"embed": 1.5, "weights": 0.5},
        plausibility=stretch_metrics(d, np.argmax(W, axis=1), ("root", "mid", "tip")),
        ground_truth=GroundTruthComparison.of(gt + 0.01, gt, None), peak_rss_mb=200.0, target="bar",
        result="out/result.glb", fps=30.0, source_frame=4, rest_frame=0, joints=3, frames=2, retarget="delta",
        report={"a": 1},
    )  # fmt: skip
    data = record.to_json()
    # the file's flat layout: stretch and ground-truth keys at the top, as the bench, batch and viewer read them
    assert data["stretch_p99_worst"] == 1.0 and data["re_rel"] > 0 and data["protocol"] is None
    path = write_json(tmp_path / "transfer_metrics.json", {**data, "settings_hash": "abc"})
    back = load_transfer_metrics(path)
    assert back == record and back.total_seconds == 2.0
    without_truth = TransferMetrics(**{**record.__dict__, "ground_truth": None})
    assert "re_rel" not in without_truth.to_json()
    assert TransferMetrics.from_json(without_truth.to_json()).ground_truth is None
    # a self-transfer's seen-surface fields round-trip; files written before them load with None
    from dataclasses import replace

    seen = replace(record, ground_truth=replace(record.ground_truth, lpe_rel_seen=0.01, seen_points=9,
                                                seen_area_pct=25.0))  # fmt: skip
    assert TransferMetrics.from_json(seen.to_json()) == seen
    before = {k: v for k, v in seen.to_json().items() if k not in ("lpe_rel_seen", "seen_points", "seen_area_pct")}
    assert TransferMetrics.from_json(before).ground_truth.lpe_rel_seen is None
    with pytest.raises(ArtefactError, match="'seen_points' is 2.5, not int"):
        TransferMetrics.from_json({**seen.to_json(), "seen_points": 2.5})
    # a file written before --rest-frame: the rest was the source frame
    older = {k: v for k, v in data.items() if k != "rest_frame"}
    assert TransferMetrics.from_json(older).rest_frame == 4
    for broken, message in (({**data, "fps": "fast"}, "'fps' is 'fast', not float"),
                            ({k: v for k, v in data.items() if k != "joints"}, "no 'joints'"),
                            ([1, 2], "not a JSON object")):  # fmt: skip
        write_json(path, broken)
        with pytest.raises(ArtefactError, match=message) as err:
            load_transfer_metrics(path)
        assert str(path) in str(err.value)


def _two_patches():
    """Two unit squares (2 triangles each) 1 m apart; the camera's 4 × 4 image shows only the first."""
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    V = np.vstack([quad, quad + [3.0, 0, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    pixel_face = -np.ones((4, 4), dtype=np.int32)
    pixel_face[:2, :] = 0
    pixel_face[2:, :] = 1
    rng = np.random.default_rng(0)
    bary = rng.dirichlet(np.ones(3), size=(4, 4)).astype(np.float32)
    vertex_pixel = np.array([[r, c] for r in range(4) for c in range(4)] + [[-1, -1]])  # the last: fused
    return V, F, pixel_face, bary, vertex_pixel


def test_seen_surface_error_compares_only_the_points_the_camera_saw():
    from transfer4d.metrics.transfer import local_pose_error, seen_surface_error

    V, F, pixel_face, bary, vertex_pixel = _two_patches()
    T = 3
    angle = np.linspace(0, 0.6, T)
    gt = np.stack([V @ axis_angle_to_matrix(np.array([0.0, 0.0, a])).T for a in angle])
    hidden_wrong = gt.copy()
    hidden_wrong[:, 4:] += np.array([0.0, 0.0, 0.5]) * np.arange(T)[:, None, None]  # the unseen patch lifts
    args = (F, vertex_pixel, pixel_face, bary)
    seen = seen_surface_error(hidden_wrong, gt, *args, diagonal=1.0)
    assert local_pose_error(hidden_wrong, gt, diagonal=1.0).mean() > 0.05
    assert seen["lpe_rel_seen"] < 1e-9 and seen["seen_points"] == 16 and abs(seen["seen_area_pct"] - 50.0) < 1e-9
    seen_wrong = gt.copy()
    seen_wrong[:, 2] += np.array([0.0, 0.0, 0.3]) * np.arange(T)[:, None]  # a seen corner bends away
    assert seen_surface_error(seen_wrong, gt, *args, diagonal=1.0)["lpe_rel_seen"] > 0.01
    # vertices the target's preparation dropped (NaN) leave out the points on their faces
    dropped = hidden_wrong.copy()
    dropped[:, 2] = np.nan  # in both seen faces
    assert seen_surface_error(dropped, gt, *args, diagonal=1.0)["lpe_rel_seen"] is None
    dropped[:, 2] = gt[:, 2]
    dropped[:, 3] = np.nan  # in face 1 only
    partial = seen_surface_error(dropped, gt, *args, diagonal=1.0)
    assert partial["seen_points"] == 8 and partial["lpe_rel_seen"] < 1e-9
