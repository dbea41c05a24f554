"""The transfer stage: source motion skeleton + target mesh → rigged, skinned, animated target (pure).

Steps (each timed in ``TransferResult.seconds``): prepare (clean, orientation candidates), embed (skeleton
into the target, best candidate), weights (bone heat), retarget (motion on the embedded skeleton + linear
blend skinning). Export is done by the command (``t4d transfer``)."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from transfer4d.kinematics import merge_joints
from transfer4d.records import MotionSkeleton
from transfer4d.transfer.bone_heat import (
    MEDIAL_RANK,
    BoneHeatResult,
    bone_heat_weights,
    dense_from_influences,
    limit_influences,
)
from transfer4d.transfer.embed import Embedding, embed_skeleton
from transfer4d.transfer.prepare import AlignedTarget, PreparedTarget, align_target_candidates, prepare_target
from transfer4d.transfer.retarget import deform, retarget_motion

if TYPE_CHECKING:
    from transfer4d.metrics.transfer import Plausibility

log = logging.getLogger(__name__)

STEPS = ("prepare", "embed", "weights", "retarget")


@dataclass(frozen=True)
class TransferSettings:
    """Options of the transfer stage.

    keep_largest   : keep only the target's largest connected component
    fill_holes     : close boundary loops of the target
    rotate : (3, 3) explicit file→source rotation of the target (skips the orientation search), or
                     None
    up             : (3,) the target file's up axis (restricts the search), or None
    unit_scale     : multiply the target's coordinates by this (None: automatic for gross unit mismatches)
    refine         : articulated refinement of the embedding (None: automatic)
    heat_constant  : c in the bone-heat H_vv = c / d²
    medial_rank    : how much a vertex's bones are ranked from its medial point (``bone_heat``; 0 = Pinocchio's
                     ranking by the vertex's own distance)
    max_influences : joints per vertex in the exported skin
    orientation_candidates : how many of the best rigid alignments to embed before choosing
    rigid_weight   : weight of the rigid alignment cost when choosing among embedded candidates
    retarget       : "delta" (the target keeps its rest shape; rotations from the source's rest are
                     applied to it) or "absolute" (the source's bone directions are copied)
    merge_unembedded : fold joints that could not be embedded into their nearest embedded ancestor (the
                     exported skeleton then has only embedded joints); False keeps them where they ended
    in_place       : the target is already in the source frame, in metres (the capture's own mesh, ``--target
                     gt``): no orientation search, no scaling; the embedding only repairs joints left outside
    fold_rounds    : with ``merge_unembedded``, at most this many stretching leaf chains are folded one after
                     the other while the target stays stretched (each must cut the stretch by ``FOLD_GAIN``)
    max_correction_deg : "absolute" only: rest-pose differences per bone up to this are corrected (bone
                     directions follow the source); larger ones count as anatomy (None: always correct)
    """

    keep_largest: bool = False
    fill_holes: bool = True
    rotate: np.ndarray | None = None
    up: np.ndarray | None = None
    unit_scale: float | None = None
    refine: bool | None = None
    heat_constant: float = 1.0
    medial_rank: float = MEDIAL_RANK
    max_influences: int = 4
    orientation_candidates: int = 6
    rigid_weight: float = 0.25
    retarget: str = "delta"
    merge_unembedded: bool = True
    in_place: bool = False
    fold_rounds: int = 3
    max_correction_deg: float | None = 50.0


@dataclass(frozen=True)
class TransferResult:
    """Everything the transfer produced (source frame, metres).

    prepared     : cleaned target (file axes) with ``prepared_of_original``
    aligned      : the target moved into the source frame (``aligned.vertices`` is the rest mesh)
    embedding    : embedded skeleton
    heat         : bone-heat weights and fallback counts
    skin_joints  : (V, k) int64 — exported influences
    skin_weights : (V, k) float64 — rows sum to 1
    motion       : the target's MotionSkeleton (rest = embedded joints; joints that could not be embedded
                   folded into their nearest embedded ancestor unless ``merge_unembedded`` is off)
    kept_joints  : (J_kept,) int64 — source joint index of each of ``motion``'s joints
    vertices     : (T, V, 3) float64 — retargeted mesh per frame (prepared vertex order)
    seconds      : wall time per step
    stretch      : ``EdgeStretch`` of ``vertices`` against the rest mesh, when the fold step measured it (else None)
    """

    prepared: PreparedTarget
    aligned: AlignedTarget
    embedding: Embedding
    heat: BoneHeatResult
    skin_joints: np.ndarray
    skin_weights: np.ndarray
    motion: MotionSkeleton
    kept_joints: np.ndarray
    vertices: np.ndarray
    seconds: dict = field(default_factory=dict)
    stretch: object = None

    @property
    def faces(self) -> np.ndarray:
        return self.aligned.faces

    @property
    def rest_vertices(self) -> np.ndarray:
        return self.aligned.vertices

    def vertices_in_file_order(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, n, 3) retargeted vertices of the file vertices that were kept, and their file indices (n,)."""
        kept = np.nonzero(self.prepared.prepared_of_original >= 0)[0]
        return self.vertices[:, self.prepared.prepared_of_original[kept]], kept

    def write_glb(self, path, *, fps: float = 30.0):
        """Export the skinned, animated target as ``path`` (.glb, atomic); returns the path."""
        from transfer4d.io.gltf import Skin, write_glb

        skin = Skin(self.skin_joints, self.skin_weights)
        return write_glb(path, self.rest_vertices, self.faces, self.motion, skin, fps=fps)

    def plausibility(self) -> Plausibility:
        """Edge stretch of the animated target against its bind pose (``metrics.transfer.stretch_metrics``)."""
        from transfer4d.metrics.transfer import edge_stretch, stretch_metrics

        stretch = self.stretch
        if stretch is None:
            stretch = edge_stretch(self.rest_vertices, self.faces, self.vertices)
        return stretch_metrics(stretch, dominant_joints(self.skin_joints, self.skin_weights), self.motion.joint_names)

    def report(self) -> dict:
        return {
            "target": self.prepared.report,
            "alignment": {k: v for k, v in self.aligned.report.items()},
            "embedding": dict(self.embedding.report),
            "weights": {
                "invisible_vertices": self.heat.invisible_vertices,
                "fallback_components": self.heat.fallback_components,
                "fallback_vertices": self.heat.fallback_vertices,
            },
        }


