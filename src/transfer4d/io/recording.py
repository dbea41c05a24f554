"""A camera's own recording file read directly: RealSense ``.bag`` (``io/bag.py``) and Azure Kinect ``.mkv``
(``io/mkv.py``).

A format reader opens the file, reads its calibration and streams, and yields its depth and colour frames in time
order (``RecorderFile``). This module is what the formats share: which frames to keep (leading frames without
depth are dropped, then ``--start/--end/--step``), the nearest colour frame of every depth frame, colour
registered to depth, the per-stream report (rates, gaps), and the ``Capture`` the pipeline reads.
"""

from __future__ import annotations

import collections
import contextlib
import logging
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from transfer4d.errors import InputError
from transfer4d.io.registration import ColorRegistration, Lens
from transfer4d.records import Capture

log = logging.getLogger(__name__)

RECORDING_SUFFIXES = (".bag", ".mkv")
#: An interval this many times the median frame interval or longer means frames were dropped.
GAP_FACTOR = 1.5
#: A depth frame takes the nearest colour frame only within this time (s): two frames at 30 fps, one at 15 fps.
MAX_COLOR_OFFSET_S = 0.07
#: Threads decoding and registering frames.
WORKERS = 2


def is_recording(path: str | Path) -> bool:
    return Path(path).suffix.lower() in RECORDING_SUFFIXES


@dataclass(frozen=True)
class Calibration:
    """What a recording says about its cameras.

    depth_lens     : the depth camera
    depth_scale    : metres per depth unit (0.001 for Azure Kinect and RealSense D4xx)
    color_lens     : the colour camera, or None without a colour stream
    depth_to_color : (4, 4) float64, metres, X_color = R·X_depth + t; None without a colour stream
    device         : the camera's name as the file states it
    """

    depth_lens: Lens
    depth_scale: float
    color_lens: Lens | None = None
    depth_to_color: np.ndarray | None = None
    device: str = ""


@dataclass
class Frame:
    """One frame of a stream as the file holds it: ``decode()`` gives (H, W) uint16 depth units or (H, W, 3)
    uint8 RGB; decoding is deferred so that unused colour frames are never decoded."""

    time_s: float
    decode: Callable[[], np.ndarray]


class RecorderFile:
    """A format reader: ``calibration``, ``format_name`` and ``frames()``, an iterator of ("depth"|"color",
    Frame) in file order (the two streams interleaved, each in time order)."""

    path: Path
    format_name: str
    calibration: Calibration
    depth_encoding: str = ""
    color_encoding: str = ""

    def frames(self) -> Iterator[tuple[str, Frame]]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def depth_frames_hint(self) -> int | None:
        """How many depth frames the file says it holds (for progress bars), or None if it does not say."""
        return None


@dataclass(frozen=True)
class Selection:
    """Depth frames to keep, counted from the first frame with depth: ``start`` ≤ index < ``end``, every
    ``step``-th (``end`` None = to the last)."""

    start: int = 0
    end: int | None = None
    step: int = 1

    def __post_init__(self):
        if self.start < 0 or self.step < 1 or (self.end is not None and self.end <= self.start):
            raise InputError(
                f"frame range --start {self.start} --end {self.end} --step {self.step}: need 0 ≤ start < end, step ≥ 1"
            )

    def wants(self, index: int) -> bool:
        return index >= self.start and (self.end is None or index < self.end) and (index - self.start) % self.step == 0

    def done(self, index: int) -> bool:
        return self.end is not None and index >= self.end


