"""Transfer metrics — pure functions on arrays (plus ``peak_rss_mb``, a process measurement).

- ``joints_embedded_pct``: percentage of source joints embedded in the target (the published PJE).
- ``re_rel``: RMS vertex error of the retargeted motion against the target's ground-truth motion, divided by
  the ground truth's bounding-box diagonal (at its first frame).
- ``lpe_rel``: the same after a per-frame rigid (rotation + translation, no scale) Procrustes alignment of the
  prediction onto the ground truth — the local pose error.
- plausibility, without ground truth: ``edge_stretch`` — per frame, the 99th percentile of each mesh edge's
  stretch factor ``exp(|log(l_t / l_rest)|)`` (1 = unchanged; 2 = twice or half as long) against the bind pose.
  Skinning bends a limb with ~1.1–1.4× at the joint; a bone dragged off its part of the body gives spikes of
  many times.
"""

from __future__ import annotations

import resource
import sys
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from transfer4d.errors import ArtefactError, ShapeError
from transfer4d.kinematics import bbox_diagonal, kabsch  # noqa: F401 (bbox_diagonal: the metrics' normaliser, re-exported)


def joints_embedded_pct(embedded: np.ndarray) -> float:
    """embedded : (J,) bool → percentage in [0, 100]."""
    e = np.asarray(embedded, dtype=bool)
    return 100.0 * float(e.mean()) if e.size else 0.0




def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(pred, dtype=np.float64)
    G = np.asarray(gt, dtype=np.float64)
    if P.shape != G.shape or P.ndim != 3 or P.shape[2] != 3:
        raise ShapeError(f"prediction {P.shape} and ground truth {G.shape} must both be (T, V, 3)")
    return P, G


def relative_vertex_error(pred: np.ndarray, gt: np.ndarray, *, diagonal: float | None = None) -> np.ndarray:
    """Per-frame RMS vertex distance / diagonal.

    pred, gt : (T, V, 3) metres, same vertex order
    diagonal : normaliser in metres (default: ``bbox_diagonal(gt[0])``)
    returns  : (T,) dimensionless
    """
    P, G = _check_pair(pred, gt)
    d = bbox_diagonal(G[0]) if diagonal is None else float(diagonal)
    return np.sqrt(((P - G) ** 2).sum(-1).mean(-1)) / d


