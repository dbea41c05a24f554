"""One frame's fit: the strategies the per-frame loop chooses between, each giving a typed ``FrameFit``.

- ``local``: the default Gauss–Newton fit (or the reference optimiser) from the predicted pose;
- ``retry``: a frame whose quick silhouette check drops suddenly after the local fit, with that fit off the
  depth (``retry_needed``), is registered again with a large-motion stage first
  (``settings.large_motion_settings``); the better of the two is kept;
- ``distant-global`` / ``distant-local``: a frame far from its starting pose is fitted by both of these too
  (``distant_frame_settings`` on a coarser graph, and ``local_distant_settings``);
- ``features``: a distant or retried frame, a sudden drop not retried (``feature_patience``), or one the local
  fit leaves poor and off the depth, is also fitted
  from matches of local shape (``track.features``: FPFH, mutual nearest descriptors, spectral consistency): the
  model carried onto them, then the local fit with them added to the flow's matches; they do not depend on the
  start being near (``TrackSettings.features``).
"Better" is the quick silhouette check (``quick_iou``): projected vertices against the frame's mask; a later fit
must be strictly better (the local fit is tried first), the shape-match fit by ``feature_margin``, and any fit by
``stretch_cost`` × how much more it stretches the mesh (``FrameFitter.stretch``): a fit can cover more silhouette
by stretching the mesh over surface the model lacks.

A frame is *distant* when three things hold: the starting pose's silhouette overlap is below ``distant_iou``, it
is still below after the local fit, and the starting pose disagrees with the depth where it is seen
(``depth_agreement`` below ``distant_agreement``). The last test tells motion from new surface. A real chicken
lowering its head towards the camera shows surface the incomplete source mesh never had, so its overlap falls
while its (correct) start pose lies on the observed depth wherever it projects (agreement 0.44–0.86). There the
far-jumping fits stretched the mesh over the new surface for a few points of quick IoU and lost the whole track.
A frame that really moved has its start pose off the data: agreement 0.004–0.22 on a synthetic 25 px jump, the
real moose pair and the real sensor pair 300 frames apart. With ``agreement_facing`` the agreement counts only the
vertices facing the camera: a body turning away hides its far-facing surface behind itself, and those vertices,
landing on the depth of the part in front, count a correct pose as off the data (the synthetic spin: its start pose
at 74° of turn, 4 cm off, agrees below 0.3 over all its vertices and 0.45 over those facing the camera). It is off
by default: it keeps the spin on its local fit for five more frames, but it also changes which frames are retried
or fitted from shape matches, and two benchmark rows lost by it (track_err_rel of the real wolf's key poses from
45° with colour 0.0160 → 0.0170, the synthetic ant walk 0.0094 → 0.0100) while none gained.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from transfer4d.kinematics import nearest_rotation
from transfer4d.metrics.transfer import EdgeLengths
from transfer4d.track.deformation_graph import (
    DeformationGraph,
    build_deformation_graph,
    deform_points,
    deform_points_and_normals,
)
from transfer4d.track.depth_mesh import DepthMesh
from transfer4d.track.features import DescribedCloud, describe, feature_matches, rigid_start
from transfer4d.track.flow import Matches
from transfer4d.track.kernels import pixels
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

__all__ = ["FrameFit", "FrameFitter", "depth_agreement", "predict_constant_velocity", "quick_iou"]


def quick_iou(vertices: np.ndarray, mask: np.ndarray, K: np.ndarray) -> float:
    """Silhouette IoU of projected vertices (one pixel each) against a mask: a cheap fit check.

    vertices : (V, 3) camera frame, metres; mask : (H, W) bool; returns float in [0, 1]
    """
    H, W = mask.shape
    row, col, _ = pixels(vertices, K)
    ok = (col >= 0) & (col < W) & (row >= 0) & (row < H)  # pixels() gives −1 behind the camera
    splat = np.zeros((H, W), dtype=bool)
    splat[row[ok], col[ok]] = True
    union = np.count_nonzero(splat | mask)
    return 1.0 if union == 0 else float(np.count_nonzero(splat & mask) / union)


def depth_agreement(vertices: np.ndarray, target: TargetFrame, tol_m: float, normals=None) -> float:
    """Share of the vertices in front of the camera and inside the image that land on a target depth point within
    ``tol_m`` of their own depth (0 when none is seen). A pose that is where the object is agrees; one off it lands
    on background or on other depth. Vertices hidden behind other parts of the model count against it, so a
    correct pose of a self-occluding body agrees by less than 1 (0.4–0.9 measured).

    vertices : (V, 3) camera frame, metres
    normals  : (V, 3) their normals, or None; given, only the vertices facing the camera (n · v < 0) count: a body
               turning away hides the surface facing away first, which would count against a correct pose
    """
    H, W = target.valid.shape
    if normals is not None:
        vertices = vertices[np.einsum("ij,ij->i", normals, vertices) < 0]
    row, col, z = pixels(vertices, target.K)
    seen = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    if not seen.any():
        return 0.0
    index = target.pixel_index[row[seen], col[seen]]
    hit = index >= 0
    close = np.abs(z[seen][hit] - target.points[index[hit], 2]) < tol_m
    return float(np.count_nonzero(close) / np.count_nonzero(seen))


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
    strategy     : "local", "retry", "distant-global", "distant-local" or "features"
    matches      : how many feature matches the fit started from ("features" only)
    stretch      : median |log(l / l_rest)| of the source mesh's edges in ``moved`` (``FrameFitter.stretch``;
                   NaN where only one fit was tried)
    """

    rotations: np.ndarray
    translations: np.ndarray
    moved: np.ndarray
    info: RegistrationInfo
    quick_iou: float
    strategy: str
    matches: int = 0
    stretch: float = float("nan")


