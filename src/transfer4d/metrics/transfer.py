"""Transfer metrics — pure functions on arrays (plus ``peak_rss_mb``, a process measurement).

- ``joints_embedded_pct``: percentage of source joints embedded in the target (the published PJE).
- ``re_rel``: RMS vertex error of the retargeted motion against the target's ground-truth motion, divided by
  the ground truth's bounding-box diagonal (at its first frame).
- ``lpe_rel``: the same after a per-frame rigid (rotation + translation, no scale) Procrustes alignment of the
  prediction onto the ground truth — the local pose error.
"""

from __future__ import annotations

import resource
import sys

import numpy as np

from transfer4d.errors import ShapeError
from transfer4d.kinematics import kabsch


def joints_embedded_pct(embedded: np.ndarray) -> float:
    """embedded : (J,) bool → percentage in [0, 100]."""
    e = np.asarray(embedded, dtype=bool)
    return 100.0 * float(e.mean()) if e.size else 0.0


def bbox_diagonal(vertices: np.ndarray) -> float:
    """Bounding-box diagonal (metres) of (V, 3) vertices."""
    V = np.asarray(vertices, dtype=np.float64)
    return float(np.linalg.norm(V.max(0) - V.min(0)))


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


def summarise(per_frame: np.ndarray) -> dict:
    """mean / median / max of a per-frame error."""
    x = np.asarray(per_frame, dtype=np.float64)
    return {"mean": float(x.mean()), "median": float(np.median(x)), "max": float(x.max())}


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(rss) / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)


def transfer_metrics(
    *,
    embedded: np.ndarray,
    seconds: dict,
    pred: np.ndarray | None = None,
    gt: np.ndarray | None = None,
    protocol: str | None = None,
) -> dict:
    """The ``transfer_metrics.json`` content.

    embedded : (J,) bool
    seconds  : step → wall seconds
    pred, gt : (T, V, 3) retargeted and ground-truth target vertices (same order), or None (no ground truth)
    protocol : "self" | "cross" | None, recorded as given
    """
    out: dict = {"joints_embedded_pct": joints_embedded_pct(embedded), "seconds": dict(seconds)}
    if pred is not None and gt is not None:
        re = relative_vertex_error(pred, gt)
        lpe = local_pose_error(pred, gt)
        out.update(
            {
                "protocol": protocol,
                "re_rel": float(re.mean()),
                "lpe_rel": float(lpe.mean()),
                "re_rel_frames": summarise(re),
                "lpe_rel_frames": summarise(lpe),
                "gt_diagonal_m": bbox_diagonal(np.asarray(gt)[0]),
                "frames": int(re.shape[0]),
            }
        )
    out["peak_rss_mb"] = peak_rss_mb()
    return out