@dataclass
class StreamStats:
    """Timestamps seen of one stream, for the report."""

    name: str
    encoding: str
    size: tuple[int, int]
    times_s: list[float] = field(default_factory=list)

    def report(self) -> dict:
        times = np.asarray(self.times_s, dtype=np.float64)
        report = {
            "stream": self.name,
            "encoding": self.encoding,
            "width": self.size[1],
            "height": self.size[0],
            "frames": int(times.size),
        }
        if times.size >= 2:
            intervals = np.diff(times)
            period = float(np.median(intervals))
            gaps = intervals > GAP_FACTOR * period if period > 0 else np.zeros(intervals.size, bool)
            report.update(
                rate_hz=1.0 / period if period > 0 else 0.0,
                duration_s=float(times[-1] - times[0]),
                gaps=int(gaps.sum()),
                dropped_frames=int(np.sum(np.rint(intervals[gaps] / period) - 1)) if gaps.any() else 0,
                longest_gap_s=float(intervals.max()),
            )
        return report


@dataclass
class RecordingReport:
    """What ``t4d info`` and ``capture.json`` say about a recording."""

    path: str
    format_name: str
    device: str
    streams: list[dict]
    depth_lens: str
    color_lens: str
    depth_scale: float
    skipped_without_depth: int
    frames_kept: int
    frame_times_s: list[float]
    color_offset_s: dict

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    def lines(self) -> list[str]:
        lines = [f"recording   {self.format_name}{f' ({self.device})' if self.device else ''}"]
        for s in self.streams:
            rate = f", {s['rate_hz']:.2f} fps, {s['duration_s']:.2f} s" if "rate_hz" in s else ""
            gaps = (
                f"; {s['gaps']} gap(s), ~{s['dropped_frames']} dropped frame(s), longest {s['longest_gap_s']:.3f} s"
                if s.get("gaps")
                else ""
            )
            lines.append(
                f"  {s['stream']:<9} {s['encoding']} {s['width']}×{s['height']}, {s['frames']} frames{rate}{gaps}"
            )
        lines.append(f"  depth cam {self.depth_lens}; {self.depth_scale:g} m per unit")
        if self.color_lens:
            lines.append(f"  colour cam {self.color_lens}")
        if self.color_offset_s:
            lines.append(
                f"  colour    registered to depth; nearest colour frame within "
                f"{1000 * self.color_offset_s['max']:.1f} ms (mean {1000 * self.color_offset_s['mean']:.1f} ms)"
            )
        if self.skipped_without_depth:
            lines.append(f"  skipped   {self.skipped_without_depth} leading frame(s) without any depth reading")
        return lines


class _NearestColor:
    """Pairs each depth frame with the colour frame nearest in time, in one pass over interleaved streams: a
    depth frame waits for the first colour frame after it, then takes the nearer of that and the one before. A frame
    waits no longer than the file shows nothing nearer can come (so a colour stream that stops early holds no
    frames back)."""

    def __init__(self):
        self.previous: Frame | None = None
        self.waiting: list[tuple[int, Frame]] = []

    def depth(self, index: int, frame: Frame) -> list[tuple[int, Frame, Frame | None]]:
        # the file is in time order: a colour frame still to come is later than this depth frame
        stale = [(i, d, self.previous) for i, d in self.waiting if frame.time_s - d.time_s > MAX_COLOR_OFFSET_S]
        self.waiting = self.waiting[len(stale) :] + [(index, frame)]
        return stale

    def color(self, frame: Frame) -> list[tuple[int, Frame, Frame | None]]:
        ready = [(i, d, self._nearer(d, frame)) for i, d in self.waiting if d.time_s <= frame.time_s]
        self.waiting = [(i, d) for i, d in self.waiting if d.time_s > frame.time_s]
        self.previous = frame
        return ready

    def finish(self) -> list[tuple[int, Frame, Frame | None]]:
        ready = [(i, d, self.previous) for i, d in self.waiting]
        self.waiting = []
        return ready

    def _nearer(self, depth: Frame, after: Frame) -> Frame:
        before = self.previous
        if before is None or abs(after.time_s - depth.time_s) < abs(depth.time_s - before.time_s):
            return after
        return before


@dataclass
class RecordedFrame:
    """A kept depth frame: ``index`` counts depth frames from the first with depth (the frame's name)."""

    index: int
    time_s: float
    depth: np.ndarray  # (H, W) uint16 depth units
    color: np.ndarray | None  # (H, W, 3) uint8 registered to depth, or None
    color_offset_s: float | None


