"""Image-flow correspondences (track/flow.py) and their term in the Gauss–Newton energy, on a hand-made case with
known motion: a 10 cm swing of a limb (a rod 5 cm thick, 25 cm in front of the body) that nearest-point
association from the previous pose gets wrong (nothing of the limb is within reach where it was)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from shape_fixtures import K, body_and_limb, render_depth
from transfer4d.camera import backproject_image
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.render.rasterize import rasterize
from transfer4d.track.deformation_graph import build_deformation_graph, deform_points
from transfer4d.track.depth_mesh import build_depth_mesh
from transfer4d.track.flow import (
    FlowSettings,
    Matches,
    _locally_consistent,
    confirmed_matches,
    flow_matches,
    frame_image,
    model_image,
    vertex_grey,
)
from transfer4d.track.solver import GNSettings, GraphRegistration
from transfer4d.track.target import TargetFrame

SWING = np.array([0.10, 0.0, 0.0])  # the limb's motion between the frames, metres


@pytest.fixture(scope="module")
def swing():
    depth0, mask0 = render_depth(body_and_limb(np.zeros(3)))
    depth1, mask1 = render_depth(body_and_limb(SWING))
    return depth0, mask0, depth1, mask1


def _match(previous, depth0, mask0, depth1, mask1, *, colors=(None, None), settings=FlowSettings()):
    """flow_matches between two rendered frames (the targets and images built as run_track does)."""
    first, target = TargetFrame.from_depth(depth0, mask0, K), TargetFrame.from_depth(depth1, mask1, K)
    image0, image1 = frame_image(first, colors[0]), frame_image(target, colors[1])
    return flow_matches(previous, depth0, mask0, image0, target, image1, settings=settings), target


def _truth(points: np.ndarray) -> np.ndarray:
    """Where source points (frame 0) are in frame 1: the limb (in front, z < 1.4 m) swung, the body still."""
    return points + np.where(points[:, 2:3] < 1.4, SWING, 0.0)


def test_depth_shading_image_has_texture_inside_the_mask(swing):
    depth0, mask0, _, _ = swing
    target = TargetFrame.from_depth(depth0, mask0, K)
    image = frame_image(target)
    assert image.dtype == np.uint8 and (image[~target.valid] == 0).all()
    assert image[target.valid].min() >= 16 and image[target.valid].std() > 20.0  # stretched over the object


def test_flow_matches_follow_a_limb_swing_that_nearest_points_miss(swing):
    depth0, mask0, depth1, mask1 = swing
    previous = backproject_image(depth0, K)[mask0]
    m, target = _match(previous, depth0, mask0, depth1, mask1, settings=FlowSettings(max_matches=100000))
    assert m.count > 0.5 * previous.shape[0] and m.considered >= m.count
    on_limb = m.vertex_ids[previous[m.vertex_ids, 2] < 1.4]
    assert on_limb.size > 200
    flow_error = np.linalg.norm(m.points[np.isin(m.vertex_ids, on_limb)] - _truth(previous[on_limb]), axis=1)
    _, nearest = target.tree.query(previous[on_limb])
    nearest_error = np.linalg.norm(target.points[nearest] - _truth(previous[on_limb]), axis=1)
    assert np.median(flow_error) < 0.01, np.median(flow_error)
    assert np.median(nearest_error) > 0.04, np.median(nearest_error)


def test_consistency_filter_drops_a_match_that_disagrees_with_its_neighbours():
    rng = np.random.default_rng(0)
    positions = rng.uniform(-0.2, 0.2, size=(400, 3))
    displacement = 0.05 * positions[:, [1, 0, 2]] + [0.02, 0.0, 0.0]  # smooth motion
    displacement[17] += [0.0, 0.12, 0.0]  # a wrong match: 12 cm off its neighbours' motion
    keep = _locally_consistent(positions, displacement, FlowSettings(consistency_m=0.03))
    assert not keep[17] and keep.sum() == 399


def _registration(swing, settings: GNSettings):
    depth0, mask0, depth1, mask1 = swing
    mesh = build_depth_mesh(depth0, mask0, K)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05)
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, settings, seed=0)
    target = TargetFrame.from_depth(depth1, mask1, K)
    return mesh, graph, reg, target


def _error(mesh, graph, R, T) -> tuple[float, float]:
    """Median error (metres) of the limb's vertices and of the body's."""
    moved = deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, T)
    error = np.linalg.norm(moved - _truth(mesh.vertices), axis=1)
    limb = mesh.vertices[:, 2] < 1.4
    return float(np.median(error[limb])), float(np.median(error[~limb]))


def test_registration_with_flow_matches_recovers_the_swing(swing):
    depth0, mask0, depth1, _ = swing
    mesh, graph, reg, target = _registration(swing, GNSettings(iterations=15))
    N = graph.num_nodes
    R0, T0 = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))
    R, T, _ = reg.register(target, R0, T0)
    without, _ = _error(mesh, graph, R, T)
    target.matches, _ = _match(mesh.vertices, depth0, mask0, depth1, target.mask)
    R, T, _ = reg.register(target, R0, T0)
    with_flow, body = _error(mesh, graph, R, T)
    assert without > 0.05, without  # nearest points leave the limb behind
    assert with_flow < 0.01 and body < 0.005, (with_flow, body, without)


def test_wrong_matches_are_outweighed_not_followed(swing):
    """A fifth of the matches point 12 cm away from the true motion: the fit follows the others."""
    mesh, graph, reg, target = _registration(swing, GNSettings(iterations=15))
    rng = np.random.default_rng(1)
    vid = np.sort(rng.choice(mesh.num_vertices, 1500, replace=False))
    points = _truth(mesh.vertices[vid])
    wrong = rng.random(vid.size) < 0.2
    offsets = rng.normal(size=(int(wrong.sum()), 3))
    points[wrong] += 0.12 * offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
    target.matches = Matches(vid, points, vid.size)
    N = graph.num_nodes
    R, T, _ = reg.register(target, np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)))
    assert max(_error(mesh, graph, R, T)) < 0.01
    residual = reg.match_residuals(target.matches, R, T)
    assert np.median(residual[wrong]) > 0.08 and np.median(residual[~wrong]) < 0.01


# --- the colour path: a textured ball turning 15° about its vertical axis between two frames ----------------------
# Its outline does not move, so depth (and a shading of it) says nothing about the turn; only colour does. At 30°
# in one frame (38 px at the front, this image scale) DIS on this texture fails too: coarse-to-fine flow sees the
# static outline, not the texture, at its coarse levels (measured: 1% of pixels within 3 px, against 83% at 15°).
BALL_CENTRE = np.array([0.0, 0.0, 1.2])
TURN = axis_angle_to_matrix(np.array([0.0, np.deg2rad(15.0), 0.0]))  # about the camera's vertical (y) axis


@pytest.fixture(scope="module")
def ball_turn():
    """Depth, mask and colour of a 0.25 m ball with an albedo fixed to its surface, before and after the turn."""
    from transfer4d.synth.texture import vertex_colors

    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.25)
    albedo = vertex_colors(ball.vertices, seed=2).astype(np.float64)
    frames = []
    for R in (np.eye(3), TURN):
        r = rasterize(ball.vertices @ R.T + BALL_CENTRE, ball.faces, K, 320, 320)
        on = r.face_id >= 0
        color = np.zeros((320, 320, 3), dtype=np.uint8)
        color[on] = np.rint(np.einsum("nk,nkc->nc", r.bary[on], albedo[ball.faces[r.face_id[on]]]))
        frames.append((r.depth_m, on, color))
    return frames


def _turned(points: np.ndarray) -> np.ndarray:
    return (points - BALL_CENTRE) @ TURN.T + BALL_CENTRE


def test_colour_flow_follows_a_turn_that_depth_shading_and_nearest_points_miss(ball_turn):
    (depth0, mask0, color0), (depth1, mask1, color1) = ball_turn
    previous = backproject_image(depth0, K)[mask0]
    settings = FlowSettings(max_matches=100000)
    colour, target = _match(previous, depth0, mask0, depth1, mask1, colors=(color0, color1), settings=settings)
    shading, _ = _match(previous, depth0, mask0, depth1, mask1, settings=settings)
    assert colour.count > 0.3 * previous.shape[0]

    def error(m):
        return np.median(np.linalg.norm(m.points - _turned(previous[m.vertex_ids]), axis=1))

    _, nearest = target.tree.query(previous)
    nearest_error = np.median(np.linalg.norm(target.points[nearest] - _turned(previous), axis=1))
    assert error(colour) < 0.005 and nearest_error > 0.04, (error(colour), nearest_error)
    # shading is not fixed to a turning surface (it follows the camera): its flow is wrong or filtered out
    assert shading.count < 0.5 * colour.count or error(shading) > 2 * error(colour), (shading.count, error(shading))


def test_registration_with_colour_matches_recovers_the_turn(ball_turn):
    (depth0, mask0, color0), (depth1, mask1, color1) = ball_turn
    mesh = build_depth_mesh(depth0, mask0, K)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05)
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(iterations=15), seed=0)
    target = TargetFrame.from_depth(depth1, mask1, K)
    N = graph.num_nodes
    R0, T0 = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))

    def error(R, T):
        moved = deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, T)
        return float(np.median(np.linalg.norm(moved - _turned(mesh.vertices), axis=1)))

    without = error(*reg.register(target, R0, T0)[:2])
    target.matches, _ = _match(mesh.vertices, depth0, mask0, depth1, mask1, colors=(color0, color1))
    with_colour = error(*reg.register(target, R0, T0)[:2])
    assert without > 0.04 and with_colour < 0.005, (with_colour, without)


# --- the model as the flow's reference: rendered at the predicted pose with the colour it was first seen with --


def test_model_image_renders_depth_mask_and_the_vertex_colours():
    # a 0.4 m square 1.5 m away, split in two triangles; grey 0 at one corner leaves its triangle out
    square = np.array([[-0.2, -0.2, 1.5], [0.2, -0.2, 1.5], [0.2, 0.2, 1.5], [-0.2, 0.2, 1.5]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    depth, mask, image = model_image(square, faces, np.array([100, 100, 100, 100], np.uint8), K, (320, 320))
    assert np.allclose(depth[mask], 1.5) and (depth[~mask] == 0).all()
    assert abs(mask.sum() - (0.4 * 400 / 1.5) ** 2) < 0.05 * mask.sum()  # the square's projected area
    assert (image[mask] == 100).all() and (image[~mask] == 0).all()
    depth, half, image = model_image(square, faces, np.array([50, 100, 150, 0], np.uint8), K, (320, 320))
    assert abs(half.sum() - mask.sum() / 2) < 0.05 * mask.sum()
    assert image[half].min() >= 50 and image[half].max() <= 150 and image[half].std() > 10  # interpolated
    assert (vertex_grey(image, np.array([[160, 160], [-1, -1]])) == [image[160, 160], 0]).all()


def _turning_ball_capture(frames: int, step_deg: float):
    """A textured ball turning ``step_deg`` per frame about its vertical axis: a capture with colour and masks, and
    the rotation of each frame."""
    from transfer4d.records import Capture
    from transfer4d.synth.texture import vertex_colors

    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.25)
    albedo = vertex_colors(ball.vertices, seed=2).astype(np.float64)
    depth, masks, colors, turns = [], [], [], []
    for t in range(frames):
        R = axis_angle_to_matrix(np.array([0.0, np.deg2rad(step_deg) * t, 0.0]))
        r = rasterize(ball.vertices @ R.T + BALL_CENTRE, ball.faces, K, 320, 320)
        on = r.face_id >= 0
        color = np.zeros((320, 320, 3), dtype=np.uint8)
        color[on] = np.rint(np.einsum("nk,nkc->nc", r.bary[on], albedo[ball.faces[r.face_id[on]]]))
        depth.append(r.depth_m.astype(np.float32))
        masks.append(on)
        colors.append(color)
        turns.append(R)
    names = tuple(f"frame_{t:06d}" for t in range(frames))
    capture = Capture(np.stack(depth), K, names, np.stack(masks), np.ones(frames, dtype=bool), color=np.stack(colors))
    return capture, turns


def test_flow_from_the_rendered_model_does_not_drift_where_frame_to_frame_flow_does():
    # 36° in nine steps of 4°: the ball's outline never moves, so only the colour says it turns. Frame-to-frame
    # flow adds each frame's error to the last (measured: 1 mm per frame); the model keeps its colours, so its
    # flow measures the whole error of the predicted pose each frame (measured: ≤ 2.3 mm to the end)
    from transfer4d.track.settings import TrackSettings
    from transfer4d.track.track import run_track

    capture, turns = _turning_ball_capture(10, 4.0)
    errors = {}
    for reference in ("previous", "model"):
        settings = TrackSettings(metrics=False, flow_settings=FlowSettings(gate_m=0.0, reference=reference))
        track = run_track(capture, settings=settings).track
        truth = (track.vertices - BALL_CENTRE) @ turns[-1].T + BALL_CENTRE
        errors[reference] = float(np.median(np.linalg.norm(track.trajectory[-1] - truth, axis=1)))
    assert errors["model"] < 0.004 and errors["previous"] > 2 * errors["model"], errors


def test_confirmed_matches_take_the_model_where_the_frame_to_frame_flow_agrees():
    model = Matches(np.array([0, 1, 2]), np.array([[0.0, 0, 1], [1.0, 0, 1], [2.0, 0, 1]]))
    local = Matches(np.array([1, 2, 3]), np.array([[1.01, 0, 1], [2.5, 0, 1], [3.0, 0, 1]]), considered=7)
    out, from_model = confirmed_matches(model, local, 0.03)
    assert out.vertex_ids.tolist() == [1, 2, 3] and out.considered == 7 and from_model == 1
    # vertex 1: confirmed (1 cm apart) → the model's point; 2: 50 cm apart → the local one; 3: no model match;
    # 0: no local match to confirm it → dropped
    assert np.allclose(out.points, [[1.0, 0, 1], [2.5, 0, 1], [3.0, 0, 1]])


def test_flow_reference_is_checked():
    from transfer4d.errors import InputError

    with pytest.raises(InputError, match="reference"):
        FlowSettings(reference="keyframe")


def test_the_flow_runs_the_descent_iterations_it_is_given():
    """DIS refines each scale's patches by gradient descent; with a single iteration it never reaches a 30 px
    shift of a textured block, with the colour default (50, twice the medium preset's) it finds it exactly."""
    from scipy import ndimage

    from transfer4d.errors import InputError
    from transfer4d.track.flow import image_flow

    rng = np.random.default_rng(0)
    texture = ndimage.gaussian_filter(rng.uniform(0, 255, (240, 320)), 2.0)
    texture = 30 + 200 * (texture - texture.min()) / np.ptp(texture)
    a, b = np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8)
    a[60:150, 40:90] = texture[60:150, 40:90]
    b[60:150, 70:120] = texture[60:150, 40:90]

    def error(**kw) -> float:
        forward, _ = image_flow(a, b, **kw)
        return float(np.median(np.linalg.norm(forward[65:145, 45:85] - [30.0, 0.0], axis=-1)))

    assert error(descent_iterations=FlowSettings().color_descent_iterations) < 0.5
    assert error() < 0.5  # the preset's own 25
    assert error(descent_iterations=1) > 10.0
    with pytest.raises(InputError, match="color_descent_iterations"):
        FlowSettings(color_descent_iterations=0)