def transfer(
    source: MotionSkeleton,
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    *,
    settings: TransferSettings | None = None,
    name: str = "target",
    progress: Callable[[int, int], None] | None = None,
) -> TransferResult:
    """Embed ``source``'s skeleton into the target mesh, skin it and retarget the motion.

    source          : motion skeleton (camera frame of the source frame)
    target_vertices : (V, 3) as read from the file (any units, any orientation)
    target_faces    : (F, 3) int
    name            : the target's file name, for messages
    raises          : InputError for unusable meshes (naming ``name``)
    """
    settings = settings or TransferSettings()
    seconds: dict[str, float] = {}
    done = 0

    def advance() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, len(STEPS))

    def tick(step: str, t0: float) -> None:
        seconds[step] = time.perf_counter() - t0
        advance()

    t0 = time.perf_counter()
    joints = np.asarray(source.rest_joint_positions, dtype=np.float64)
    source_size = float(np.linalg.norm(joints.max(0) - joints.min(0)))
    prepared = prepare_target(
        target_vertices,
        target_faces,
        name=name,
        keep_largest=settings.keep_largest,
        fill_holes=settings.fill_holes,
        unit_scale=1.0 if settings.in_place else settings.unit_scale,
        source_size_m=source_size if source_size > 0 else None,
    )
    candidates = align_target_candidates(
        prepared,
        joints,
        source.joint_parents,
        rotate=settings.rotate,
        up=settings.up,
        name=name,
        top_k=settings.orientation_candidates,
        in_place_known=settings.in_place,
    )
    tick("prepare", t0)

    # A rigid fit cannot rank orientations of a differently posed target reliably (a biped with spread limbs
    # fits nearly as well facing backwards): embed the best few and keep the one whose embedded skeleton fits
    # the target best with the least re-posing.
    t0 = time.perf_counter()

    def cost(ae) -> float:  # embedded fit + articulation it needed + a little of the rigid fit
        return ae[1].report["total_cost"] + settings.rigid_weight * ae[0].score

    # quick trial embeddings (3 sweeps, no repairs) of every candidate, then the full embedding of the best two
    def embed(a, **quick):
        return embed_skeleton(a, joints, source.joint_parents, refine=settings.refine, **quick)

    if len(candidates) > 2:
        trial = [(a, embed(a, sweeps=3, repair_rounds=0)) for a in candidates]
        candidates = [a for a, _ in sorted(trial, key=lambda ae: cost(ae))[:2]]
    tried = [(a, embed(a)) for a in candidates]

    aligned, embedding = min(tried, key=cost)
    if len(tried) > 1:
        log.info(
            "orientation: %s (costs %s)",
            aligned.report["orientation"],
            ", ".join(f"{cost(ae):.3f}" for ae in tried),
        )
    tick("embed", t0)

    skinned = _skin_and_retarget(source, aligned, embedding, embedding.embedded, settings, seconds)
    advance()
    skinned, stretch = _fold_limbs_without_a_part(source, aligned, embedding, skinned, settings, seconds)
    embedding, skinned, stretch = _lay_limbs_to_free_tips(source, aligned, embedding, skinned, stretch, settings,
                                                          seconds)  # fmt: skip
    advance()
    unhosted = np.flatnonzero(~skinned.hosted)
    embedding.report["not_embedded"] = [int(j) for j in unhosted]
    embedding.report["not_embedded_names"] = [source.joint_names[j] for j in unhosted]
    embedding.report["merged_into_ancestor"] = int(unhosted.size) if skinned.driven is not source else 0
    if not np.array_equal(skinned.hosted, embedding.embedded):
        embedding = dataclasses.replace(embedding, embedded=skinned.hosted)
    log.info("transfer: %s", ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items()))
    return TransferResult(
        prepared=prepared,
        aligned=aligned,
        embedding=embedding,
        heat=skinned.heat,
        skin_joints=skinned.skin_joints,
        skin_weights=skinned.skin_weights,
        motion=skinned.motion,
        kept_joints=skinned.kept,
        vertices=skinned.vertices,
        seconds=seconds,
        stretch=stretch,
    )