class RecordingReader:
    """Streams the kept frames of a recording (``frames()``); afterwards ``report()`` describes the whole file."""

    def __init__(
        self,
        path: str | Path,
        selection: Selection | None = None,
        *,
        depth_scale: float | None = None,
        color: bool = True,
    ):
        self.path = Path(path)
        self.file = open_recorder_file(self.path)
        self.selection = selection or Selection()
        calibration = self.file.calibration
        self.depth_scale_override = None if depth_scale is None else float(depth_scale)
        self.color = color and calibration.color_lens is not None
        self.registration = (
            ColorRegistration(calibration.depth_lens, calibration.color_lens, calibration.depth_to_color)
            if self.color
            else None
        )
        depth_size = calibration.depth_lens.image_size
        self.stats = {"depth": StreamStats("depth", self.file.depth_encoding, depth_size)}
        if calibration.color_lens is not None:
            self.stats["color"] = StreamStats("color", self.file.color_encoding, calibration.color_lens.image_size)
        self.skipped = 0
        self.kept_times: list[float] = []
        self.offsets: list[float] = []

    def expected_frames(self) -> int | None:
        """About how many frames ``frames()`` will yield (progress bars), or None when the file does not say."""
        hint = self.file.depth_frames_hint()
        if not hint:
            return None
        stop = hint if self.selection.end is None else min(hint, self.selection.end)
        return max(1, len(range(self.selection.start, stop, self.selection.step)))

    @property
    def depth_scale(self) -> float:
        """Metres per depth unit: the user's, else the file's (a bag may state it only with its first image)."""
        return self.depth_scale_override or self.file.calibration.depth_scale

    def frames(self) -> Iterator[RecordedFrame]:
        """The kept depth frames, each with its registered colour, in time order. Frames are decoded and registered
        on a few threads (OpenCV and numpy release the GIL), a bounded number ahead of the consumer."""
        try:
            with damaged_file_errors(self.path), ThreadPoolExecutor(max_workers=WORKERS) as pool:
                pending: collections.deque = collections.deque()
                for pair in self._pairs():
                    pending.append(pool.submit(self._finish, *pair))
                    if len(pending) > 2 * WORKERS:
                        yield self._kept(pending.popleft().result())
                while pending:
                    yield self._kept(pending.popleft().result())
        finally:
            self.file.close()

    def _pairs(self) -> Iterator[tuple[int, Frame, Frame | None]]:
        """(index, depth frame, nearest colour frame or None) of every kept frame, in order."""
        pairing = _NearestColor()
        index = -1
        for stream, frame in self.file.frames():
            self.stats[stream].times_s.append(frame.time_s)
            if stream == "color":
                if self.color:
                    yield from pairing.color(frame)
                continue
            if index < 0:  # frames without any depth reading before the first real one are the sensor starting
                depth = frame.decode()
                if not depth.any():
                    self.skipped += 1
                    continue
                frame = Frame(frame.time_s, lambda depth=depth: depth)
            index += 1
            if self.selection.wants(index):
                yield from pairing.depth(index, frame) if self.color else [(index, frame, None)]
        if self.color:
            yield from pairing.finish()
        if index < 0:
            raise InputError(f"{self.path}: no depth frame with any reading in the recording")

    def _finish(self, index: int, depth_frame: Frame, color_frame: Frame | None) -> RecordedFrame:
        """Decode a kept frame and register its colour (on a worker thread)."""
        depth = self._depth(depth_frame)
        color = offset = None
        if color_frame is not None and abs(color_frame.time_s - depth_frame.time_s) <= MAX_COLOR_OFFSET_S:
            color = self.registration(depth.astype(np.float32) * np.float32(self.depth_scale), color_frame.decode())
            offset = abs(color_frame.time_s - depth_frame.time_s)
        return RecordedFrame(index, depth_frame.time_s, depth, color, offset)

    def _kept(self, frame: RecordedFrame) -> RecordedFrame:
        self.kept_times.append(frame.time_s)
        if frame.color_offset_s is not None:
            self.offsets.append(frame.color_offset_s)
        return frame

    def _depth(self, frame: Frame) -> np.ndarray:
        depth = frame.decode()
        H, W = self.file.calibration.depth_lens.image_size
        if depth.shape != (H, W) or depth.dtype != np.uint16:
            raise InputError(f"{self.path}: a depth frame at {frame.time_s:.3f} s is not {W}×{H} 16-bit")
        return depth

    def report(self) -> RecordingReport:
        calibration = self.file.calibration
        offsets = np.asarray(self.offsets)
        return RecordingReport(
            path=str(self.path),
            format_name=self.file.format_name,
            device=calibration.device,
            streams=[s.report() for s in self.stats.values()],
            depth_lens=calibration.depth_lens.describe(),
            color_lens=calibration.color_lens.describe() if calibration.color_lens is not None else "",
            depth_scale=self.depth_scale,
            skipped_without_depth=self.skipped,
            frames_kept=len(self.kept_times),
            frame_times_s=[float(t) for t in self.kept_times],
            color_offset_s={"mean": float(offsets.mean()), "max": float(offsets.max())} if offsets.size else {},
        )

    @property
    def fps(self) -> float:
        """Frames per second of the kept frames (the depth stream's median rate over the step)."""
        rate = self.stats["depth"].report().get("rate_hz", 30.0)
        return rate / self.selection.step if rate > 0 else 30.0


