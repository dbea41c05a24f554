"""The per-frame strategies' choice (track.frame_fit): which fit of a distant frame is kept, and the edge strain."""

import numpy as np
import pytest

from transfer4d.track.deformation_graph import build_deformation_graph
from transfer4d.track.depth_mesh import build_depth_mesh
from transfer4d.track.frame_fit import FrameFit, FrameFitter
from transfer4d.track.settings import TrackSettings
from transfer4d.track.solver import RegistrationInfo

K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 15.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def plane_fitter():
    depth = np.full((30, 40), 1.0)
    mesh = build_depth_mesh(depth, np.ones_like(depth, bool), K, max_edge_m=0.05)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05)
    return FrameFitter(mesh, graph, TrackSettings(), K)


def _fit(fitter, strategy, quick, strain):
    V = fitter.mesh.num_vertices
    info = RegistrationInfo(iterations=1, energy=np.zeros(2), inliers=V, rmse_m=0.0, seconds=0.0)
    return FrameFit(np.eye(3)[None], np.zeros((1, 3)), np.zeros((V, 3)), info, quick, strategy, strain)


def test_strain_is_zero_for_a_rigid_motion_and_grows_with_stretch(plane_fitter):
    v = plane_fitter.mesh.vertices
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert plane_fitter.strain(v @ R.T + [0.3, -0.1, 0.5]) == pytest.approx(0.0, abs=1e-9)
    stretched = v * [2.0, 1.0, 1.0]  # horizontal edges twice as long, vertical ones unchanged
    assert plane_fitter.strain(stretched) == pytest.approx(np.log(2.0), rel=1e-6)


def _choose(fitter, monkeypatch, fits, *, distant=True):
    """Run ``fit`` with canned strategy results: ``fits`` = (local, distant-local, distant-global)."""
    local, *far = fits
    monkeypatch.setattr(fitter, "is_distant", lambda *a, **k: (distant, 0.3))
    monkeypatch.setattr(fitter, "local", lambda *a, **k: local)
    monkeypatch.setattr(fitter, "distant", lambda *a, **k: list(far))
    monkeypatch.setattr(fitter, "wants_retry", lambda *a, **k: False)
    best, tried = fitter.fit(1, None, None, None, None, 1.0)
    assert [f.strategy for f in tried] == [f.strategy for f in (fits if distant else fits[:1])]
    return best.strategy


def test_a_true_jump_keeps_the_global_fit(plane_fitter, monkeypatch):
    # the synthetic 25 px jump of test_track: local 0.485, stiff local 0.629, global 0.894 at a modest strain
    fits = [
        _fit(plane_fitter, "local", 0.485, 0.045),
        _fit(plane_fitter, "distant-local", 0.629, 0.73),
        _fit(plane_fitter, "distant-global", 0.894, 0.26),
    ]
    assert _choose(plane_fitter, monkeypatch, fits) == "distant-global"


def test_new_surface_is_not_filled_by_stretching_the_mesh(plane_fitter, monkeypatch):
    # the real chicken lowering its head towards the camera (frame 51): the silhouette overlaps the start little
    # because it shows surface the source mesh never had; the global fit gains 0.1 of quick IoU by stretching
    fits = [
        _fit(plane_fitter, "local", 0.346, 0.063),
        _fit(plane_fitter, "distant-local", 0.350, 0.81),
        _fit(plane_fitter, "distant-global", 0.447, 0.72),
    ]
    assert _choose(plane_fitter, monkeypatch, fits) == "local"
    # with neither the margin nor the strain term the stretched fit would have been kept
    bare = FrameFitter(
        plane_fitter.mesh, plane_fitter.graph, TrackSettings(distant_margin=0.0, distant_strain_weight=0.0), K
    )
    assert _choose(bare, monkeypatch, fits) == "distant-global"


def test_a_farther_fit_must_beat_the_margin_and_a_near_fit_that_is_no_better_stays(plane_fitter, monkeypatch):
    fits = [
        _fit(plane_fitter, "local", 0.45, 0.05),
        _fit(plane_fitter, "distant-local", 0.54, 0.05),  # +0.09 < margin 0.1
        _fit(plane_fitter, "distant-global", 0.57, 0.05),  # +0.12 over local: kept
    ]
    assert _choose(plane_fitter, monkeypatch, fits) == "distant-global"
    fits[2] = _fit(plane_fitter, "distant-global", 0.53, 0.05)
    assert _choose(plane_fitter, monkeypatch, fits) == "local"


def test_the_distant_fits_run_only_when_the_local_fit_leaves_the_overlap_low(plane_fitter, monkeypatch):
    far = [_fit(plane_fitter, "distant-local", 0.9, 0.0), _fit(plane_fitter, "distant-global", 0.95, 0.0)]
    recovered = _fit(plane_fitter, "local", 0.6, 0.0)  # ≥ distant_iou 0.5: the start's low overlap was mended
    monkeypatch.setattr(plane_fitter, "is_distant", lambda *a, **k: (True, 0.3))
    monkeypatch.setattr(plane_fitter, "local", lambda *a, **k: recovered)
    monkeypatch.setattr(plane_fitter, "distant", lambda *a, **k: far)
    monkeypatch.setattr(plane_fitter, "wants_retry", lambda *a, **k: False)
    best, tried = plane_fitter.fit(1, None, None, None, None, 1.0)
    assert best is recovered and tried == [recovered]
