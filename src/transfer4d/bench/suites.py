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

import os
import zlib
from dataclasses import dataclass, field, replace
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

    ``kind`` is ``"synth"`` (a synthetic creature with full ground truth), ``"anime"`` (a DeformingThings4D
    file rendered with ``t4d synth --from-anime`` at ``yaw`` degrees (None: synth's default), every ``step``-th
    frame, ``scale`` metres per file unit: tracking and skeleton metrics only) or ``"capture"`` (an existing
    capture folder ``capture_path``, no ground truth: tracking only). ``skeleton_stage`` = False tracks only;
    ``color`` renders a registered ``color/`` too (``t4d synth --color``), which the tracker's flow then uses.
    ``sgd_frames`` limits the
    reference-optimiser run to the first N frames (None: all); the comparison uses the same frames of both.
    ``track``/``skeleton``/``transfer`` are extra stage settings (pipeline config keys), as (key, value)
    pairs. ``transfer_targets`` (anime rows with the skeleton stage): mesh files the estimated skeleton is
    transferred onto (``t4d transfer``), each with whether the pair is a deliberate mismatch (a biped onto a
    quadruped), plus the self-transfer onto the capture's own ground-truth mesh.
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
    yaw: float | None = None
    step: int = 1
    scale: float = 1.0
    capture_path: str | None = None
    skeleton_stage: bool = True
    color: bool = False
    bear_scale: bool = False
    track: tuple = field(default_factory=tuple)
    skeleton: tuple = field(default_factory=tuple)
    sgd_track: tuple = field(default_factory=tuple)
    transfer_targets: tuple = field(default_factory=tuple)  # ((mesh path, mismatch), …): real targets to drive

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


# The real suite: every file of real_motion/anime at three viewpoints and two frame rates. File → (its frames,
# most frames kept, metres per file unit). The wolf is ~6 units tall: at scale 1 it would lie beyond the simulated
# sensor's range. The wolf and cheburashka files are key poses (the extreme cases).
REAL_ANIME = {
    "elephant-gallop": (48, 48, 1.0),
    "chickenCrossing": (400, 60, 1.0),
    "wolf": (6, 6, 0.25),
    "cheburashka": (11, 11, 1.0),
}
REAL_YAWS = (0.0, 45.0, 90.0)  # the elephant: front, three-quarter, side
REAL_STEPS = (1, 2)  # the file's frame rate, and every second frame dropped (twice the motion per frame)


def shared_data_dir() -> Path | None:
    """The shared data folder: ``$T4D_SHARED_DATA``, else ``../shared/data`` beside the checkout or the working
    folder; None where none exists (a plain clone)."""
    env = os.environ.get("T4D_SHARED_DATA")
    if env:
        return Path(env) if Path(env).is_dir() else None
    here = Path(__file__).resolve()
    roots = [p for p in here.parents if (p / "pyproject.toml").is_file()] + [Path.cwd()]
    for root in roots:
        candidate = root.parent / "shared" / "data"
        if candidate.is_dir():
            return candidate
    return None


class SuiteUnavailable(InputError):
    """A suite whose data is not on this machine (the caller skips it with this message)."""


def _shared_folder(relative: str, suite_name: str, data: Path | None = None) -> Path:
    """``<shared data>/relative``, or SuiteUnavailable naming the suite that needs it."""
    data = data if data is not None else shared_data_dir()
    folder = data / relative if data is not None else None
    if folder is None or not folder.is_dir():
        raise SuiteUnavailable(
            f"the {suite_name} suite needs ../shared/data/{relative} (beside the checkout) or $T4D_SHARED_DATA; "
            "not found"
        )
    return folder


def _real(*, data: Path | None = None, tiny: bool = False) -> list[SequenceSpec]:
    anime_dir = _shared_folder("real_motion/anime", "real", data)
    data = anime_dir.parent.parent
    seqs = []
    for stem, (file_frames, most, scale) in REAL_ANIME.items():
        path = anime_dir / f"{stem}.anime"
        if not path.is_file():
            continue
        for step in REAL_STEPS:
            for yaw in REAL_YAWS:
                seqs.append(
                    SequenceSpec(
                        f"real-{stem}-y{yaw:.0f}-s{step}",
                        family="anime",
                        motion=stem,
                        frames=min(most, -(-file_frames // step)),
                        width=640,
                        height=576,
                        kind="anime",
                        anime_path=str(path.resolve()),
                        yaw=yaw,
                        step=step,
                        scale=scale,
                        sgd_frames=8,
                        skeleton_stage=False,
                    )
                )
    moose = data / "moose_pair"
    if moose.is_dir():
        # the authors' demo registers frame 0015 onto 0009: track from 0015 (the second of the two frames)
        seqs.append(
            SequenceSpec(
                "real-moose-0015-to-0009",
                family="capture",
                motion="moose",
                frames=2,
                kind="capture",
                capture_path=str(moose.resolve()),
                track=(("source_frame", "1"),),
                sgd_frames=None,
                skeleton_stage=False,
            )
        )
    if tiny:
        return [s for s in seqs if "y45-s1" in s.name or s.kind == "capture"]
    return seqs


# The estimated pipeline on real shapes (issue 13): source file → the real artists' meshes it drives, each with
# whether the pair is the deliberate mismatch. Colour captures at the file's rate, three viewpoints.
REAL_TRANSFERS = {
    "elephant-gallop": (("wolf", False), ("cat", False), ("elephant", False)),
    "chickenCrossing": (("cheburashka", False), ("wolf", True)),
}


def _real_transfer(*, tiny: bool = False) -> list[SequenceSpec]:
    """The gallop and the chicken (colour, the file's rate, every viewpoint) through track → skeleton → transfer
    onto ``real_motion/targets``; ``tiny``: the gallop from 45°, 4 frames, 160×144 px, onto the cat alone."""
    targets = _shared_folder("real_motion/targets", "real-transfer")
    out = []
    for spec in _real_color():
        stem = spec.motion
        if stem not in REAL_TRANSFERS or spec.step != 1 or (tiny and (stem != "elephant-gallop" or spec.yaw != 45)):
            continue
        pairs = tuple((str((targets / f"{name}.obj").resolve()), mismatch) for name, mismatch in REAL_TRANSFERS[stem])
        pairs = tuple(p for p in pairs if Path(p[0]).is_file())
        if tiny:
            pairs = tuple(p for p in pairs if Path(p[0]).stem == "cat")
        small = {"frames": 4, "width": 160, "height": 144, "sgd_frames": 2, "sgd_track": (("iterations", 20),)}
        out.append(replace(spec, name=spec.name.replace("real-", "xfer-", 1), skeleton_stage=True,
                           transfer_targets=pairs, **(small if tiny else {})))  # fmt: skip
    return out


def _real_color() -> list[SequenceSpec]:
    """The real suite's rendered sequences with a registered colour stream (the flow runs on colour)."""
    return [replace(s, name=f"{s.name}-rgb", color=True) for s in _real() if s.kind == "anime"]


def _real_tiny() -> list[SequenceSpec]:
    """Per file: the three-quarter view at the file's rate, 4 frames at 160×144 px (a check of the machinery)."""
    return [
        replace(s, frames=min(s.frames, 4), width=160, height=144, sgd_frames=2, sgd_track=(("iterations", 20),))
        if s.kind == "anime"
        else s
        for s in _real(tiny=True)
    ]


SUITES = {
    "tiny": _tiny,
    "quick": _quick,
    "full": _full,
    "real": _real,
    "real-color": _real_color,
    "real-tiny": _real_tiny,
    "real-transfer": _real_transfer,
    "real-transfer-tiny": lambda: _real_transfer(tiny=True),
}

SUITE_DESCRIPTIONS = {
    "tiny": "1 sequence (quadruped bear walk → cow), 3 frames, 160×144 px: a check that the machinery works",
    "quick": (
        "4 sequences at 30 frames, 320×288 px, Kinect noise — quadruped/dog walk → horse, biped/human nod → "
        "stocky, hexapod/ant jump → beetle, quadruped/horse turn → cow (every family, every motion) — plus a "
        "shortened bear-scale case (bear walk → cow, 30 frames, 640×576 px, 30k-vertex creature, 21k-vertex "
        "cow); reference optimiser on the first 8 frames (4 for the bear-scale case)"
    ),
    "real": (
        "real motion no one here made: every ../shared/data/real_motion/anime file (elephant gallop 48 frames, "
        "chicken walk 60 frames, the wolf and cheburashka key poses) rendered by t4d synth --from-anime at "
        "640×576 px with Kinect noise from yaw 0°, 45° and 90° (the elephant: front, three-quarter, side), at "
        "the file's frame rate and with every second frame dropped; plus the moose pair (0015 → 0009); "
        "tracking only; reference optimiser on the first 8 frames"
    ),
    "real-color": (
        "the real suite's 24 rendered sequences (not the moose) with a registered colour stream: a procedural "
        "albedo fixed to the surface (t4d synth --color), on which the tracker's image flow runs"
    ),
    "real-tiny": (
        "the real suite's files at yaw 45°, the file's frame rate, 4 frames, 160×144 px, plus the moose pair: "
        "a check of the machinery"
    ),
    "real-transfer": (
        "the estimated pipeline on real shapes: the elephant gallop and the chicken walk (colour, the file's "
        "frame rate, yaw 0°, 45°, 90°) tracked, skeletonised and transferred onto ../shared/data/real_motion/"
        "targets (gallop → wolf, cat, elephant; chicken → cheburashka, and → wolf as the deliberate mismatch), "
        "plus the self-transfer onto the capture's own ground-truth mesh"
    ),
    "real-transfer-tiny": "the real-transfer suite's gallop from 45°, 4 frames, 160×144 px, onto the cat: a check",
    "full": (
        "every family × every motion × 2 presets (24 sequences: quadruped bear/cow, biped human/child, "
        "hexapod "
        "ant/beetle, each the other's cross target; 60 frames, 640×576 px, Kinect noise) plus the bear-scale "
        "timing case (bear walk → cow, 120 frames, 640×576 px, 70k-vertex bear, 21k-vertex cow); reference "
        "optimiser on the first 20 frames"
    ),
}


def suite(name: str) -> list[SequenceSpec]:
    """The sequences of suite ``name`` (``tiny``, ``quick``, ``full``, ``real``, ``real-color``, ``real-tiny``,
    ``real-transfer`` or ``real-transfer-tiny``).

    Raises SuiteUnavailable for a real suite where the shared data is absent."""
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
