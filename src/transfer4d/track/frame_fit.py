"""One frame's fit: the strategies the per-frame loop chooses between, each giving a typed ``FrameFit``.

- ``local``: the default Gauss–Newton fit (or the reference optimiser) from the predicted pose;
- ``retry``: a frame whose quick silhouette check drops suddenly after the local fit is registered again with a
  large-motion stage first (``settings.large_motion_settings``); the better of the two is kept;
- ``distant-global`` / ``distant-local``: a frame whose silhouette barely overlaps its starting pose (frames far
  apart), and still does after the local fit, is fitted by both of these too (``distant_frame_settings`` on a
  coarser graph, and ``local_distant_settings``).
"Better" is the quick silhouette check (``quick_iou``): projected vertices against the frame's mask. A retry must
be strictly better than the local fit. A distant frame's fits are ranked by how far they may jump from the start
(local, distant-local, distant-global), and a farther one is kept only if its quick IoU is higher by
``distant_margin`` plus ``distant_strain_weight`` × its added ``strain`` (edge-length distortion against the
source mesh): a silhouette that overlaps the start little can also be new surface the incomplete source mesh
does not have (a real chicken lowering its head towards the camera). There the far jumps stretch the mesh over
it, buying ~0.03–0.1 of quick IoU with twice the strain (it lost the whole track), while a true jump gains 0.25 or
more at a modest strain.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from transfer4d.camera import project
from transfer4d.kinematics import nearest_rotation
from transfer4d.metrics.transfer import mesh_edges
from transfer4d.track.deformation_graph import DeformationGraph, build_deformation_graph, deform_points
from transfer4d.track.depth_mesh import DepthMesh
from transfer4d.track.settings import (
    TrackSettings,
    distant_frame_settings,
    large_motion_settings,
    local_distant_settings,
)
from transfer4d.track.sgd import SGDRegistration
from transfer4d.track.solver import GraphRegistration, RegistrationInfo
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = ["FrameFit", "FrameFitter", "predict_constant_velocity", "quick_iou"]


def quick_iou(vertices: np.ndarray, mask: np.ndarray, K: np.ndarray) -> float:
    """Silhouette IoU of projected vertices (one pixel each) against a mask: a cheap fit check.

    vertices : (V, 3) camera frame, metres; mask : (H, W) bool; returns float in [0, 1]
    """
    H, W = mask.shape
    uv, z = project(vertices, K)
    col = np.rint(uv[:, 0])
    row = np.rint(uv[:, 1])
    ok = (z > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
    splat = np.zeros((H, W), dtype=bool)
    splat[row[ok].astype(np.int64), col[ok].astype(np.int64)] = True
    union = np.count_nonzero(splat | mask)
    return 1.0 if union == 0 else float(np.count_nonzero(splat & mask) / union)


def predict_constant_velocity(R2: np.ndarray, T2: np.ndarray, R1: np.ndarray, T1: np.ndarray):
    """Node transforms at the next frame if each node keeps its last relative motion.

    With node maps M(x) = R(x − g) + g + T at the two previous frames (2 = older, 1 = newer), the relative
    motion M1 ∘ M2⁻¹ applied once more gives R = Q R1 and T = T1 + Q (T1 − T2) with Q = R1 R2ᵀ.

    R2, R1 : (N, 3, 3); T2, T1 : (N, 3); returns R (N, 3, 3), T (N, 3)
    """
    Q = R1 @ np.swapaxes(R2, -1, -2)
    R = nearest_rotation(Q @ R1)  # re-orthonormalised: products of many rotations drift
    return R, T1 + np.einsum("nab,nb->na", Q, T1 - T2)


@dataclass(frozen=True)
class FrameFit:
    """One strategy's fit of one frame.

    rotations    : (N, 3, 3) node rotations
    translations : (N, 3) node translations, metres
    moved        : (V, 3) the source vertices deformed by them, metres
    info         : RegistrationInfo of the solver run
    quick_iou    : the quick silhouette check of ``moved`` against the frame's mask
    strategy     : "local", "retry", "distant-global" or "distant-local"
    strain       : 90th percentile of |log(edge length ÷ its source-mesh length)| of ``moved`` (0 = rigid)
    """

    rotations: np.ndarray
    translations: np.ndarray
    moved: np.ndarray
    info: RegistrationInfo
    quick_iou: float
    strategy: str
    strain: float


class FrameFitter:
    """The per-frame strategies over one source mesh and graph; ``fit`` chooses, runs and keeps the best."""

    def __init__(self, mesh: DepthMesh, graph: DeformationGraph, settings: TrackSettings, K: np.ndarray):
        self.mesh, self.graph, self.settings, self.K = mesh, graph, settings, K
        s = settings
        if s.solver == "gn":
            gn = large_motion_settings(s.gn, s.coarse_iterations) if s.large_motion else s.gn
            self.main = GraphRegistration(mesh.vertices, mesh.normals, graph, gn, seed=s.seed)
        else:
            self.main = SGDRegistration(mesh.vertices, mesh.normals, graph, s.sgd, seed=s.seed)
        self._coarse_graph: DeformationGraph | None = None  # built on the first distant frame
        self._edges = mesh_edges(mesh.faces)
        self._rest_lengths = self._edge_lengths(mesh.vertices)

    def _edge_lengths(self, vertices: np.ndarray) -> np.ndarray:
        e = self._edges
        return np.maximum(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1), 1e-12)

    def strain(self, moved: np.ndarray) -> float:
        """90th percentile of |log(edge length ÷ source-mesh length)| over the mesh's edges (0 for no edges)."""
        if self._edges.shape[0] == 0:
            return 0.0
        return float(np.percentile(np.abs(np.log(self._edge_lengths(moved) / self._rest_lengths)), 90))

    def deform(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        g = self.graph
        return deform_points(self.mesh.vertices, g.vertex_nodes, g.vertex_weights, g.node_positions, R, T)

    def _run(self, reg, target: TargetFrame, mask: np.ndarray, R0, T0, strategy: str) -> FrameFit:
        R, T, info = reg.register(target, R0, T0)
        moved = self.deform(R, T)
        return FrameFit(R, T, moved, info, quick_iou(moved, mask, self.K), strategy, self.strain(moved))

    def _registration(self, gn, t: int, coarse_graph=None) -> GraphRegistration:
        m = self.mesh
        return GraphRegistration(
            m.vertices, m.normals, self.graph, gn, seed=self.settings.seed + t, coarse_graph=coarse_graph
        )

    def is_distant(self, mask: np.ndarray, R0, T0, start: np.ndarray | None = None) -> tuple[bool, float]:
        """Whether the frame's silhouette overlaps the starting pose's less than ``distant_iou`` (and that overlap).

        start : the vertices deformed by (R0, T0), if the caller has them already"""
        s = self.settings
        if s.solver != "gn" or s.large_motion or s.distant_iou <= 0:
            return False, float("nan")
        q0 = quick_iou(self.deform(R0, T0) if start is None else start, mask, self.K)
        return q0 < s.distant_iou, q0

    def local(self, target: TargetFrame, mask: np.ndarray, R0, T0) -> FrameFit:
        return self._run(self.main, target, mask, R0, T0, "local")

    def distant(self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0) -> list[FrameFit]:
        """With ``distant_local`` the stiff local fit, and the global fit (on the coarse graph): nearest jump first."""
        s = self.settings
        if self._coarse_graph is None and s.coarse_sigma_factor > 1:
            m = self.mesh
            self._coarse_graph = build_deformation_graph(m.vertices, m.faces, sigma_m=s.coarse_sigma_factor * s.sigma_m)
        fits = []
        if s.distant_local:
            fits.append(
                self._run(self._registration(local_distant_settings(s.gn), t), target, mask, R0, T0, "distant-local")
            )
        global_gn = self._registration(distant_frame_settings(s.gn), t, self._coarse_graph)
        fits.append(self._run(global_gn, target, mask, R0, T0, "distant-global"))
        return fits

    def retry(self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0) -> FrameFit:
        gn = large_motion_settings(self.settings.gn, self.settings.coarse_iterations)
        return self._run(self._registration(gn, t), target, mask, R0, T0, "retry")

    def wants_retry(self, fit: FrameFit, previous_quick: float) -> bool:
        """A sudden drop of the quick check below ``poor_iou`` after a local GN fit (a slow decline is the
        incomplete source mesh not covering newly seen surface, e.g. a leg hidden in the source frame, which a
        re-fit cannot mend)."""
        s = self.settings
        if s.solver != "gn" or not s.retry_poor or s.large_motion or s.coarse_iterations <= 0:
            return False
        return fit.quick_iou < s.poor_iou and fit.quick_iou < previous_quick - s.retry_drop

    def fit(
        self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0, previous_quick: float, start=None
    ) -> tuple[FrameFit, list[FrameFit]]:
        """Fit frame ``t`` from the starting node transforms (R0, T0): the kept fit and every fit tried.

        previous_quick : the quick check of the neighbouring (previous in tracking order) frame
        start          : (V, 3) the vertices deformed by (R0, T0), if the caller has them already
        """
        distant, q0 = self.is_distant(mask, R0, T0, start)
        tried = [self.local(target, mask, R0, T0)]
        # the local fit often recovers a low start overlap by itself (then the distant fits are not needed)
        distant = distant and tried[0].quick_iou < self.settings.distant_iou
        if distant:
            log.info("frame %d: silhouette overlap at start %.3f: registered as a distant frame", t, q0)
            tried += self.distant(t, target, mask, R0, T0)
            log.info(
                "frame %d: fits (quick IoU, strain) %s",
                t,
                ", ".join(f"{f.strategy} {f.quick_iou:.3f} {f.strain:.3f}" for f in tried),
            )
        elif self.wants_retry(tried[0], previous_quick):
            tried.append(self.retry(t, target, mask, R0, T0))
            log.info("frame %d: quick IoU %.3f, large-motion retry %.3f", t, tried[0].quick_iou, tried[1].quick_iou)
        best = tried[0]
        for f in tried[1:]:  # nearest jump first: a farther one must be better by the margin
            if f.quick_iou > best.quick_iou + (self._distant_margin(best, f) if distant else 0.0):
                best = f
        return best, tried

    def _distant_margin(self, near: FrameFit, far: FrameFit) -> float:
        """How much more quick IoU the farther-jumping fit ``far`` must reach to be kept over ``near``."""
        s = self.settings
        return s.distant_margin + s.distant_strain_weight * max(0.0, far.strain - near.strain)
