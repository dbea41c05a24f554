"""The per-frame strategies' choice (track.frame_fit): when a frame is distant, which fit is kept, and the depth
agreement that tells motion from new surface."""

from dataclasses import replace

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.track.deformation_graph import build_deformation_graph
from transfer4d.track.depth_mesh import build_depth_mesh
from transfer4d.track.frame_fit import FrameFit, FrameFitter, depth_agreement
from transfer4d.track.settings import TrackSettings
from transfer4d.track.solver import RegistrationInfo
from transfer4d.track.target import TargetFrame

K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 15.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def plane_fitter():
    depth = np.full((30, 40), 1.0)
    mesh = build_depth_mesh(depth, np.ones_like(depth, bool), K, max_edge_m=0.05)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05)
    return FrameFitter(mesh, graph, TrackSettings(), K)


def _target(depth_m: float, cols: slice = slice(None)) -> TargetFrame:
    depth = np.zeros((30, 40))
    depth[:, cols] = depth_m
    return TargetFrame.from_depth(depth, depth > 0, K)


def test_depth_agreement_tells_a_pose_on_the_data_from_one_off_it(plane_fitter):
    v = plane_fitter.mesh.vertices  # a plane at 1 m filling the image
    assert depth_agreement(v, _target(1.0), 0.05) == pytest.approx(1.0)
    # the object grew: the model still lies on the depth where it is seen (new surface elsewhere)
    half = v[v[:, 0] < 0]
    assert depth_agreement(half, _target(1.0), 0.05) == pytest.approx(1.0)
    # the object moved back by 20 cm, or sideways out from under the model: the start pose is off the data
    assert depth_agreement(v, _target(1.2), 0.05) == 0.0
    assert depth_agreement(v, _target(1.0, slice(30, 40)), 0.05) == pytest.approx(0.25, abs=0.03)
    assert depth_agreement(v - [0, 0, 2.0], _target(1.0), 0.05) == 0.0  # behind the camera: nothing seen


def _fit(fitter, strategy, quick, moved=None):
    """A canned fit: by default the source mesh moved 1 cm along x (rigid: no stretch)."""
    V = fitter.mesh.num_vertices
    info = RegistrationInfo(iterations=1, energy=np.zeros(2), inliers=V, rmse_m=0.0, seconds=0.0)
    moved = fitter.mesh.vertices + [0.01, 0.0, 0.0] if moved is None else moved
    return FrameFit(*_identity(fitter), moved, info, quick, strategy)


def _identity(fitter):
    """Node rotations (N, 3, 3) and translations (N, 3) that leave the source mesh where it is."""
    N = fitter.graph.num_nodes
    return np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))


def _choose(fitter, monkeypatch, fits, target, *, overlap=0.3, features=None):
    """``fit`` with canned strategy results ``fits`` = (local, distant-local, distant-global) and ``features``
    (the shape-match fit, None: too few matches); the start pose is the fitter's source mesh, the starting
    silhouette overlap ``overlap``. Returns (kept, tried) strategies."""
    local, *far = fits
    monkeypatch.setattr(fitter, "is_distant", lambda *a, **k: (overlap < fitter.settings.distant_iou, overlap))
    monkeypatch.setattr(fitter, "local", lambda *a, **k: local)
    monkeypatch.setattr(fitter, "distant", lambda *a, **k: list(far))
    monkeypatch.setattr(fitter, "wants_retry", lambda *a, **k: False)
    monkeypatch.setattr(fitter, "features", lambda *a, **k: features)
    monkeypatch.setattr(fitter, "_futile_tries", 0)  # each call a frame of its own: no futile tries before it
    start = fitter.mesh.vertices
    best, tried = fitter.fit(1, target, target.mask, *_identity(fitter), 1.0, start)
    return best.strategy, [f.strategy for f in tried]


def test_a_start_off_the_data_is_a_distant_frame_and_the_best_fit_wins(plane_fitter, monkeypatch):
    # the synthetic 25 px jump of test_track: local 0.485, stiff local 0.629, global 0.894
    fits = [_fit(plane_fitter, "local", 0.485), _fit(plane_fitter, "distant-local", 0.629),
            _fit(plane_fitter, "distant-global", 0.894)]  # fmt: skip
    moved = _target(1.3)  # the start pose is 30 cm off the observed depth
    assert _choose(plane_fitter, monkeypatch, fits, moved) == (
        "distant-global", ["local", "distant-local", "distant-global"]
    )


def test_a_start_on_the_data_with_new_surface_keeps_the_local_fit(plane_fitter, monkeypatch):
    # the real chicken lowering its head (frame 51): the global fit gained 0.1 of quick IoU by stretching the
    # mesh over surface it never had; the start pose lay on the observed depth, so the far fits are not tried
    fits = [_fit(plane_fitter, "local", 0.346), _fit(plane_fitter, "distant-local", 0.350),
            _fit(plane_fitter, "distant-global", 0.447)]  # fmt: skip
    assert _choose(plane_fitter, monkeypatch, fits, _target(1.0)) == ("local", ["local"])
    # with the agreement test off (0), the stretched fit would have been kept
    bare = FrameFitter(plane_fitter.mesh, plane_fitter.graph, TrackSettings(distant_agreement=0.0), K)
    assert _choose(bare, monkeypatch, fits, _target(1.0))[0] == "distant-global"


