"""The published reference figures: the Transfer4D paper's means, and the authors' per-sequence CSVs where they are
available (``../shared/data/published_scores``). A reference column of the report, never a claim of equality."""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

# Published reference figures (paper): metric key → (value, note).
PUBLISHED = {
    "iou_mean": (0.90, "paper IoU"),
    "dic_mean": (5.90e-3, "paper DIC"),
    "cross_pje": (84.0, "paper PJE %"),
    "track_s": (3630.0, "bear→cow, 120 frames, GPU"),
    "skeleton_s": (265.0, "bear→cow, 120 frames"),
    "embed_s": (45.0, "bear→cow, 120 frames"),
    "retarget_s": (16.0, "bear→cow, 120 frames"),
}

# Per-sequence CSVs of the authors: (file, column, our metric it corresponds to, scale to our units, label).
PUBLISHED_CSVS = (
    ("NICP.csv", "silh", "iou_mean", 1.0, "IoU (NICP tracker, the published method)"),
    ("NICP.csv", "depth", "dic_mean", 1.0, "DIC (NICP tracker)"),
    ("Lepard+NICP.csv", "silh", None, 1.0, "IoU (Lepard+NICP ablation)"),
    ("OcclusionFusion.csv", "silh", None, 1.0, "IoU (OcclusionFusion)"),
    ("Skeleton-Embedding-Joints.csv", "ours", "cross_pje", 100.0, "PJE % (Transfer4D)"),
    ("Skeleton-Embedding-Joints.csv", "ssdr", None, 100.0, "PJE % (SSDR skeleton)"),
    ("Skeleton-Embedding-Reconstruction.csv", "ours", None, 1.0, "RE (Transfer4D; paper's normalisation)"),
    ("Skeleton-Embedding-Reconstruction.csv", "ssdr", None, 1.0, "RE (SSDR; paper's normalisation)"),
    ("Skeleton-Embedding-LocalPose.csv", "ours", None, 1.0, "LPE (Transfer4D; paper's normalisation)"),
    ("Skeleton-Embedding-LocalPose.csv", "ssdr", None, 1.0, "LPE (SSDR; paper's normalisation)"),
)


def default_published_dir() -> Path | None:
    """``<repo>/../shared/data/published_scores`` if present (the shared data beside the checkout)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent.parent / "shared" / "data" / "published_scores"
        if (parent / "pyproject.toml").is_file() and candidate.is_dir():
            return candidate
    return None


def published_means(directory: Path | None) -> list[dict]:
    """Mean, median and n of the authors' per-sequence scores, one dict per (file, column) listed."""
    if directory is None:
        return []
    out = []
    for file, column, key, scale, label in PUBLISHED_CSVS:
        path = Path(directory) / file
        if not path.is_file():
            continue
        with open(path, newline="") as fh:
            values = [float(r[column]) * scale for r in csv.DictReader(fh) if r.get(column) not in (None, "")]
        if values:
            out.append(
                {
                    "file": file,
                    "column": column,
                    "key": key,
                    "label": label,
                    "n": len(values),
                    "mean": statistics.fmean(values),
                    "median": statistics.median(values),
                }
            )
    return out
