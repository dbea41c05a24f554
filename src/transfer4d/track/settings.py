"""Options of the track stage and the solver recipes it switches between per frame."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from transfer4d.errors import InputError
from transfer4d.track.features import FeatureSettings
from transfer4d.track.flow import FlowSettings
from transfer4d.track.fusion import FusionSettings
from transfer4d.track.gn_settings import GNSettings
from transfer4d.track.sgd import SGDSettings

__all__ = [
    "AUTO_SOURCE_GRID",
    "AUTO_SOURCE_MARGIN",
    "TrackSettings",
    "distant_frame_settings",
    "large_motion_settings",
    "local_distant_settings",
]

# ``source_frame="auto"``: at most this many frames are segmented on a regular grid (then refined)
AUTO_SOURCE_GRID = 30
# ``source_frame="auto"``: frame 0 stays the source unless the medoid's mean silhouette IoU beats its by this much
AUTO_SOURCE_MARGIN = 0.01


@dataclass(frozen=True)
class TrackSettings:
    """Options of the track stage (metres, pixels).

    source_frame      : index of the frame whose depth becomes the source mesh, or "auto" (the default): the
                        frame whose object silhouette is most like those of the other frames, the medoid, or
                        frame 0 where it is about as good (see ``resolve_source_frame``)
    near_m, far_m     : depth range for frames without a mask (None: auto from the source frame)
    remove_planes     : frames without a mask: the floor and the walls are found (RANSAC on the background
                        depth) and are not object (``track.scene``)
    pick              : (row, col) of a pixel on the object in the source frame (frames without a mask; None:
                        the scene's rule, see ``track.scene``)
    erode_px          : mask border erosion (removes flying pixels)
    max_edge_m        : longest triangle edge of the depth mesh
    min_component_vertices : smaller connected pieces of the depth mesh are dropped
    min_component_fraction : and so are pieces with less than this share of the mesh's vertices
    sigma_m           : deformation graph node spacing and skinning width
    bridge_links      : node pairs joining two pieces of the source mesh in its deformation graph (0: none; the
                        pieces then have no ARAP term between them: ``deformation_graph``, step 5)
    bridge_weight     : ARAP weight of those bridges, relative to a geodesic edge's
    solver            : "gn" (Gauss–Newton/LM) or "sgd" (published reference optimiser)
    gn, sgd           : settings of either solver
    range_margin_m    : depth margin around the tracked object for frames without a mask
    region_margin_px  : image margin around the tracked object's projection for frames without a mask
    region_grow       : the object may extend beyond that region (whole depth-range pieces touching it are
                        kept) by up to this fraction of the region's larger side (0: cut at the region), so
                        that an object far from its predicted place (frames far apart) is not cut off
    poor_iou          : frames whose silhouette IoU is below this are flagged (metrics and a warning)
    retry_poor        : (gn) a frame whose quick silhouette check (projected vertices vs mask) falls below
                        ``poor_iou`` is registered again with a large-motion stage of ``coarse_iterations``
                        first (see ``GNSettings.coarse_iterations``); the better of the two fits is kept.
                        Only a sudden drop (by more than ``retry_drop`` from the neighbouring frame) is retried
    retry_agreement   : (gn) … and only where less than this share of the local fit's visible vertices lies on the
                        frame's depth (``frame_fit.depth_agreement``, within ``max_edge_m``): a fit on the depth
                        whose overlap dropped shows surface the model lacks, which a re-fit does not mend;
                        1 = every sudden drop is retried
    predict_motion    : (gn) initialise each frame by constant-velocity extrapolation of the two previous
                        frames' node transforms (instead of the previous frame's), which removes most of the
                        lag of ICP-type trackers along weakly observed directions (sliding along a body)
    large_motion      : (gn) register every frame with the large-motion settings (for frames far apart)
    distant_iou       : (gn) a frame whose silhouette overlaps its initial pose's (quick check) less than
                        this, and still does after the local fit, is registered with ``distant_frame_settings``
                        (and ``local_distant_settings``, see ``distant_local``) too (frames far apart; no flag
                        needed); 0 = off
    distant_agreement : (gn) … and only if less than this share of the starting pose's visible vertices lies on
                        the frame's depth (within ``max_edge_m``; ``frame_fit.depth_agreement``): a start that
                        agrees with the depth but overlaps the silhouette little is new surface (a head lowered
                        towards the camera), not motion, and the far-jumping fits would stretch the mesh over it;
                        0 = off
    coarse_sigma_factor : (gn) distant frames run their large-motion stage on a coarser deformation graph
                        (node spacing ``coarse_sigma_factor`` × ``sigma_m``, built on the first such frame) whose
                        fit initialises the fine graph; ≤ 1 = on the fine graph itself
    distant_local     : (gn) also register a distant frame with ``local_distant_settings`` (a stiff chamfer
                        stage from the initial pose, no rigid jump): the global fit can reach a far pose, but
                        where the start was closer than the silhouettes suggest (thin legs off their predicted
                        place, surface not in the source mesh) its rigid chamfer jump can land worse
    flow              : (gn) add image-flow matches from the previous frame to each frame's registration (see
                        ``track.flow``; their weight is ``gn.match_weight``), on the capture's colour where it
                        has ``color/``, else on a shading of the depth
    flow_settings     : options of those matches
    features          : (gn) a distant or retried frame is also fitted from matches of local shape (FPFH,
                        ``track.features``) that do not depend on the start being near; the better fit is kept. So
                        is a frame every fit leaves below ``poor_iou`` whose best fit lies on the frame's depth
                        less than ``feature_agreement`` (``frame_fit.depth_agreement``, within ``max_edge_m``), and
                        a sudden drop that ``retry_agreement`` does not retry
    feature_margin    : (gn) … and it is kept only if its quick silhouette check beats the best other fit's by
                        more than this (the check cannot see a limb in front of the body, and a wrong fit can
                        cover the silhouette a little better: the gallop from the front with every second frame
                        dropped, 0.769 against 0.743, lost a leg)
    feature_patience  : (gn) … but after this many poor frames in a row whose shape-match fit was not kept, poor
                        frames are not fitted from them until a frame is fitted well (distant and retried frames
                        still are): a turn declines slowly and no match mends it. Likewise, after this many drops
                        not retried in a row whose shape-match fit was not kept, such drops get none until some
                        frame is fitted from shape matches
    stretch_cost      : (gn) a fit other than the local one (retry, distant, shape matches) is kept only if its
                        quick check beats the best fit's so far by this × how much more it stretches the mesh (the
                        median |log| of its edges' length ratios to the source mesh, ``FrameFitter.stretch``):
                        covering a little more of the silhouette by stretching the mesh over surface it does not
                        have is not a better pose; 0 = the quick check alone
    agreement_facing  : (gn) the depth agreement of those tests counts only the vertices facing the camera: a body
                        turning away hides its far-facing surface behind itself, which counts against a pose
                        that is right (off by default: see ``track.frame_fit``)
    feature_settings  : options of those matches
    fusion            : (gn) grow the model with the surface later frames see (``track.fusion``): the track's
                        vertices are then the source mesh's followed by the added ones (``Track.first_seen``)
    fusion_settings   : options of that growth
    metrics           : render the tracked mesh into every frame for IoU/DIC (off: faster, no IoU)
    seed              : random seed of point sampling
    """

    source_frame: int | str = "auto"
    near_m: float | None = None
    far_m: float | None = None
    remove_planes: bool = True
    pick: tuple[int, int] | None = None
    erode_px: int = 1
    max_edge_m: float = 0.05
    min_component_vertices: int = 50
    min_component_fraction: float = 0.01
    sigma_m: float = 0.05
    bridge_links: int = 3
    bridge_weight: float = 0.1
    solver: str = "gn"
    gn: GNSettings = field(default_factory=GNSettings)
    sgd: SGDSettings = field(default_factory=SGDSettings)
    range_margin_m: float = 0.15
    region_margin_px: int = 12
    region_grow: float = 0.5
    poor_iou: float = 0.8
    retry_poor: bool = True
    retry_drop: float = 0.05
    retry_agreement: float = 0.85
    predict_motion: bool = True
    large_motion: bool = False
    coarse_iterations: int = 40
    distant_iou: float = 0.5
    distant_agreement: float = 0.3
    coarse_sigma_factor: float = 2.0
    distant_local: bool = True
    flow: bool = True
    flow_settings: FlowSettings = field(default_factory=FlowSettings)
    features: bool = True
    feature_agreement: float = 0.85
    feature_margin: float = 0.03
    feature_patience: int = 2
    stretch_cost: float = 1.0
    agreement_facing: bool = False
    feature_settings: FeatureSettings = field(default_factory=FeatureSettings)
    fusion: bool = False
    fusion_settings: FusionSettings = field(default_factory=FusionSettings)
    metrics: bool = True
    seed: int = 0

    def __post_init__(self):
        sf = self.source_frame
        if isinstance(sf, str):
            if sf != "auto":
                raise InputError(f"--source-frame must be a frame index or 'auto', got {sf!r}")
        elif isinstance(sf, bool) or not isinstance(sf, int | np.integer) or sf < 0:
            raise InputError(f"--source-frame must be a frame index ≥ 0 or 'auto', got {sf!r}")
        if self.solver not in ("gn", "sgd"):
            raise InputError(f"--solver must be 'gn' or 'sgd', got {self.solver!r}")
        if not self.sigma_m > 0:
            raise InputError(f"--sigma must be > 0 m, got {self.sigma_m}")
        links = self.bridge_links
        if isinstance(links, bool) or not isinstance(links, int | np.integer) or links < 0:
            raise InputError(f"--bridge-links must be a whole number ≥ 0, got {self.bridge_links!r}")
        if not self.bridge_weight > 0:  # NaN too
            raise InputError(f"--bridge-weight must be > 0, got {self.bridge_weight}")
        if self.near_m is not None and self.far_m is not None and not self.far_m > self.near_m:
            raise InputError(f"--near ({self.near_m} m) must be smaller than --far ({self.far_m} m)")
        if not self.stretch_cost >= 0:  # NaN too: it would make every later fit lose
            raise InputError(f"--stretch-cost must be ≥ 0, got {self.stretch_cost}")


def large_motion_settings(gn: GNSettings, coarse_iterations: int) -> GNSettings:
    """GN settings for a frame that moved too far for the default fit.

    A chamfer-like coarse stage (``GNSettings.coarse_iterations``), then a refinement that keeps ARAP soft
    (× 0.03), point-to-point pulls in both directions, correspondences within 0.1 m and LM damping 0.1 (the
    default, stiffer refinement pulls a strongly deformed pose back towards the source shape).
    """
    return replace(
        gn,
        coarse_iterations=coarse_iterations,
        iterations=max(gn.iterations, 30),
        max_distance_m=0.1,
        lambda_arap=0.03 * gn.lambda_arap,
        backward_weight=2.0,
        backward_point=1.0,
        lambda_point=1.0,
        rigid_iterations=0,
        damping=0.1,
        huber_m=1.0,
    )


def local_distant_settings(gn: GNSettings, coarse_iterations: int = 100) -> GNSettings:
    """GN settings of the local fit of a distant frame (``TrackSettings.distant_local``): the large-motion
    settings with a longer coarse stage, a stiff graph in that stage (ARAP 10 × the refinement's) and a longer
    refinement (60 iterations); no rigid jump, no annealing, no silhouette terms.
    """
    lm = large_motion_settings(gn, coarse_iterations)
    return replace(lm, coarse_arap=10.0, iterations=max(lm.iterations, 60))


def distant_frame_settings(gn: GNSettings, coarse_iterations: int = 100) -> GNSettings:
    """GN settings of the global fit of a distant frame (silhouettes barely overlap at the start, e.g. a pair of
    frames of a video far apart): the large-motion settings with an annealed coarse stage and silhouette terms in
    the refinement.

    Coarse stage (``gn.points // 2`` samples per iteration): a closed-form rigid chamfer ICP (40 iterations),
    then ``coarse_iterations`` chamfer iterations over 5 levels whose ARAP weight falls from the default
    tracker's (``gn.lambda_arap``) to the refinement's (× 0.03) and whose rejection distance falls from 1 m to
    the refinement's 0.1 m; ``run_track`` runs it on the coarse graph of ``TrackSettings.coarse_sigma_factor``.
    Without the rigid start the nearest-point pulls fold a limb onto its neighbour (a moose's far hind leg onto
    the near one) while the body is still moving into place; a stiff graph first moves the body and leaves the
    limbs to the softer levels. The refinement (30 iterations) adds the silhouette (weight 2) and coverage
    (weight 8) terms: source points that project off the mask are pulled back in, and mask pixels that nothing
    covers (thin legs, antlers) pull the nearest vertex out. Coverage assumes the source mesh can cover the
    frame's silhouette; where it cannot (surface the source frame did not see) it stretches the mesh, which is
    why ``run_track`` also runs ``local_distant_settings`` and keeps the better fit.
    """
    lm = large_motion_settings(gn, coarse_iterations)
    return replace(
        lm,
        coarse_rigid_iterations=40,
        coarse_levels=5,
        coarse_arap=gn.lambda_arap / lm.lambda_arap,
        coarse_points=max(gn.points // 2, 500),
        silhouette_weight=2.0,
        coverage_weight=8.0,
    )