def _joined(first: Matches | None, second: Matches) -> Matches:
    """Both sets of matches as one (``first`` may be None)."""
    if first is None or first.count == 0:
        return second
    return Matches(
        np.concatenate([first.vertex_ids, second.vertex_ids]),
        np.concatenate([first.points, second.points]),
        first.considered + second.considered,
    )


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
        self._described: DescribedCloud | None = None  # built on the first frame fitted from features
        self._carry: GraphRegistration | None = None  # …and so are the registrations carrying the model onto them
        self._refit: GraphRegistration | None = None  # and fitting it from there
        self._futile_tries = 0  # shape-match fits of poor frames in a row that were not kept (``feature_patience``)
        self._futile_drops = 0  # … and of sudden drops with the local fit on the depth, since any frame kept one
        self._edge_lengths: EdgeLengths | None = None  # the source mesh's edges at rest, on first use

    def agreement(self, moved: np.ndarray, target: TargetFrame, R: np.ndarray, T: np.ndarray) -> float:
        """``depth_agreement`` of ``moved`` (V, 3), the source deformed by the node transforms R, T, over the
        vertices facing the camera where ``TrackSettings.agreement_facing``."""
        normals = None
        if self.settings.agreement_facing:
            g = self.graph
            _, normals = deform_points_and_normals(self.mesh.vertices, self.mesh.normals, g.vertex_nodes,
                                                   g.vertex_weights, g.node_positions, R, T)  # fmt: skip
        return depth_agreement(moved, target, self.settings.max_edge_m, normals)

    def deform(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        g = self.graph
        return deform_points(self.mesh.vertices, g.vertex_nodes, g.vertex_weights, g.node_positions, R, T)

    def stretch(self, moved: np.ndarray) -> float:
        """Median over the source mesh's edges of |log(l / l_rest)| in ``moved`` (V, 3): 0 for a rigid motion,
        about 0.01 for a local fit, 0.05–0.3 for the large-motion fits (``stretch_cost``)."""
        if self._edge_lengths is None:
            self._edge_lengths = EdgeLengths.of(self.mesh.vertices, self.mesh.faces)
        if self._edge_lengths.edges.shape[0] == 0:
            return 0.0
        factors = self._edge_lengths.stretch_factors(np.asarray(moved, dtype=np.float64)[None])[0]
        return float(np.median(np.log(factors)))  # log(max(r, 1/r)) = |log r|

    def _run(self, reg, target: TargetFrame, mask: np.ndarray, R0, T0, strategy: str) -> FrameFit:
        R, T, info = reg.register(target, R0, T0)
        moved = self.deform(R, T)
        return FrameFit(R, T, moved, info, quick_iou(moved, mask, self.K), strategy)

    def _registration(self, gn, t: int, coarse_graph=None) -> GraphRegistration:
        m = self.mesh
        return GraphRegistration(
            m.vertices, m.normals, self.graph, gn, seed=self.settings.seed + t, coarse_graph=coarse_graph
        )

    @property
    def checks_distance(self) -> bool:
        """Whether frames can be distant at all (GN, not every frame a large-motion one, ``distant_iou`` > 0)."""
        s = self.settings
        return s.solver == "gn" and not s.large_motion and s.distant_iou > 0

    def is_distant(self, mask: np.ndarray, start: np.ndarray) -> tuple[bool, float]:
        """Whether the frame's silhouette overlaps the starting pose ``start`` (V, 3) less than ``distant_iou``
        (and that overlap)."""
        if not self.checks_distance:
            return False, float("nan")
        q0 = quick_iou(start, mask, self.K)
        return q0 < self.settings.distant_iou, q0

    def start_agrees(self, target: TargetFrame, start: np.ndarray, R0, T0) -> tuple[bool, float]:
        """Whether the starting pose ``start`` (V, 3; the source deformed by R0, T0) lies on the frame's depth
        wherever it is seen (``agreement`` ≥ ``distant_agreement``), and that agreement."""
        threshold = self.settings.distant_agreement  # 0: off, every low-overlap frame is distant
        agreement = self.agreement(start, target, R0, T0)
        return threshold > 0 and agreement >= threshold, agreement

    def local(self, target: TargetFrame, mask: np.ndarray, R0, T0) -> FrameFit:
        return self._run(self.main, target, mask, R0, T0, "local")

    def distant(self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0) -> list[FrameFit]:
        """With ``distant_local`` the stiff local fit, and the global fit (on the coarse graph)."""
        s = self.settings
        if self._coarse_graph is None and s.coarse_sigma_factor > 1:
            m = self.mesh
            self._coarse_graph = build_deformation_graph(
                m.vertices, m.faces, sigma_m=s.coarse_sigma_factor * s.sigma_m, bridge_links=s.bridge_links,
                bridge_weight=s.bridge_weight,
            )  # fmt: skip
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

    def features(self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0, start: np.ndarray) -> FrameFit | None:
        """The fit from feature matches (module docstring), or None where too few matches survive."""
        g, s = self.graph, self.settings
        fs = s.feature_settings
        if self._described is None:  # the rest model's descriptors, once per model
            self._described = describe(self.mesh.vertices, self.mesh.normals, fs)
        vid, points = feature_matches(self._described, describe(target.points, target.normals, fs), fs)
        if vid.size == 0:
            return None
        found = Matches(vid, points, int(vid.size))
        R1, T1 = rigid_start(g.node_positions, R0, T0, start[vid], points)
        if self._carry is None:  # matches and ARAP only: no sampling, so one registration serves every frame
            carry = replace(s.gn, data_term=False, iterations=fs.arap_iterations, match_scale_m=fs.scale_m, tol=0.0)
            self._carry = self._registration(carry, 0)
        R1, T1, _ = self._carry.register(replace(target, matches=found), R1, T1)
        # the full fit keeps the frame's other matches (image flow) too: a shape without features of its own (a
        # ball) matches in any rotation, and the flow, which follows its texture, outweighs those matches
        # on a registration of its own, reseeded per frame: a fit that is not kept leaves the main one's random
        # state, and so every later frame, as it was
        if self._refit is None:
            self._refit = self._registration(s.gn, t)
        self._refit.rng = np.random.default_rng(s.seed + t)
        fit = self._run(self._refit, replace(target, matches=_joined(target.matches, found)), mask, R1, T1, "features")
        return replace(fit, matches=int(vid.size))

    def wants_features(self, tried: list[FrameFit], target: TargetFrame, on_depth_drop: bool = False) -> bool:
        """Shape matches for a frame that is distant or retried, or that every fit so far leaves below
        ``poor_iou`` with the best of them off the depth (``depth_agreement`` below ``feature_agreement``): a
        frame the tracker cannot reach from its start, however slowly it got there. A low overlap with the fit on
        the depth is surface the model does not have (a real chicken's lowered head: agreement 0.90–1.0 on the
        real suite's tracked sequences, 0.71–0.79 on the lost key-pose wolf), which no other fit mends. Poor frames
        are not tried after ``feature_patience`` futile tries in a row (``_count_futile``).
        ``on_depth_drop``: a sudden drop that ``retry_needed`` did not retry. It gets shape matches (on depth alone
        they found the key-pose wolf's legs with the fit on the depth at 0.86–0.90) until ``feature_patience`` such
        tries in a row are not kept (the gallop's drops: none of them was, ≈ 1 s each)."""
        s = self.settings
        if s.solver != "gn" or not s.features or s.large_motion:
            return False
        if len(tried) > 1:
            return True
        if on_depth_drop:  # a drop the retry gate calls new surface: shape matches, until they prove futile
            return self._futile_drops < s.feature_patience
        best = max(tried, key=lambda f: f.quick_iou)
        if best.quick_iou >= s.poor_iou or self._futile_tries >= s.feature_patience:
            return False
        return self.agreement(best.moved, target, best.rotations, best.translations) < s.feature_agreement

    def wants_retry(self, fit: FrameFit, previous_quick: float) -> bool:
        """A sudden drop of the quick check below ``poor_iou`` after a local GN fit (a slow decline is the
        incomplete source mesh not covering newly seen surface, e.g. a leg hidden in the source frame, which a
        re-fit cannot mend)."""
        s = self.settings
        if s.solver != "gn" or not s.retry_poor or s.large_motion or s.coarse_iterations <= 0:
            return False
        return fit.quick_iou < s.poor_iou and fit.quick_iou < previous_quick - s.retry_drop

    def retry_needed(self, t: int, target: TargetFrame, fit: FrameFit) -> bool:
        """Whether a frame whose quick check dropped is off the depth enough to retry (``retry_agreement``)."""
        threshold = self.settings.retry_agreement
        agreement = self.agreement(fit.moved, target, fit.rotations, fit.translations)
        needed = threshold >= 1 or agreement < threshold
        log.info("frame %d: quick IoU dropped to %.3f; the local fit lies on the depth at %.3f: %s", t, fit.quick_iou,
                 agreement, "retried" if needed else "new surface, not retried")  # fmt: skip
        return needed

    def fit(
        self, t: int, target: TargetFrame, mask: np.ndarray, R0, T0, previous_quick: float, start=None
    ) -> tuple[FrameFit, list[FrameFit]]:
        """Fit frame ``t`` from the starting node transforms (R0, T0): the kept fit and every fit tried.

        previous_quick : the quick check of the neighbouring (previous in tracking order) frame
        start          : (V, 3) the vertices deformed by (R0, T0), if the caller has them already
        """
        if start is None and self.checks_distance:
            start = self.deform(R0, T0)
        distant, q0 = self.is_distant(mask, start)
        tried = [self.local(target, mask, R0, T0)]
        # the local fit often recovers a low start overlap by itself (then the distant fits are not needed)
        distant = distant and tried[0].quick_iou < self.settings.distant_iou
        if distant:
            agrees, agreement = self.start_agrees(target, start, R0, T0)
            if agrees:
                log.info("frame %d: overlap at start %.3f, but the start lies on the depth (%.2f): new surface, "
                         "not a distant frame", t, q0, agreement)  # fmt: skip
            distant = not agrees
        if distant:
            log.info("frame %d: silhouette overlap at start %.3f: registered as a distant frame", t, q0)
            tried += self.distant(t, target, mask, R0, T0)
        on_depth = False  # a sudden drop with the local fit on the depth: new surface, not retried
        if not distant and self.wants_retry(tried[0], previous_quick):
            if self.retry_needed(t, target, tried[0]):
                tried.append(self.retry(t, target, mask, R0, T0))
            else:
                on_depth = True
        wants = self.wants_features(tried, target, on_depth)
        poor_try = wants and len(tried) == 1 and not on_depth  # tried only because it is poor (``_count_futile``)
        if wants:
            fit = self.features(t, target, mask, R0, T0, self.deform(R0, T0) if start is None else start)
            tried += [fit] if fit is not None else []
        if len(tried) > 1:
            tried = [replace(f, stretch=self.stretch(f.moved)) for f in tried]
            log.info("frame %d: quick IoU (stretch) %s", t,
                     ", ".join(f"{f.strategy} {f.quick_iou:.3f} ({f.stretch:.3f})" for f in tried))  # fmt: skip
        best = self._best(tried)
        self._count_futile(best, poor_try)
        if best.strategy == "features":  # shape matches mend frames here: drops on the depth get them again
            self._futile_drops = 0
        elif on_depth and wants:
            self._futile_drops += 1
        return best, tried

    def _best(self, tried: list[FrameFit]) -> FrameFit:
        """The kept one of several fits (the local one first). A later fit must beat the best so far on the quick
        check by a margin: ``feature_margin`` for the shape-match fit, and for any fit ``stretch_cost`` × how much
        more than that best it stretches the mesh. Covering a little more of the silhouette by stretching the mesh
        over surface it lacks is not a better pose (the spin, frame 20: a retry +0.038 of quick IoU for +0.083 of
        median stretch, 1.4 → 10 cm off), while a lost frame found again gains far more than it stretches (the real
        moose pair: +0.43 for +0.14)."""
        best = tried[0]
        for f in tried[1:]:
            margin = self.settings.feature_margin if f.strategy == "features" else 0.0
            margin += self.settings.stretch_cost * max(f.stretch - best.stretch, 0.0)
            if f.quick_iou > best.quick_iou + margin:
                best = f
        return best

    def _count_futile(self, best: FrameFit, poor_try: bool) -> None:
        """After ``feature_patience`` poor frames in a row whose shape-match fit was not kept, poor frames are
        not fitted from shape matches again until a frame is fitted well or from them: a turn that shows surface
        the model lacks declines slowly, frame after frame, and no match mends it (the synthetic horse turn: 8
        fits tried, none kept, twice the time per frame)."""
        if best.strategy == "features" or best.quick_iou >= self.settings.poor_iou:
            self._futile_tries = 0
        elif poor_try:
            self._futile_tries += 1