def test_the_distant_fits_run_only_when_the_local_fit_leaves_the_overlap_low(plane_fitter, monkeypatch):
    fits = [_fit(plane_fitter, "local", 0.6), _fit(plane_fitter, "distant-local", 0.9),
            _fit(plane_fitter, "distant-global", 0.95)]  # fmt: skip
    # the start overlapped little and is off the data, but the local fit mended it (≥ distant_iou 0.5)
    assert _choose(plane_fitter, monkeypatch, fits, _target(1.3)) == ("local", ["local"])
    # a later fit must be strictly better than the local one
    tie = [_fit(plane_fitter, "local", 0.4), _fit(plane_fitter, "distant-local", 0.4),
           _fit(plane_fitter, "distant-global", 0.4)]  # fmt: skip
    assert _choose(plane_fitter, monkeypatch, tie, _target(1.3))[0] == "local"


def test_the_shape_match_fit_must_beat_the_others_by_a_margin(plane_fitter, monkeypatch):
    # the real gallop from the front, every second frame dropped, frame 11: a wrong shape-match fit covered the
    # silhouette a little better (0.769 against 0.743) and lost a leg
    fits = [_fit(plane_fitter, "local", 0.743), _fit(plane_fitter, "distant-local", 0.70),
            _fit(plane_fitter, "distant-global", 0.72)]  # fmt: skip
    moved = _target(1.3)
    wrong = _fit(plane_fitter, "features", 0.769)
    # (the local fit leaves the overlap above distant_iou: not distant; poor and off the depth: shape matches)
    assert _choose(plane_fitter, monkeypatch, fits, moved, features=wrong) == ("local", ["local", "features"])
    better = _fit(plane_fitter, "features", 0.80)
    assert _choose(plane_fitter, monkeypatch, fits, moved, features=better)[0] == "features"


def _retried(fitter, monkeypatch, target, features_quick=None):
    """``fit`` of a frame whose local fit (the source mesh itself, quick check 0.6) dropped from 0.95 in the frame
    before, with a canned retry (0.9) and shape-match fit (``features_quick``, None: too few matches); returns
    (kept, tried) strategies."""
    mesh = fitter.mesh
    info = RegistrationInfo(iterations=1, energy=np.zeros(2), inliers=mesh.num_vertices, rmse_m=0.0, seconds=0.0)
    local = FrameFit(*_identity(fitter), mesh.vertices, info, 0.6, "local")
    monkeypatch.setattr(fitter, "is_distant", lambda *a, **k: (False, 0.9))
    monkeypatch.setattr(fitter, "local", lambda *a, **k: local)
    monkeypatch.setattr(fitter, "retry", lambda *a, **k: _fit(fitter, "retry", 0.9))
    features = None if features_quick is None else _fit(fitter, "features", features_quick)
    monkeypatch.setattr(fitter, "features", lambda *a, **k: features)
    best, tried = fitter.fit(1, target, target.mask, *_identity(fitter), 0.95, mesh.vertices)
    return best.strategy, [f.strategy for f in tried]


def test_a_sudden_drop_is_retried_only_where_the_local_fit_is_off_the_depth(plane_fitter, monkeypatch):
    # the real gallop at every second frame: the quick check drops by 0.05–0.2 where a leg swings into surface the
    # source frame never saw, with the local fit on the depth (agreement 0.90–0.97); a retry took ~3 s a frame and
    # was never better. Off the depth (the 25 px jump of test_track), the retry is what recovers the frame.
    assert plane_fitter.settings.retry_agreement == 0.85
    assert _retried(plane_fitter, monkeypatch, _target(1.0)) == ("local", ["local"])
    assert _retried(plane_fitter, monkeypatch, _target(1.3)) == ("retry", ["local", "retry"])
    always = FrameFitter(plane_fitter.mesh, plane_fitter.graph, TrackSettings(retry_agreement=1.0), K)
    assert _retried(always, monkeypatch, _target(1.0)) == ("retry", ["local", "retry"])


def test_a_drop_on_the_depth_gets_shape_matches_until_they_prove_futile(monkeypatch):
    # the real wolf's key poses on depth alone: a drop with the fit on the depth (0.86–0.90) was a lost leg that
    # the shape-match fit found (0.698 → 0.773); on the gallop none of the drops was, and each try costs ≈ 1 s,
    # so after ``feature_patience`` tries in a row that are not kept, such drops get none until one is kept
    depth = np.full((30, 40), 1.0)
    mesh = build_depth_mesh(depth, np.ones_like(depth, bool), K, max_edge_m=0.05)
    fitter = FrameFitter(mesh, build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05), TrackSettings(), K)
    on_depth = _target(1.0)
    assert _retried(fitter, monkeypatch, on_depth, features_quick=0.75) == ("features", ["local", "features"])
    futile = [_retried(fitter, monkeypatch, on_depth, features_quick=0.61) for _ in range(3)]
    assert futile == [("local", ["local", "features"])] * 2 + [("local", ["local"])]
    # off the depth the retry runs and the shape matches are tried whatever the count; kept, they start it again
    off_depth = _retried(fitter, monkeypatch, _target(1.3), features_quick=0.95)
    assert off_depth == ("features", ["local", "retry", "features"])
    assert _retried(fitter, monkeypatch, on_depth, features_quick=0.75)[1] == ["local", "features"]