@contextlib.contextmanager
def damaged_file_errors(path: Path):
    """A damaged file makes the parsing libraries (rosbags, FFmpeg) fail in many ways (decoding, index, struct and
    attribute errors): each becomes one ``InputError`` naming the file. The readers raise ``InputError``s of their
    own for what they check."""
    try:
        yield
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: damaged recording ({exc.__class__.__name__}: {exc})".replace("\n", " ")) from None


def open_recorder_file(path: Path) -> RecorderFile:
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    with damaged_file_errors(path):
        if path.suffix.lower() == ".bag":
            from transfer4d.io.bag import RealSenseBag

            return RealSenseBag(path)
        from transfer4d.io.mkv import AzureKinectMkv

        return AzureKinectMkv(path)


def frame_name(index: int) -> str:
    return f"frame_{index:06d}"


def read_recording(
    path: str | Path,
    *,
    selection: Selection | None = None,
    depth_scale: float | None = None,
    color: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Capture, RecordingReport]:
    """The kept frames of a recording as a ``Capture`` (depth in metres, colour registered to depth unless
    ``color`` is False, fps from the depth stream) and the recording's report."""
    reader = RecordingReader(path, selection, depth_scale=depth_scale, color=color)
    expected = reader.expected_frames()
    depth, color_frames, names = [], [], []
    for frame in reader.frames():
        depth.append(frame.depth)
        names.append(frame_name(frame.index))
        if frame.color is not None:
            color_frames.append(frame.color)
        if progress is not None:
            progress(len(depth), max(expected, len(depth)) if expected else None)
    if not depth:
        raise InputError(f"{path}: the frame range keeps no frame of the recording")
    calibration = reader.file.calibration
    if color and 0 < len(color_frames) < len(depth):
        log.warning(
            "%s: %d of %d frames have no colour frame within %.0f ms; colour is not used",
            path,
            len(depth) - len(color_frames),
            len(depth),
            1000 * MAX_COLOR_OFFSET_S,
        )
    capture = Capture(
        depth_m=np.stack(depth).astype(np.float32) * np.float32(reader.depth_scale),
        K=calibration.depth_lens.K,
        frame_names=tuple(names),
        source=str(path),
        color=np.stack(color_frames) if len(color_frames) == len(depth) else None,
        fps=reader.fps,
    )
    report = reader.report()
    if calibration.depth_lens.model != "none":
        log.info("%s: depth lens distortion is used to register colour; tracking uses the pinhole K", path)
    return capture, report