def local_pose_error(pred: np.ndarray, gt: np.ndarray, *, diagonal: float | None = None) -> np.ndarray:
    """Per-frame RMS vertex distance after the best rigid alignment of ``pred`` onto ``gt``, / diagonal.

    returns : (T,) dimensionless
    """
    P, G = _check_pair(pred, gt)
    R, t = kabsch(P, G)
    aligned = np.einsum("tab,tvb->tva", R, P) + t[:, None, :]
    return relative_vertex_error(aligned, G, diagonal=diagonal)


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 unique undirected edges (i < j) of (F, 3) triangles."""
    F = np.asarray(faces, dtype=np.int64)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    if edges.size == 0:
        return edges.reshape(0, 2)
    # one int64 key per edge: a 1-D unique sorts 8× faster than unique(axis=0), same (i, j) order
    n = int(edges.max()) + 1
    key = np.unique(edges[:, 0] * n + edges[:, 1])
    return np.stack([key // n, key % n], axis=1)


@dataclass(frozen=True)
class EdgeStretch:
    """How far an animated mesh's edges stray from their bind-pose lengths.

    p99_per_frame  : (T,) 99th percentile of the stretch factor exp(|log(l_t / l_rest)|), ≥ 1
    max_per_frame  : (T,) largest stretch factor per frame
    worst_frame    : frame of the largest p99
    vertex_stretch : (V,) largest stretch of any edge at each vertex in the worst frame (1 = untouched)
    """

    p99_per_frame: np.ndarray
    max_per_frame: np.ndarray
    worst_frame: int
    vertex_stretch: np.ndarray

    @property
    def p99_worst(self) -> float:
        return float(self.p99_per_frame[self.worst_frame])

    @property
    def max(self) -> float:
        return float(self.max_per_frame.max())


@dataclass(frozen=True)
class EdgeLengths:
    """A mesh's edges at rest, to measure how far deformed copies of it stray from their lengths.

    edges      : (E, 2) int64, edges shorter than 1e-3 × the median rest length (degenerate slivers, whose ratio
                 means nothing) left out
    difference : (E, V) csr, takes vertex positions to edge vectors (+1 at an edge's second end, −1 at its first)
    rest       : (E,) rest lengths > 0, metres
    """

    edges: np.ndarray
    difference: sp.csr_matrix
    rest: np.ndarray

    @classmethod
    def of(cls, rest_vertices: np.ndarray, faces: np.ndarray) -> EdgeLengths:
        """The edges of ``faces`` (F, 3) at ``rest_vertices`` (V, 3)."""
        X = np.asarray(rest_vertices, dtype=np.float64)
        E = mesh_edges(faces)
        nE = E.shape[0]
        difference = sp.csr_matrix(
            (np.repeat([1.0, -1.0], nE), (np.tile(np.arange(nE), 2), np.concatenate([E[:, 1], E[:, 0]]))),
            shape=(nE, X.shape[0]),
        )
        # rest lengths the same way as the frames' (an unmoved edge is exactly 1×)
        rest = np.sqrt(np.einsum("ei,ei->e", *(2 * [difference @ X])))
        keep = rest > 1e-3 * max(float(np.median(rest)), 1e-300) if rest.size else rest.astype(bool)
        return cls(E[keep], difference[keep], rest[keep])

    def stretch_factors(self, frames: np.ndarray) -> np.ndarray:
        """(t, E) stretch factor max(l / l_rest, l_rest / l) = exp(|log(l / l_rest)|) of the edges in ``frames``
        (t, V, 3). On a 42k-vertex target this is 5× faster than gathering both ends and taking log and exp (the
        fold step measures the stretch after every trial)."""
        t, V = frames.shape[:2]
        d = (self.difference @ frames.transpose(1, 0, 2).reshape(V, 3 * t)).reshape(-1, t, 3)
        ratio = np.maximum(np.sqrt(np.einsum("eti,eti->te", d, d)), 1e-300) / self.rest
        return np.maximum(ratio, 1.0 / ratio)


def edge_stretch(
    rest_vertices: np.ndarray, faces: np.ndarray, animated: np.ndarray, *, chunk_frames: int = 16
) -> EdgeStretch:
    """Edge-length stretch of ``animated`` against ``rest_vertices`` (the bind pose).

    rest_vertices : (V, 3) metres
    faces         : (F, 3) int
    animated      : (T, V, 3) metres, same vertex order
    Degenerate slivers are left out (``EdgeLengths``). Frames are processed in chunks, so memory stays
    O(chunk × E).
    """
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(animated, dtype=np.float64)
    if Y.ndim != 3 or Y.shape[1:] != X.shape:
        raise ShapeError(f"animated {Y.shape} must be (T, V={X.shape[0]}, 3)")
    lengths = EdgeLengths.of(X, faces)
    E = lengths.edges
    T = Y.shape[0]
    p99, worst = np.ones(T), np.ones(T)
    for t0 in range(0, T, chunk_frames):
        factor = lengths.stretch_factors(Y[t0 : t0 + chunk_frames])
        if factor.shape[1]:
            p99[t0 : t0 + chunk_frames] = np.percentile(factor, 99, axis=1)
            worst[t0 : t0 + chunk_frames] = factor.max(axis=1)
    worst_frame = int(np.argmax(p99)) if T else 0
    vertex_stretch = np.ones(X.shape[0])
    if T and E.shape[0]:
        factor = lengths.stretch_factors(Y[worst_frame : worst_frame + 1])[0]
        np.maximum.at(vertex_stretch, E[:, 0], factor)
        np.maximum.at(vertex_stretch, E[:, 1], factor)
    return EdgeStretch(p99, worst, worst_frame, vertex_stretch)


STRETCH_WARN = 1.5  # worst-frame p99 above this: the result is likely visibly mangled somewhere
SPIKE_FACTOR = 2.0  # an edge at twice (or half) its rest length marks its vertices as spiked


@dataclass(frozen=True)
class Plausibility:
    """The plausibility part of ``transfer_metrics.json`` (no ground truth needed): the animated target's edge
    stretch against its bind pose (``EdgeStretch``), summarised.

    stretch_p99_worst      : p99 stretch factor of the worst frame (≥ 1)
    stretch_max            : the largest stretch factor of any edge in any frame
    stretch_worst_frame    : that worst frame
    stretch_p99_median     : median over frames of the p99
    stretch_p99_per_frame  : (T,) list
    stretched_vertices_pct : share of vertices with an edge stretched more than ``SPIKE_FACTOR`` in the worst frame
    stretch_worst_joints   : the joints that dominate most of those spiked vertices, with their counts — where to
                             look when the result is mangled
    """

    stretch_p99_worst: float
    stretch_max: float
    stretch_worst_frame: int
    stretch_p99_median: float
    stretch_p99_per_frame: tuple[float, ...]
    stretched_vertices_pct: float
    stretch_worst_joints: dict[str, int]

    def to_json(self) -> dict:
        return {**self.__dict__, "stretch_p99_per_frame": list(self.stretch_p99_per_frame)}


def stretch_metrics(stretch: EdgeStretch, dominant_joint: np.ndarray, joint_names) -> Plausibility:
    """``Plausibility`` of an ``EdgeStretch``.

    dominant_joint : (V,) int — the joint with each vertex's largest skin weight
    joint_names    : names by joint index
    """
    spiked = stretch.vertex_stretch > SPIKE_FACTOR
    counts = np.bincount(np.asarray(dominant_joint)[spiked], minlength=len(joint_names))
    order = np.argsort(-counts, kind="stable")
    return Plausibility(
        stretch_p99_worst=stretch.p99_worst,
        stretch_max=stretch.max,
        stretch_worst_frame=int(stretch.worst_frame),
        stretch_p99_median=float(np.median(stretch.p99_per_frame)),
        stretch_p99_per_frame=tuple(float(x) for x in stretch.p99_per_frame),
        stretched_vertices_pct=100.0 * float(spiked.mean()) if spiked.size else 0.0,
        stretch_worst_joints={str(joint_names[j]): int(counts[j]) for j in order[:5] if counts[j] > 0},
    )


def summarise(per_frame: np.ndarray) -> dict:
    """mean / median / max of a per-frame error."""
    x = np.asarray(per_frame, dtype=np.float64)
    return {"mean": float(x.mean()), "median": float(np.median(x)), "max": float(x.max())}


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(rss) / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)


def seen_surface_error(
    pred: np.ndarray,
    gt: np.ndarray,
    faces: np.ndarray,
    vertex_pixel: np.ndarray,
    pixel_face: np.ndarray,
    pixel_bary: np.ndarray,
    *,
    diagonal: float,
) -> dict:
    """A self-transfer's local pose error on the surface the camera saw, apart from the surface it never saw.

    From one view most of an animal is never seen (58–77% of the real gallop's vertices, in no frame): what its
    far legs did is not in the capture, and it dominates ``lpe_rel``. Here the prediction and the truth are
    compared at the GT surface points under the source mesh's pixels (the points the track follows), aligned
    rigidly on those points per frame.

    pred, gt     : (T, V, 3) the retargeted and the true GT-mesh vertices (file order), metres; NaN rows in pred
                   (vertices the target's preparation dropped) leave out the points on their faces
    faces        : (F, 3) the GT mesh's faces
    vertex_pixel : (n, 2) (row, column) of each source vertex in the source frame (negative: not from it)
    pixel_face, pixel_bary : (H, W) and (H, W, 3) the GT face and barycentrics under each source-frame pixel
    diagonal     : normaliser, metres (``GroundTruthComparison.gt_diagonal_m``, so that it compares with lpe_rel)
    returns      : {"lpe_rel_seen": mean over frames, "seen_points": points compared, "seen_area_pct": share of
                   the GT mesh's area under some pixel of the source frame (at the first frame's shape), percent;
                   the pixel-exact counterpart of the track stage's ``coverage_source`` (``track.evaluate.coverage``:
                   GT area within 1 cm of the source mesh; 1–10 points apart on the six real-transfer captures)}
    """
    from transfer4d.metrics.tracking import true_trajectory

    true_points, ok = true_trajectory(vertex_pixel, pixel_face, pixel_bary, faces, gt)
    pred_points, _ = true_trajectory(vertex_pixel, pixel_face, pixel_bary, faces, pred)
    ok &= np.isfinite(pred_points).all(axis=(0, 2))
    tri = np.asarray(gt, dtype=np.float64)[0][np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    under = np.unique(np.asarray(pixel_face)[np.asarray(pixel_face) >= 0])
    seen_area_pct = 100.0 * float(area[under].sum() / max(area.sum(), 1e-30))
    if ok.sum() < 3:
        return {"lpe_rel_seen": None, "seen_points": int(ok.sum()), "seen_area_pct": seen_area_pct}
    lpe = local_pose_error(pred_points[:, ok], true_points[:, ok], diagonal=diagonal)
    return {"lpe_rel_seen": float(lpe.mean()), "seen_points": int(ok.sum()), "seen_area_pct": seen_area_pct}


@dataclass(frozen=True)
class GroundTruthComparison:
    """The retargeted motion against the target's ground-truth motion (synthetic captures, self-transfer).

    protocol        : "self" | "cross" | None, as given
    re_rel, lpe_rel : mean over frames of ``relative_vertex_error`` / ``local_pose_error``
    re_rel_frames, lpe_rel_frames : their mean / median / max over frames
    gt_diagonal_m   : the normaliser (ground truth's bounding-box diagonal at its first frame)
    frames_compared : frames compared (the shorter of the two)
    lpe_rel_seen, seen_points, seen_area_pct : self-transfers with the capture's per-pixel truth only (else
                      None): ``seen_surface_error``
    """

    protocol: str | None
    re_rel: float
    lpe_rel: float
    re_rel_frames: dict[str, float]
    lpe_rel_frames: dict[str, float]
    gt_diagonal_m: float
    frames_compared: int
    lpe_rel_seen: float | None = None
    seen_points: int | None = None
    seen_area_pct: float | None = None

    @classmethod
    def of(cls, pred: np.ndarray, gt: np.ndarray, protocol: str | None) -> GroundTruthComparison:
        """pred, gt : (T, V, 3) retargeted and ground-truth target vertices (same order), metres"""
        re = relative_vertex_error(pred, gt)
        lpe = local_pose_error(pred, gt)
        return cls(
            protocol=protocol,
            re_rel=float(re.mean()),
            lpe_rel=float(lpe.mean()),
            re_rel_frames=summarise(re),
            lpe_rel_frames=summarise(lpe),
            gt_diagonal_m=bbox_diagonal(np.asarray(gt)[0]),
            frames_compared=int(re.shape[0]),
        )


@dataclass(frozen=True)
class TransferMetrics:
    """What the transfer stage writes to ``transfer_metrics.json``, typed (``to_json`` gives the file's flat
    layout, ``load_transfer_metrics`` reads it back).

    joints_embedded_pct : PJE, percent
    seconds      : step → wall seconds (prepare, align, embed, weights, retarget, export)
    plausibility : ``Plausibility`` of the animated target
    ground_truth : ``GroundTruthComparison``, or None without ground truth
    peak_rss_mb  : the process's peak memory
    target, result : the target's name and the written file
    fps, source_frame, rest_frame, joints, frames, retarget : the animation written (frames per second, the
                   skeleton's own rest frame (the track's source frame), the frame the target's bind pose stands
                   for (``--rest-frame``), the motion skeleton's joints, frames, the retargeting mode)
    report       : the steps' own reports (target preparation, alignment, embedding, weights)
    """

    joints_embedded_pct: float
    seconds: dict[str, float]
    plausibility: Plausibility
    ground_truth: GroundTruthComparison | None
    peak_rss_mb: float
    target: str
    result: str
    fps: float
    source_frame: int
    rest_frame: int
    joints: int
    frames: int
    retarget: str
    report: dict

    @property
    def total_seconds(self) -> float:
        return float(sum(self.seconds.values()))

    def to_json(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k not in ("plausibility", "ground_truth")}
        out.update(self.plausibility.to_json())
        if self.ground_truth is not None:
            out.update(self.ground_truth.__dict__)
        return out

    @classmethod
    def from_json(cls, data: dict, source: str = "transfer_metrics.json") -> TransferMetrics:
        """The record of a ``to_json`` dict (extra keys, e.g. the pipeline's ``settings_hash``, are ignored);
        a missing or mistyped key is an ``ArtefactError`` naming ``source``."""
        if not isinstance(data, dict):
            raise ArtefactError(f"{source}: not a JSON object")
        if "rest_frame" not in data and "source_frame" in data:  # written before --rest-frame: the source frame
            data = {**data, "rest_frame": data["source_frame"]}

        def pick_from(values: dict, kinds: dict) -> dict:
            for name, value in values.items():
                if not _is_json_kind(value, kinds[name]):
                    raise ArtefactError(f"{source}: {name!r} is {value!r}, not {_kind_name(kinds[name])}")
            return values

        def pick(kinds: dict) -> dict:
            missing = [name for name in kinds if name not in data]
            if missing:
                raise ArtefactError(f"{source}: no {missing[0]!r} (not written by this version's t4d transfer?)")
            return pick_from({name: data[name] for name in kinds}, kinds)

        plaus = pick(_PLAUSIBILITY_KINDS)
        plaus["stretch_p99_per_frame"] = tuple(plaus["stretch_p99_per_frame"])
        ground_truth = None
        if "re_rel" in data:
            seen = {k: data[k] for k in _GT_SEEN_KINDS if data.get(k) is not None}  # optional: older files lack them
            ground_truth = GroundTruthComparison(**pick(_GT_KINDS), **pick_from(seen, _GT_SEEN_KINDS))
        return cls(
            plausibility=Plausibility(**plaus), ground_truth=ground_truth, **pick(_TOP_KINDS)
        )


# JSON kinds of the record's fields, for ``from_json``'s checks (float accepts int)
_PLAUSIBILITY_KINDS = {
    "stretch_p99_worst": float, "stretch_max": float, "stretch_worst_frame": int, "stretch_p99_median": float,
    "stretch_p99_per_frame": list, "stretched_vertices_pct": float, "stretch_worst_joints": dict,
}  # fmt: skip
_GT_KINDS = {
    "protocol": (str, type(None)), "re_rel": float, "lpe_rel": float, "re_rel_frames": dict, "lpe_rel_frames": dict,
    "gt_diagonal_m": float, "frames_compared": int,
}  # fmt: skip
_GT_SEEN_KINDS = {"lpe_rel_seen": float, "seen_points": int, "seen_area_pct": float}
_TOP_KINDS = {
    "joints_embedded_pct": float, "seconds": dict, "peak_rss_mb": float, "target": str, "result": str,
    "fps": float, "source_frame": int, "rest_frame": int, "joints": int, "frames": int, "retarget": str,
    "report": dict,
}  # fmt: skip


def _kind_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join("null" if k is type(None) else k.__name__ for k in kinds)


def _is_json_kind(value, kind) -> bool:
    if isinstance(kind, tuple):
        return any(_is_json_kind(value, k) for k in kind)
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def load_transfer_metrics(path) -> TransferMetrics:
    """Read ``transfer_metrics.json`` (an ``ArtefactError`` naming the file when it is missing or malformed)."""
    from transfer4d.artefacts import read_json

    return TransferMetrics.from_json(read_json(path), str(path))