class _Skinned(NamedTuple):
    driven: MotionSkeleton  # the source with the joints the target does not host folded away
    kept: np.ndarray  # (J_kept,) source joint of each driven joint
    heat: object
    skin_joints: np.ndarray
    skin_weights: np.ndarray
    motion: MotionSkeleton  # retargeted
    vertices: np.ndarray  # (T, V, 3) animated target
    hosted: np.ndarray  # (J,) bool: source joints the target hosts


def _skin_and_retarget(
    source, aligned, embedding, hosted: np.ndarray, settings: TransferSettings, seconds: dict[str, float]
) -> _Skinned:
    """Bone-heat weights, retargeted motion and the animated target for the joints ``hosted`` (J,) bool;
    the time of each adds to ``seconds["weights"]`` and ``seconds["retarget"]``."""
    t0 = time.perf_counter()
    # A joint the target cannot host is folded into its nearest embedded ancestor rather than left floating
    # outside the mesh, where bone heat would still hand it the vertices that see it.
    driven, kept = source, np.arange(len(source.joint_names))
    if settings.merge_unembedded and not hosted.all():
        driven, kept = merge_joints(source, hosted)
        log.info("merged %d joints the target cannot host into their ancestors: %s", int((~hosted).sum()),
                 ", ".join(source.joint_names[j] for j in np.flatnonzero(~hosted)))  # fmt: skip
    target_rest = embedding.rest_joint_positions[kept]
    heat = bone_heat_weights(
        aligned.vertices, aligned.faces, target_rest, driven.joint_parents, heat_constant=settings.heat_constant,
        medial_rank=settings.medial_rank,
    )
    skin_joints, skin_weights = limit_influences(heat.weights, settings.max_influences)
    t1 = time.perf_counter()
    seconds["weights"] = seconds.get("weights", 0.0) + t1 - t0
    motion = retarget_motion(
        driven, target_rest, size_ratio=embedding.size_ratio, mode=settings.retarget,
        max_correction_deg=settings.max_correction_deg,
    )  # fmt: skip
    dense = dense_from_influences(skin_joints, skin_weights, len(driven.joint_names))
    vertices = deform(motion, aligned.vertices, dense)
    seconds["retarget"] = seconds.get("retarget", 0.0) + time.perf_counter() - t1
    return _Skinned(driven, kept, heat, skin_joints, skin_weights, motion, vertices, hosted)


def _stretch(aligned, skinned: _Skinned):
    from transfer4d.metrics.transfer import edge_stretch

    return edge_stretch(aligned.vertices, aligned.faces, skinned.vertices)


def dominant_joints(skin_joints: np.ndarray, skin_weights: np.ndarray) -> np.ndarray:
    """(V,) the joint of each vertex's largest skin weight (``skin_joints``, ``skin_weights``: (V, k))."""
    return skin_joints[np.arange(skin_joints.shape[0]), np.argmax(skin_weights, axis=1)]