def _stretched(fitter, factor):
    """The source mesh scaled by ``factor`` along x about its centre: its x edges stretch by log(factor), its
    diagonals by about half that (the median edge), its y edges not at all."""
    v = fitter.mesh.vertices
    centre = v.mean(axis=0)
    return centre + (v - centre) * [factor, 1.0, 1.0]


def test_stretch_is_zero_under_a_rigid_motion_and_the_log_of_a_scale(plane_fitter):
    v = plane_fitter.mesh.vertices
    turn = np.array([[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0], [0, 0, 1]])
    assert plane_fitter.stretch(v @ turn.T + [0.3, -0.1, 0.2]) == pytest.approx(0.0, abs=1e-9)
    assert plane_fitter.stretch(v * 1.1) == pytest.approx(np.log(1.1), rel=1e-6)
    # along x only: the grid's x edges and diagonals stretch, its y edges do not; the median edge is stretched
    assert plane_fitter.stretch(_stretched(plane_fitter, 1.1)) == pytest.approx(0.5 * np.log(1.1), rel=0.05)


def _best_of(fitter, fits):
    """The kept strategy of ``fits`` (local first) by ``FrameFitter._best``, after measuring their stretch."""
    measured = [replace(f, stretch=fitter.stretch(f.moved)) for f in fits]
    return fitter._best(measured).strategy


def test_a_fit_must_gain_more_silhouette_than_it_adds_stretch(plane_fitter):
    # the synthetic spin, frame 20: the local fit (quick 0.529, median stretch 0.008) was on track, 1.4 cm off;
    # the retry covered more of the silhouette (0.567) by stretching the mesh (0.091) and was 10 cm off
    costly = FrameFitter(plane_fitter.mesh, plane_fitter.graph, TrackSettings(stretch_cost=1.0), K)
    local = _fit(costly, "local", 0.529, _stretched(costly, 1.016))
    stretched = _fit(costly, "retry", 0.567, _stretched(costly, 1.2))
    assert _best_of(costly, [local, stretched]) == "local"
    # a better retry that stretches no more is kept
    assert _best_of(costly, [local, _fit(costly, "retry", 0.567, _stretched(costly, 1.016))]) == "retry"
    # the real moose pair: the local fit is lost (0.289, 0.013); the global fit finds the frame (0.719) at 0.156
    lost = _fit(costly, "local", 0.289, _stretched(costly, 1.026))
    found = _fit(costly, "distant-global", 0.719, _stretched(costly, 1.37))
    assert _best_of(costly, [lost, found]) == "distant-global"
    # with no cost the stretched fit wins on the quick check alone
    assert TrackSettings().stretch_cost == 1.0
    free = FrameFitter(plane_fitter.mesh, plane_fitter.graph, TrackSettings(stretch_cost=0.0), K)
    assert _best_of(free, [local, stretched]) == "retry"
    for bad in (-1.0, float("nan")):
        with pytest.raises(InputError, match="stretch-cost"):
            TrackSettings(stretch_cost=bad)


def test_depth_agreement_counts_only_the_surface_facing_the_camera_when_given_normals(plane_fitter):
    # a slab: its front on the depth at 1 m, its back 30 cm behind it, facing away and hidden by the front
    front = plane_fitter.mesh.vertices
    back = front + [0.0, 0.0, 0.3]
    vertices = np.concatenate([front, back])
    normals = np.concatenate([np.tile([0.0, 0.0, -1.0], (len(front), 1)), np.tile([0.0, 0.0, 1.0], (len(back), 1))])
    target = _target(1.0)
    assert depth_agreement(vertices, target, 0.05) == pytest.approx(0.5)
    assert depth_agreement(vertices, target, 0.05, normals) == pytest.approx(1.0)
    # the fitter passes its deformed normals only with ``agreement_facing`` (off by default): every node turned
    # half a turn about the vertical leaves the plane where it was, on the depth, but facing away
    facing = FrameFitter(plane_fitter.mesh, plane_fitter.graph, TrackSettings(agreement_facing=True), K)
    R, T = _identity(facing)
    R[:] = np.diag([-1.0, 1.0, -1.0])
    turned = facing.deform(R, T)
    assert np.abs(turned[:, 2] - 1.0).max() < 1e-9
    assert facing.agreement(turned, target, R, T) == 0.0
    assert plane_fitter.agreement(turned, target, R, T) == pytest.approx(1.0)
    assert not TrackSettings().agreement_facing
