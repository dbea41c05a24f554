"""The skeleton stage: motion skeleton, skinning and skeletal motion from a tracked incomplete mesh.

``skeletonize(track)`` runs, without I/O:
1. local-separator curve skeleton with the vertex → node map (``curve_skeleton``),
2. clean-up into one tree (``cleanup``),
3. joint placement towards the medial axis (``joints``), then spurs cut: leaf branches that stick out of the
   body by less than twice their own thickness and do not move on their own (``cleanup.prune_spurs``),
4.–5. initial bones between functional nodes, motion-based splitting (``split``),
6. root and oriented tree, vertex → bone labels (``tree``),
7. SSDR seeded by the bone labels (``ssdr``),
8. skeletal motion and local rotations relative to the source-frame rest pose (``motion``), and, if
   ``pose_fit_rounds`` > 0, that pose refitted over the whole tree, alternating with the skin weights (``pose_fit``),
and, as the published baseline, plain SSDR with the same number of bones seeded without the skeleton.

Artefact helpers (used by ``t4d skeleton``): ``save_skeleton`` / ``load_motion_skeleton`` for
``OUT/skeleton.npz`` and ``save_track`` / ``load_track`` for ``OUT/track.npz``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from transfer4d.artefacts import load_npz, save_npz
from transfer4d.errors import ArtefactError, InputError
from transfer4d.kinematics import bbox_diagonal
from transfer4d.records import MotionSkeleton, Track
from transfer4d.skeleton.cleanup import clean_skeleton, prune_spurs
from transfer4d.skeleton.curve_skeleton import CurveSkeleton, curve_skeleton
from transfer4d.skeleton.joints import place_joints
from transfer4d.skeleton.motion import SkeletalMotion, skeletal_motion
from transfer4d.skeleton.pose_fit import refine_motion
from transfer4d.skeleton.simplify import fold_unsupported
from transfer4d.skeleton.split import functional_curves, node_moments, regroup_moments, split_curve
from transfer4d.skeleton.ssdr import SSDRResult, motion_cluster_labels, ssdr
from transfer4d.skeleton.tree import JointTree, build_joint_tree
from transfer4d.track.track import load_track, save_track  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

SKELETON_KEYS = (
    "joint_names", "joint_parents", "rest_joint_positions", "local_rotations", "root_translations",
    "joint_positions",
)  # fmt: skip


@dataclass(frozen=True)
class SkeletonSettings:
    """Stage settings (defaults are the Transfer4D paper's values where it gives them)."""

    grow_thresh: int = 64  # MSLS separator growth limit
    max_skeleton_vertices: int = 10000  # simplify denser meshes before MSLS
    max_prune_nodes: int = 3  # leaf branches with ≤ this many nodes are pruned
    spur_protrusion: float = 2.0  # leaf branches sticking out of the body < this × their thickness go (0: off)…
    spur_motion_rel: float = 0.002  # …unless they move against the body by more than this × diagonal (RMS)
    lambda_cpp: float = 0.8
    lambda_eucl: float = 0.2
    lambda_smooth: float = 200.0
    eps_split: float = 0.2
    max_splits: int = 3  # per curve
    rigid_rms_rel: float = 0.0005  # curves whose rigid-fit RMS is below this × diagonal are never split
    split_sample_vertices: int = 15000  # residual costs are computed on at most this many random vertices
    ssdr_iterations: int = 10
    max_influences: int = 4
    ssdr_smoothness: float = 1e-4
    ssdr_sample_vertices: int = 5000  # bone transforms are fitted on a stratified sample of this many
    min_bone_weight_fraction: float = 0.002  # a bone carrying less skin weight than this × vertices has no rotation
    pose_fit_rounds: int = 0  # whole-tree pose fit + weight refit rounds after the top-down fit (0: off; see README)
    pose_fit_max_move: float = 0.5  # …in which a joint moves at most this × its shortest bone from where it was placed
    baseline: bool = True  # also run plain SSDR (no skeleton) with the same number of bones
    simplify: bool = False  # fold joints the motion does not need into their parents (``simplify.py``)
    simplify_relative_budget: float = 0.1  # skeletal RMS may grow by this fraction…
    simplify_diagonal_budget: float = 0.001  # …or by this × the diagonal, whichever is larger
    seed: int = 0


@dataclass(frozen=True)
class SkeletonResult:
    """Everything the stage produces (see ``save_skeleton`` for the artefact layout)."""

    motion: SkeletalMotion
    tree: JointTree
    curve: CurveSkeleton  # cleaned curve skeleton, node positions after joint placement
    raw_node_positions: np.ndarray  # (N, 3) cleaned-skeleton node positions before placement
    ssdr: SSDRResult
    baseline: SSDRResult | None
    seconds: dict = field(default_factory=dict)
    reproducible: bool = False  # the curve skeleton ran seeded on one thread (``serial_pygel``)
    simplify_report: dict = field(default_factory=dict)  # joints folded and why (``simplify.py``)
    spur_report: dict = field(default_factory=dict)  # leaf branches pruned as spurs (``cleanup.prune_spurs``)
    unsupported_report: dict = field(default_factory=dict)  # joints whose bone was too light (``fold_unsupported``)

    @property
    def skeleton(self) -> MotionSkeleton:
        return self.motion.skeleton


def skeletonize(
    track: Track,
    *,
    settings: SkeletonSettings = SkeletonSettings(),  # noqa: B008 (frozen dataclass)
    progress: Callable[[int, int], None] | None = None,
) -> SkeletonResult:
    """Run the skeleton stage on a track (see the module docstring)."""
    s = settings
    X = np.asarray(track.vertices, dtype=np.float64)
    Y = np.asarray(track.trajectory, dtype=np.float64)
    src = int(track.source_frame)
    if not 0 <= src < Y.shape[0]:
        raise InputError(f"track: source_frame {src} outside 0..{Y.shape[0] - 1}")
    steps = 6 + s.ssdr_iterations + 1 + (s.ssdr_iterations + 1 if s.baseline else 0)
    done = [0]

    def tick(n: int = 1) -> None:
        done[0] += n
        if progress is not None:
            progress(min(done[0], steps), steps)

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    raw = curve_skeleton(
        X, track.faces, grow_thresh=s.grow_thresh, max_vertices=s.max_skeleton_vertices, seed=s.seed
    )
    seconds["curve_skeleton"] = time.perf_counter() - t0
    tick()
    t = time.perf_counter()
    cleaned = clean_skeleton(raw, max_prune_nodes=s.max_prune_nodes)
    seconds["cleanup"] = time.perf_counter() - t
    tick()
    t = time.perf_counter()
    placed = place_joints(
        cleaned.node_positions, cleaned.edges, cleaned.vertex_node, X, track.normals,
        lambda_cpp=s.lambda_cpp, lambda_eucl=s.lambda_eucl, lambda_smooth=s.lambda_smooth,
    )  # fmt: skip
    # RC sums over vertices; a uniform random subset keeps every ε (a ratio of RCs) and bounds the cost.
    sub = np.arange(len(X))
    if len(X) > s.split_sample_vertices:
        sub = np.sort(np.random.default_rng(s.seed).choice(len(X), s.split_sample_vertices, replace=False))
    diag = bbox_diagonal(X)
    rigid = (s.rigid_rms_rel * diag) ** 2
    moments = node_moments(X[sub], Y[:, sub], cleaned.vertex_node[sub], cleaned.num_nodes)
    spur_report: dict = {"spurs_removed": 0}
    if s.spur_protrusion > 0:
        pruned, kept_nodes, spur_report = prune_spurs(
            CurveSkeleton(node_positions=placed, edges=cleaned.edges, vertex_node=cleaned.vertex_node), X,
            spur_protrusion=s.spur_protrusion, moments=moments, eps_keep=s.eps_split,
            min_misfit_m=s.spur_motion_rel * diag,
        )  # fmt: skip
        if spur_report["spurs_removed"]:
            new_of_old = np.full(cleaned.num_nodes, -1, dtype=np.int64)
            new_of_old[cleaned.vertex_node] = pruned.vertex_node
            moments = regroup_moments(moments, new_of_old, pruned.num_nodes)
            cleaned = CurveSkeleton(
                node_positions=cleaned.node_positions[kept_nodes], edges=pruned.edges,
                vertex_node=pruned.vertex_node,
            )  # fmt: skip
            placed = pruned.node_positions
    seconds["joints"] = time.perf_counter() - t
    tick()
    t = time.perf_counter()
    curves = functional_curves(cleaned.num_nodes, cleaned.edges)
    splits = [
        split_curve(
            c, moments, eps_split=s.eps_split, max_splits=s.max_splits, rigid_cost_per_vertex_m2=rigid
        )
        for c in curves
    ]
    del moments
    seconds["split"] = time.perf_counter() - t
    tick()
    tree = build_joint_tree(placed, curves, splits, cleaned.vertex_node, X)
    tick()
    t = time.perf_counter()
    B = tree.num_bones
    adjacency = np.zeros((B, B), dtype=bool)
    for a in range(B):  # bones sharing a joint may share vertices
        for b in range(B):
            adjacency[a, b] = a != b and bool(np.intersect1d(tree.bone_joints[a], tree.bone_joints[b]).size)
    fit = ssdr(
        X, Y, track.faces, tree.vertex_bone, num_bones=B, bone_adjacency=adjacency,
        iterations=s.ssdr_iterations, max_influences=s.max_influences, smoothness=s.ssdr_smoothness,
        max_sample_vertices=s.ssdr_sample_vertices, seed=s.seed, progress=lambda d, n: tick(),
    )  # fmt: skip
    seconds["ssdr"] = time.perf_counter() - t
    t = time.perf_counter()
    motion = skeletal_motion(
        tree, fit.weights, fit.transforms, X, Y, source_frame=src,
        min_bone_weight=s.min_bone_weight_fraction * X.shape[0],
    )  # fmt: skip
    if s.pose_fit_rounds > 0:
        motion = refine_motion(
            motion, tree, fit.transforms, X, Y, track.faces, source_frame=src,
            rounds=s.pose_fit_rounds, seed=s.seed, max_move_factor=s.pose_fit_max_move,
        )  # fmt: skip
    # (with the pose fit on, every bone-carrying joint is refitted, light ones too, and none is folded)
    motion, unsupported_report = fold_unsupported(motion, s.min_bone_weight_fraction * X.shape[0])
    seconds["motion"] = time.perf_counter() - t
    simplify_report: dict = {}
    if s.simplify:
        t = time.perf_counter()
        motion, simplify_report = _simplified(motion, X, Y, s)
        seconds["simplify"] = time.perf_counter() - t
    tick()
    seconds["total"] = time.perf_counter() - t0
    seconds["total_cpu"] = time.process_time() - cpu0  # CPU seconds of this process (all threads)
    baseline = None
    if s.baseline:
        t = time.perf_counter()
        labels = motion_cluster_labels(X, Y, B, seed=s.seed)
        baseline = ssdr(
            X, Y, track.faces, labels, num_bones=B, iterations=s.ssdr_iterations,
            max_influences=s.max_influences, smoothness=s.ssdr_smoothness,
            max_sample_vertices=s.ssdr_sample_vertices, seed=s.seed, progress=lambda d, n: tick(),
        )  # fmt: skip
        seconds["baseline_ssdr"] = time.perf_counter() - t
    log.info(
        "skeleton: %d joints, %d bones, SSDR rmse %.5f m, %.1f s",
        len(motion.skeleton.joint_names), B, fit.rmse_m, seconds["total"],
    )  # fmt: skip
    curve = CurveSkeleton(node_positions=placed, edges=cleaned.edges, vertex_node=cleaned.vertex_node)
    return SkeletonResult(
        motion=motion, tree=tree, curve=curve, raw_node_positions=cleaned.node_positions,
        ssdr=fit, baseline=baseline, seconds=seconds, reproducible=raw.reproducible,
        simplify_report=simplify_report, spur_report=spur_report, unsupported_report=unsupported_report,
    )  # fmt: skip


def _simplified(motion: SkeletalMotion, X: np.ndarray, Y: np.ndarray, s: SkeletonSettings):
    """The motion skeleton with the joints it does not need folded into their parents, and the report."""
    from transfer4d.skeleton.simplify import folded_motion, simplify_skeleton

    out = simplify_skeleton(
        motion.skeleton, motion.joint_skin_weights, X, Y, relative_budget=s.simplify_relative_budget,
        diagonal_budget=s.simplify_diagonal_budget, seed=s.seed,
    )  # fmt: skip
    return folded_motion(motion, out.skeleton, out.kept, out.owner, out.skin_weights), out.report


# ------------------------------------------------------------------------------------------------ artefacts
def save_skeleton(
    path: str | Path, result: SkeletonResult, *, settings: SkeletonSettings | None = None
) -> Path:
    """Write ``skeleton.npz``.

    Keys: the ``MotionSkeleton`` fields (``joint_names`` unicode (J,), ``joint_parents`` int64 (J,),
    ``rest_joint_positions`` (J, 3), ``local_rotations`` (T, J, 3, 3), ``root_translations`` (T, 3),
    ``joint_positions`` (T, J, 3)); ``joint_is_helper`` (J,) bool; ``joint_skin_weights`` (V, J);
    bones: ``bone_vertex_labels`` (V,) int64, ``skin_weights`` (V, B), ``bone_transforms`` (T, B, 4, 4)
    (rigid, rest → frame t), ``bone_joint`` (B,) (motion-skeleton joint carrying bone b), ``bone_tree_joints``
    (B, 2); curve skeleton: ``curve_node_positions`` (N, 3) (after placement), ``curve_raw_node_positions``,
    ``curve_edges`` (E, 2), ``vertex_node`` (V,); ``tree_joint_positions`` (Jt, 3), ``tree_joint_parents``;
    ``settings_json``.
    """
    import json

    arrays = {
        **motion_skeleton_arrays(result.skeleton),
        "joint_is_helper": result.motion.is_helper,
        "joint_skin_weights": result.motion.joint_skin_weights,
        "bone_vertex_labels": result.tree.vertex_bone,
        "skin_weights": result.ssdr.weights,
        "bone_transforms": result.ssdr.transforms,
        "bone_joint": result.motion.bone_joint,
        "bone_tree_joints": result.tree.bone_joints,
        "curve_node_positions": result.curve.node_positions,
        "curve_raw_node_positions": result.raw_node_positions,
        "curve_edges": result.curve.edges,
        "vertex_node": result.curve.vertex_node,
        "tree_joint_positions": result.tree.joint_positions,
        "tree_joint_parents": result.tree.joint_parents,
        "settings_json": np.asarray(json.dumps(asdict(settings) if settings else {})),
    }
    return save_npz(path, arrays)


def motion_skeleton_arrays(ms: MotionSkeleton) -> dict[str, np.ndarray]:
    """The ``SKELETON_KEYS`` arrays of a ``MotionSkeleton`` (what ``load_motion_skeleton`` reads back)."""
    return {
        "joint_names": np.asarray(ms.joint_names, dtype=np.str_),
        "joint_parents": np.asarray(ms.joint_parents, dtype=np.int64),
        "rest_joint_positions": ms.rest_joint_positions,
        "local_rotations": ms.local_rotations,
        "root_translations": ms.root_translations,
        "joint_positions": ms.joint_positions,
    }


def motion_skeleton_from_arrays(arrays: dict, *, source: str = "skeleton.npz") -> MotionSkeleton:
    """``MotionSkeleton`` from a dict of arrays with the ``SKELETON_KEYS``."""
    missing = [k for k in SKELETON_KEYS if k not in arrays]
    if missing:
        raise ArtefactError(f"{source}: missing keys {', '.join(missing)}")
    for key in ("rest_joint_positions", "local_rotations", "root_translations", "joint_positions"):
        values = np.asarray(arrays[key])
        if not np.issubdtype(values.dtype, np.number) or not np.isfinite(values).all():
            raise ArtefactError(f"{source}: {key} holds non-finite or non-numeric values")
    rotations = np.asarray(arrays["local_rotations"], dtype=np.float64)
    if rotations.ndim == 4 and rotations.shape[-2:] == (3, 3) and rotations.size:
        if np.abs(np.linalg.det(rotations) - 1.0).max() > 1e-3:
            raise ArtefactError(f"{source}: local_rotations are not all rotations (determinant ≠ 1)")
    try:
        return MotionSkeleton(
            joint_names=tuple(str(n) for n in arrays["joint_names"]),
            joint_parents=np.asarray(arrays["joint_parents"], dtype=np.int64),
            rest_joint_positions=np.asarray(arrays["rest_joint_positions"], dtype=np.float64),
            local_rotations=np.asarray(arrays["local_rotations"], dtype=np.float64),
            root_translations=np.asarray(arrays["root_translations"], dtype=np.float64),
            joint_positions=np.asarray(arrays["joint_positions"], dtype=np.float64),
        )
    except ValueError as exc:
        raise ArtefactError(f"{source}: inconsistent skeleton arrays ({exc})") from None


def load_motion_skeleton(path: str | Path) -> MotionSkeleton:
    """Read the ``MotionSkeleton`` from ``skeleton.npz`` (``ArtefactError`` if missing or incomplete)."""
    return motion_skeleton_from_arrays(load_npz(path, required=SKELETON_KEYS), source=str(path))

# ------------------------------------------------------------------------------------------------ metrics
def skeleton_metrics(track: Track, result: SkeletonResult, *, gt=None) -> dict:
    """Metrics of the issue (``re_rel``, ``re_m``, ``re_rel_ssdr_only``, and with GT ``p2p_rel``,
    ``joint_err_rel``, limb coverage), plus ``re_rel_skeletal`` (LBS driven by the motion skeleton itself,
    i.e.
    what transfer consumes), ``joints``, ``bones``, ``seconds`` (stage, without the baseline).

    The diagonal is the GT complete mesh's bounding-box diagonal over the sequence when ``gt`` is given, else the
    source mesh's own.
    """
    from transfer4d.kinematics import forward_kinematics, skinning_matrices
    from transfer4d.metrics import reconstruction as rm
    from transfer4d.skeleton.ssdr import reconstruct

    X = np.asarray(track.vertices, dtype=np.float64)
    Y = np.asarray(track.trajectory, dtype=np.float64)
    diag = bbox_diagonal(gt.vertices) if gt is not None else bbox_diagonal(X)
    AM = reconstruct(X, result.ssdr.weights, result.ssdr.transforms)
    out: dict = {"diagonal_m": diag, "diagonal_from": "ground_truth" if gt is not None else "source_mesh"}
    out.update(rm.reconstruction_error(Y, AM, diagonal_m=diag))
    ms = result.skeleton
    world = forward_kinematics(
        ms.joint_parents, ms.rest_joint_positions, ms.local_rotations, ms.root_translations
    )
    skel_am = reconstruct(
        X, result.motion.joint_skin_weights, skinning_matrices(world, ms.rest_joint_positions)
    )
    out["re_rel_skeletal"] = rm.reconstruction_error(Y, skel_am, diagonal_m=diag)["re_rel"]
    del skel_am
    if result.baseline is not None:
        out["re_rel_ssdr_only"] = result.baseline.rmse_m / diag
    out["joints"] = len(ms.joint_names)
    out["joint_helpers"] = int(result.motion.is_helper.sum())
    if result.simplify_report:
        out["simplify"] = result.simplify_report
        out["joints_folded"] = len(result.simplify_report["joints_folded"])
    out["spurs_removed"] = int(result.spur_report.get("spurs_removed", 0))
    out["joints_unsupported_folded"] = list(result.unsupported_report.get("joints_unsupported_folded", []))
    out["bones"] = result.tree.num_bones
    out["vertices"] = int(X.shape[0])
    out["frames"] = int(Y.shape[0])
    out["seconds"] = result.seconds.get("total", float("nan"))
    out["cpu_seconds"] = result.seconds.get("total_cpu", float("nan"))
    out["seconds_by_step"] = result.seconds
    out["reproducible"] = bool(result.reproducible)
    if gt is not None and gt.vertices.shape[0] == Y.shape[0]:
        out["p2p_m"] = rm.point_to_plane_error(AM, gt.vertices, gt.faces)
        out["p2p_rel"] = out["p2p_m"] / diag
        src = int(track.source_frame)
        out["joints_inside_gt_pct"] = joints_inside_pct(ms.rest_joint_positions, gt.vertices[src], gt.faces)
        if gt.has_skeleton and gt.pixel_face is not None:
            vg = rm.source_vertex_gt_joints(gt, track.vertex_pixel, src)
            counts = np.bincount(vg[vg >= 0], minlength=len(gt.joint_names))
            visible = counts >= 20
            joints = ms.rest_joint_positions  # delivered skeleton joints (helpers at their pivots included)
            out["joint_err_m"] = rm.joint_error(gt.joint_positions[src], visible, joints)
            out["joint_err_rel"] = out["joint_err_m"] / diag
            out["gt_joints_visible"] = int(visible.sum())
            cov = rm.limb_coverage(vg, result.tree.vertex_bone, rm.gt_limbs(gt.joint_names, gt.joint_parents))
            out["limbs_visible"] = cov["visible"]
            out["limbs_with_bone"] = cov["covered"]
            out["limbs_missing"] = cov["missing"]
    elif gt is not None:
        log.warning(
            "ground truth has %d frames, track %d: skipping GT metrics", gt.vertices.shape[0], Y.shape[0]
        )
    return out


def joints_inside_pct(joint_positions: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Percentage of the joints (J, 3) inside the closed mesh (vertices (V, 3), faces): the motion skeleton's rest
    joints against the animal's complete true body at the source frame, where a partial view puts its joints from
    one side only (libigl's winding number)."""
    from transfer4d.transfer.medial import inside

    P = np.asarray(joint_positions, dtype=np.float64)
    return 100.0 * float(inside(vertices, faces, P).mean()) if P.shape[0] else 0.0