def _fold_if_better(source, aligned, embedding, skinned, chain, settings, seconds, before):
    """(the result with the source joints ``chain`` folded into their ancestors, its ``EdgeStretch``) if that
    cuts the worst-frame stretch p99 by ``FOLD_GAIN``, else (``skinned``, ``before``: its ``EdgeStretch``)."""
    hosted = skinned.hosted.copy()
    hosted[chain] = False
    if hosted.sum() < 2:  # a skeleton needs a bone: never fold every limb into the root
        return skinned, before
    folded = _skin_and_retarget(source, aligned, embedding, hosted, settings, seconds)
    after = _stretch(aligned, folded)
    names = [source.joint_names[j] for j in chain]
    log.info("folding %s: stretch p99 %.2f× kept, %.2f× folded", names, before.p99_worst, after.p99_worst)
    return (folded, after) if after.p99_worst < before.p99_worst / FOLD_GAIN else (skinned, before)


def _worst_leaf_chain(source, skinned: _Skinned, stretch, skip: frozenset = frozenset()) -> list[int]:
    """The source joints from the one that dominates most spiked vertices of the worst frame (``stretch``: the
    ``EdgeStretch`` of ``skinned``) down to its leaf, for the most dominant joint where that is an unbranched
    chain of at most ``FOLD_CHAIN_MAX`` joints below the root, not starting at a joint in ``skip`` ([] if none
    is). Chains are those of the skeleton that drives the target: the joints it does not host are folded
    already, so the bone they leave (a shoulder joint to an ear's tip, past an unhosted joint) is a chain too."""
    from transfer4d.metrics.transfer import SPIKE_FACTOR

    spiked = stretch.vertex_stretch > SPIKE_FACTOR
    if not spiked.any():
        return []
    dominant = skinned.kept[dominant_joints(skinned.skin_joints, skinned.skin_weights)]
    counts = np.bincount(dominant[spiked], minlength=len(source.joint_names))
    children = _driven_children(skinned.driven.joint_parents, skinned.kept, len(source.joint_names))
    for worst in np.argsort(-counts, kind="stable"):
        worst = int(worst)
        if counts[worst] == 0:
            break
        if worst == 0 or worst in skip:
            continue  # the root is never folded; a chain tried before is not tried again
        chain, j = [worst], worst
        while len(children[j]) == 1:
            j = int(children[j][0])
            chain.append(j)
        if len(children[j]) <= 1 and len(chain) <= FOLD_CHAIN_MAX:
            return chain
    return []


def _driven_children(driven_parents: np.ndarray, kept: np.ndarray, num_joints: int) -> list[list[int]]:
    """Per source joint (``num_joints``), its children in the skeleton that drives the target, as source joints:
    ``driven_parents`` (J_kept,) that skeleton's parents, ``kept`` (J_kept,) the source joint of each of its joints
    (``merge_joints`` hangs a hosted joint from its nearest hosted ancestor); folded joints have none."""
    children: list[list[int]] = [[] for _ in range(num_joints)]
    for n, p in enumerate(driven_parents):
        if p >= 0:
            children[int(kept[p])].append(int(kept[n]))
    return children


def _fold_limbs_without_a_part(source, aligned, embedding, skinned: _Skinned, settings, seconds):
    """(``skinned``, or the same with limbs folded into their ancestors where that is clearly more plausible
    (worst-frame stretch p99 lower by ``FOLD_GAIN``), tried only when the stretch is above ``STRETCH_WARN``:

    1. the limbs that end far from every target tip (a trunk laid through a wolf's chest tears the target when it
       moves; one that sits quietly inside costs nothing and keeps its joints);
    2. then the end of the chain that dominates the spiked vertices, when it is an unbranched leaf chain (a trunk
       that did reach the wolf's snout, and crumples its head when it swings);

    and the ``EdgeStretch`` of the one returned, None when folding is off (the metrics compute it then).
    """
    from transfer4d.metrics.transfer import STRETCH_WARN

    if not settings.merge_unembedded:
        return skinned, None
    before = _stretch(aligned, skinned)  # carried along: each result's stretch is computed once
    if before.p99_worst <= STRETCH_WARN:
        return skinned, before
    limbs = embedding.report.get("limbs_without_a_tip", [])
    if limbs:
        chain = sorted({j for limb in limbs for j in limb})
        kept = skinned
        skinned, before = _fold_if_better(source, aligned, embedding, skinned, chain, settings, seconds, before)
        embedding.report["limbs_without_a_part_folded"] = skinned is not kept
    folded: list[str] = []
    tried: set[int] = set()
    for _ in range(settings.fold_rounds):  # two legs laid in one chest crumple it together: fold each in turn
        chain = _worst_leaf_chain(source, skinned, before, frozenset(tried)) if before.p99_worst > STRETCH_WARN else []
        if not chain:
            break
        tried.add(chain[0])
        kept = skinned
        skinned, before = _fold_if_better(source, aligned, embedding, skinned, chain, settings, seconds, before)
        if skinned is not kept:
            folded += [source.joint_names[j] for j in chain]
    if folded:
        embedding.report["stretching_chain_folded"] = folded
    return skinned, before


