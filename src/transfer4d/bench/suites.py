"""Benchmark suites: fixed lists of synthetic sequences with fixed seeds (same command → same table).

Every synthetic sequence is a source creature (family, preset) under a motion, rendered by ``t4d synth`` with a
seed derived from its name, and a cross-creature target: another preset of the same family under the same motion
(``t4d synth --target-of``). Suites:

- ``tiny``: one 3-frame quadruped at 160×144 px, for the test (``make test``) — checks the machinery only.
- ``quick``: 4 sequences, 30 frames, 320×288 px, Kinect noise, that together cover every family
  (quadruped, biped, hexapod) and every motion (walk, nod, jump, turn), plus a shortened bear-scale case
  (bear → cow, 30 frames at the full 640×576 px); the reference optimiser runs on the first 8 frames.
  Measured with ``--jobs 2`` on the shared 2-core machine: 435 s (load 3–8), 730 s (load ≈ 10).
- ``full``: every family × every motion × 2 presets (24 sequences, 60 frames, 640×576 px, Kinect noise; the two
  presets of a family are each other's cross target), plus the bear-scale timing case (bear → cow, 120 frames,
  640×576 px, the published comparison); the reference optimiser runs on the first 20 frames.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

from transfer4d.errors import InputError

# Two presets per family for the full suite; each is the other's cross-creature target.
FAMILY_PRESETS = {
    "quadruped": ("bear", "cow"),
    "biped": ("human", "child"),
    "hexapod": ("ant", "beetle"),
}
MOTIONS = ("walk", "nod", "jump", "turn")


@dataclass(frozen=True)
class SequenceSpec:
    """One benchmark sequence (picklable: it is sent to a worker process).

    ``kind`` is ``"synth"`` (a synthetic creature with full ground truth) or ``"anime"`` (a DeformingThings4D
    file rendered with ``t4d synth --from-anime``: tracking and skeleton metrics only). ``sgd_frames`` limits the
    reference-optimiser run to the first N frames (None: all); the comparison uses the same frames of both.
    ``track``/``skeleton``/``transfer`` are extra stage settings (pipeline config keys), as (key, value)
    pairs.
    """

    name: str
    family: str = "quadruped"
    preset: str | None = None
    motion: str = "walk"
    target_preset: str | None = None
    frames: int = 30
    width: int = 320
    height: int = 288
    vertices: int = 20000
    target_vertices: int = 8000
    noise: str = "kinect"
    seed: int | None = None
    sgd_frames: int | None = 8
    kind: str = "synth"
    anime_path: str | None = None
    bear_scale: bool = False
    track: tuple = field(default_factory=tuple)
    skeleton: tuple = field(default_factory=tuple)
    sgd_track: tuple = field(default_factory=tuple)

    @property
    def fixed_seed(self) -> int:
        """The sequence's seed: given, else a stable function of its name (crc32 mod 1000)."""
        return self.seed if self.seed is not None else zlib.crc32(self.name.encode()) % 1000


def _tiny() -> list[SequenceSpec]:
    return [
        SequenceSpec(
            "tiny-quadruped-bear-walk",
            family="quadruped",
            preset="bear",
            motion="walk",
            target_preset="cow",
            frames=3,
            width=160,
            height=144,
            vertices=3000,
            target_vertices=2000,
            sgd_frames=2,
            skeleton=(("iterations", 3),),
            sgd_track=(("iterations", 20), ("points", 1000)),
        )
    ]


def _quick() -> list[SequenceSpec]:
    picks = [
        ("quadruped", "dog", "walk", "horse"),
        ("biped", "human", "nod", "stocky"),
        ("hexapod", "ant", "jump", "beetle"),
        ("quadruped", "horse", "turn", "cow"),
    ]
    seqs = [
        SequenceSpec(
            f"quick-{f}-{p}-{m}", family=f, preset=p, motion=m, target_preset=t, frames=30, sgd_frames=8
        )
        for f, p, m, t in picks
    ]
    seqs.append(
        SequenceSpec(
            "quick-bearscale-bear-walk-30f",
            family="quadruped",
            preset="bear",
            motion="walk",
            target_preset="cow",
            frames=30,
            width=640,
            height=576,
            vertices=30000,
            target_vertices=21000,
            sgd_frames=4,
            bear_scale=True,
        )
    )
    return seqs


def _full() -> list[SequenceSpec]:
    seqs = []
    for motion in MOTIONS:  # motion-major: a run cut short (or --only) still spans every family
        for family, presets in FAMILY_PRESETS.items():
            for i, preset in enumerate(presets):
                seqs.append(
                    SequenceSpec(
                        f"full-{family}-{preset}-{motion}",
                        family=family,
                        preset=preset,
                        motion=motion,
                        target_preset=presets[1 - i],
                        frames=60,
                        width=640,
                        height=576,
                        vertices=30000,
                        target_vertices=20000,
                        sgd_frames=20,
                    )
                )
    seqs.append(
        SequenceSpec(
            "full-bearscale-bear-walk-120f",
            family="quadruped",
            preset="bear",
            motion="walk",
            target_preset="cow",
            frames=120,
            width=640,
            height=576,
            vertices=70000,
            target_vertices=21000,
            sgd_frames=20,
            bear_scale=True,
        )
    )
    return seqs


SUITES = {"tiny": _tiny, "quick": _quick, "full": _full}

SUITE_DESCRIPTIONS = {
    "tiny": "1 sequence (quadruped bear walk → cow), 3 frames, 160×144 px: a check that the machinery works",
    "quick": (
        "4 sequences at 30 frames, 320×288 px, Kinect noise — quadruped/dog walk → horse, biped/human nod → "
        "stocky, hexapod/ant jump → beetle, quadruped/horse turn → cow (every family, every motion) — plus a "
        "shortened bear-scale case (bear walk → cow, 30 frames, 640×576 px, 30k-vertex creature, 21k-vertex "
        "cow); reference optimiser on the first 8 frames (4 for the bear-scale case)"
    ),
    "full": (
        "every family × every motion × 2 presets (24 sequences: quadruped bear/cow, biped human/child, "
        "hexapod "
        "ant/beetle, each the other's cross target; 60 frames, 640×576 px, Kinect noise) plus the bear-scale "
        "timing case (bear walk → cow, 120 frames, 640×576 px, 70k-vertex bear, 21k-vertex cow); reference "
        "optimiser on the first 20 frames"
    ),
}


def suite(name: str) -> list[SequenceSpec]:
    """The sequences of suite ``name`` (``tiny``, ``quick`` or ``full``)."""
    if name not in SUITES:
        raise InputError(f"--suite: unknown suite {name!r}; known: {', '.join(SUITES)}")
    return SUITES[name]()


def anime_sequences(
    directory: Path, *, frames: int = 60, width: int = 320, height: int = 288
) -> list[SequenceSpec]:
    """One sequence per ``*.anime`` file in ``directory`` (sorted by name): tracked and skeletonised only."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: --anime-dir is not a folder")
    files = sorted(directory.glob("*.anime"))
    if not files:
        raise InputError(f"{directory}: no *.anime files")
    return [
        SequenceSpec(
            f"anime-{path.stem}",
            family="anime",
            motion=path.stem,
            frames=frames,
            width=width,
            height=height,
            kind="anime",
            anime_path=str(path.resolve()),
            sgd_frames=8,
        )
        for path in files
    ]