def _lay_limbs_to_free_tips(source, aligned, embedding: Embedding, skinned: _Skinned, stretch, settings, seconds):
    """(embedding, skinned, stretch): the result with limbs that share a tip laid to free ones
    (``embed.claim_free_tips``) and then folded as the first result was, where that ends less stretched (or as
    stretched with more joints hosted); tried only when the first result is still above ``STRETCH_WARN``. A limb
    laid elsewhere costs no joint, so it needs no gain unless fewer joints are hosted at the end (then
    ``FOLD_GAIN``, as a fold); the ends are compared, since the folds that follow differ."""
    from scipy.spatial import cKDTree

    from transfer4d.metrics.transfer import STRETCH_WARN
    from transfer4d.transfer.embed import INSIDE_THRESHOLD, _target_tips, _test_trials, claim_free_tips

    if stretch is None or stretch.p99_worst <= STRETCH_WARN or not embedding.report.get("refined"):
        return embedding, skinned, stretch
    t0 = time.perf_counter()
    parents = np.asarray(source.joint_parents, dtype=np.int64)
    V, F = aligned.vertices, aligned.faces
    step = float(np.linalg.norm(V.max(0) - V.min(0))) / 80.0
    joints, moved = claim_free_tips(
        embedding.rest_joint_positions, parents, V, F, cKDTree(aligned.medial.points), step=step,
        threshold=INSIDE_THRESHOLD, tips=_target_tips(aligned, parents), shared=aligned.medial.shared,
    )  # fmt: skip
    seconds["embed"] = seconds.get("embed", 0.0) + time.perf_counter() - t0
    if not moved:
        return embedding, skinned, stretch
    inside, fraction = _test_trials([joints], parents, V, F, step)[0]
    report = {k: v for k, v in embedding.report.items() if k not in ("limbs_without_a_part_folded",
                                                                      "stretching_chain_folded")}  # fmt: skip
    laid = dataclasses.replace(
        embedding, rest_joint_positions=joints, embedded=inside & (fraction >= INSIDE_THRESHOLD),
        bone_inside_fraction=fraction, report={**report, "limbs_laid_to_free_tips": int(moved)},
    )  # fmt: skip
    other = _skin_and_retarget(source, aligned, laid, laid.embedded, settings, seconds)
    other, other_stretch = _fold_limbs_without_a_part(source, aligned, laid, other, settings, seconds)
    log.info(
        "limbs sharing a tip: %d laid to free tips, stretch p99 %.2f× → %.2f× (%d → %d joints hosted)", moved,
        stretch.p99_worst, other_stretch.p99_worst, int(skinned.hosted.sum()), int(other.hosted.sum()),
    )  # fmt: skip
    fewer = int(other.hosted.sum()) < int(skinned.hosted.sum())
    # fewer joints hosted at the end (the folds went otherwise): as for a fold, only for a clear gain
    if other_stretch.p99_worst < stretch.p99_worst / (FOLD_GAIN if fewer else 1.0) or (
        other_stretch.p99_worst == stretch.p99_worst and other.hosted.sum() > skinned.hosted.sum()
    ):
        return laid, other, other_stretch
    return embedding, skinned, stretch


FOLD_GAIN = 1.15  # folding limbs costs joints: it must cut the worst-frame stretch p99 by this factor
FOLD_CHAIN_MAX = 6  # the stretching chain folded is the end of a limb, not a body


# the stage's entry point under the package-level name (``from transfer4d.transfer import run_transfer``): the
# package cannot export ``transfer`` itself, which is also the name of this module
run_transfer = transfer
