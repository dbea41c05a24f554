"""Azure Kinect recordings (``k4arecorder``'s ``.mkv``) read without the Azure Kinect SDK.

Layout (Azure-Kinect-Sensor-SDK ``src/record``): Matroska, time scale 1 µs; video tracks named ``DEPTH``, ``COLOR``
(and ``IR``, ``IMU``, unused here), each ``V_MS/VFW/FOURCC`` with a BITMAPINFOHEADER whose FOURCC says the format:
``b16g`` (16-bit depth in millimetres, big-endian), ``MJPG``, ``NV12``, ``YUY2`` or ``BGRA``. The factory calibration
is the attachment ``calibration.json``: per camera normalised intrinsics (cx, cy, fx, fy, k1…k6, codx, cody, p2, p1,
metric radius) of the whole sensor, and a world→camera Rt (row-major rotation, metres). The intrinsics of a
recording's mode follow from the sensor's binning and crop (``_MODES``, as the SDK's mode-specific calibration).

PyAV (FFmpeg) demuxes the file; each packet's payload is decoded here (depth: a byte swap; MJPEG: OpenCV), so only
the colour frames that are used are ever decoded.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from transfer4d.errors import InputError
from transfer4d.io.recording import Calibration, Frame, RecorderFile
from transfer4d.io.registration import Lens, check_rotation, rigid

#: Output size (width, height) → (binned calibration resolution (w, h), crop offset (x, y)).
_MODES = {
    (320, 288): ((512, 512), (96, 90)),  # NFOV 2×2 binned
    (640, 576): ((1024, 1024), (192, 180)),  # NFOV unbinned
    (512, 512): ((512, 512), (0, 0)),  # WFOV 2×2 binned
    (1024, 1024): ((1024, 1024), (0, 0)),  # WFOV unbinned, passive IR
    (1280, 720): ((1280, 960), (0, 120)),
    (1920, 1080): ((1920, 1440), (0, 180)),
    (2560, 1440): ((2560, 1920), (0, 240)),
    (2048, 1536): ((2048, 1536), (0, 0)),
    (3840, 2160): ((3840, 2880), (0, 360)),
    (4096, 3072): ((4096, 3072), (0, 0)),
}
_COLOR_FORMATS = ("MJPG", "NV12", "YUY2", "BGRA")
_EBML_HEADER, _SEGMENT = 0x1A45DFA3, 0x18538067

log = logging.getLogger(__name__)


def _read_vint(data: bytes, at: int, *, keep_marker: bool) -> tuple[int, int]:
    """An EBML variable-length integer at ``at``: (value, next offset); an ID keeps its length marker."""
    first = data[at]
    length = 9 - first.bit_length() if first else 9
    if length > 8 or at + length > len(data):
        raise ValueError("bad EBML number")
    value = int.from_bytes(data[at : at + length], "big")
    return (value if keep_marker else value & ((1 << (7 * length)) - 1)), at + length


def _missing_bytes(path: Path) -> int:
    """How far the file falls short of the end its Segment element declares (0: complete, or size unknown)."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    try:
        element, at = _read_vint(head, 0, keep_marker=True)
        size, at = _read_vint(head, at, keep_marker=False)
        if element != _EBML_HEADER:
            return 0
        element, at = _read_vint(head, at + size, keep_marker=True)
        size_start = at
        size, at = _read_vint(head, at, keep_marker=False)
    except (ValueError, IndexError):
        return 0
    if element != _SEGMENT or size == (1 << (7 * (at - size_start))) - 1:  # all ones: size unknown (live write)
        return 0
    return max(0, at + size - path.stat().st_size)


def _fourcc(stream) -> str:
    """The FOURCC of a video track's BITMAPINFOHEADER ('' when the header is unreadable)."""
    return getattr(stream, "codec_tag", "") or ""


def _track(container, name: str):
    for stream in container.streams.video:
        if (stream.metadata.get("title") or "").upper() == name:
            return stream
    return None


class AzureKinectMkv(RecorderFile):
    format_name = "Azure Kinect MKV"

    def __init__(self, path: Path):
        import av

        self.path = path
        try:
            self.container = av.open(str(path))
        except (av.error.FFmpegError, OSError) as exc:
            raise InputError(f"{path}: not a readable Matroska file ({exc.__class__.__name__}: {exc})") from None
        self.depth_stream = _track(self.container, "DEPTH") or _track(self.container, "DEPTH_IR")
        if self.depth_stream is None:
            names = [s.metadata.get("title", "?") for s in self.container.streams.video]
            raise InputError(f"{path}: no DEPTH track (tracks: {', '.join(names) or 'none'}); not a k4arecorder file?")
        self.depth_encoding = _fourcc(self.depth_stream)
        if self.depth_encoding != "b16g":
            raise InputError(f"{path}: the DEPTH track is {self.depth_encoding!r}, expected 16-bit 'b16g'")
        self.color_stream = _track(self.container, "COLOR")
        self.color_encoding = _fourcc(self.color_stream) if self.color_stream is not None else ""
        if self.color_stream is not None and self.color_encoding not in _COLOR_FORMATS:
            raise InputError(
                f"{path}: COLOR track format {self.color_encoding!r} is not one of {', '.join(_COLOR_FORMATS)}"
            )
        self.calibration = self._calibration()
        self.missing_bytes = _missing_bytes(path)
        if self.missing_bytes:
            log.warning(
                "%s: the file ends %d bytes before its header says (a recording cut short?); "
                "its complete frames are used",
                path,
                self.missing_bytes,
            )

    def _size(self, stream) -> tuple[int, int]:
        context = getattr(stream, "codec_context", None)
        height, width = getattr(context, "height", 0), getattr(context, "width", 0)
        if not (height > 0 and width > 0):
            raise InputError(f"{self.path}: the {stream.metadata.get('title', '?')} track states no image size")
        return height, width

    def _calibration(self) -> Calibration:
        found = [a for a in self.container.streams.attachments if a.metadata.get("filename") == "calibration.json"]
        if not found:
            raise InputError(
                f"{self.path}: no calibration.json attachment (the factory calibration k4arecorder stores)"
            )
        where = f"{self.path} calibration.json"
        try:
            cameras = json.loads(found[0].data.rstrip(b"\0").decode("utf-8"))["CalibrationInformation"]["Cameras"]
            by_location = {camera["Location"]: camera for camera in cameras}
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise InputError(f"{where}: not an Azure Kinect calibration ({exc.__class__.__name__}: {exc})") from None
        if "CALIBRATION_CameraLocationD0" not in by_location:
            raise InputError(f"{where}: no depth camera (Location CALIBRATION_CameraLocationD0)")
        depth_camera = by_location["CALIBRATION_CameraLocationD0"]
        depth_lens = _lens(depth_camera, self._size(self.depth_stream), where)
        color_lens = depth_to_color = None
        if self.color_stream is not None:
            if "CALIBRATION_CameraLocationPV0" not in by_location:
                raise InputError(f"{where}: a COLOR track but no colour camera (CALIBRATION_CameraLocationPV0)")
            color_camera = by_location["CALIBRATION_CameraLocationPV0"]
            color_lens = _lens(color_camera, self._size(self.color_stream), where)
            world_to_depth = _world_to_camera(depth_camera, where)
            world_to_color = _world_to_camera(color_camera, where)
            depth_to_color = world_to_color @ np.linalg.inv(world_to_depth)
        serial = self.container.metadata.get("K4A_DEVICE_SERIAL_NUMBER", "")
        device = f"Azure Kinect {serial}".strip()
        return Calibration(depth_lens, 0.001, color_lens, depth_to_color, device)

    def frames(self) -> Iterator[tuple[str, Frame]]:
        streams = [s for s in (self.depth_stream, self.color_stream) if s is not None]
        depth_hw = self._size(self.depth_stream)
        for packet in self.container.demux(streams):  # (FFmpeg's errors on damaged data: see damaged_file_errors)
            if packet.size == 0 or packet.pts is None:
                continue  # the demuxer's flush packet, or a capture without this image
            time_s = float(packet.pts * packet.time_base)
            payload = bytes(packet)
            if packet.stream is self.depth_stream:
                yield "depth", Frame(time_s, lambda p=payload, t=time_s: self._depth(p, depth_hw, t))
            else:
                yield "color", Frame(time_s, lambda p=payload, t=time_s: self._color(p, t))

    def close(self) -> None:
        self.container.close()

    def depth_frames_hint(self) -> int | None:
        rate = self.depth_stream.base_rate  # from the track's DefaultDuration
        if not self.container.duration or not rate:
            return None
        return int(round(self.container.duration * 1e-6 * float(rate)))  # the Segment's Duration, µs

    def _depth(self, payload: bytes, hw: tuple[int, int], time_s: float) -> np.ndarray:
        if len(payload) != hw[0] * hw[1] * 2:
            raise InputError(
                f"{self.path}: the depth frame at {time_s:.3f} s has {len(payload)} bytes, "
                f"not {hw[1]}×{hw[0]}×2 (a truncated file?)"
            )
        return np.frombuffer(payload, dtype=">u2").reshape(hw).astype(np.uint16)

    def _color(self, payload: bytes, time_s: float) -> np.ndarray:
        H, W = self._size(self.color_stream)
        encoding = self.color_encoding
        expected = {"NV12": H * W * 3 // 2, "YUY2": H * W * 2, "BGRA": H * W * 4}.get(encoding)
        if expected is not None and len(payload) != expected:
            raise InputError(
                f"{self.path}: the {encoding} colour frame at {time_s:.3f} s has {len(payload)} bytes, not {expected}"
            )
        raw = np.frombuffer(payload, dtype=np.uint8)
        if encoding == "MJPG":
            bgr = cv2.imdecode(raw, cv2.IMREAD_COLOR)
            if bgr is None or bgr.shape[:2] != (H, W):
                raise InputError(f"{self.path}: the MJPEG colour frame at {time_s:.3f} s cannot be decoded")
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if encoding == "NV12":
            return cv2.cvtColor(raw.reshape(H * 3 // 2, W), cv2.COLOR_YUV2RGB_NV12)
        if encoding == "YUY2":
            return cv2.cvtColor(raw.reshape(H, W, 2), cv2.COLOR_YUV2RGB_YUY2)
        return np.ascontiguousarray(raw.reshape(H, W, 4)[..., 2::-1])


def _lens(camera: dict, image_hw: tuple[int, int], where: str) -> Lens:
    """Pixel intrinsics of one camera in the recording's mode, from its normalised whole-sensor calibration."""
    H, W = image_hw
    try:
        params = np.asarray(camera["Intrinsics"]["ModelParameters"], dtype=np.float64)
        sensor = (int(camera["SensorWidth"]), int(camera["SensorHeight"]))
        model = str(camera["Intrinsics"]["ModelType"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: camera {camera.get('Location', '?')} lacks {exc}") from None
    if params.size < 14 or not np.all(np.isfinite(params[:14])):
        raise InputError(f"{where}: camera {camera.get('Location')} needs 14 finite ModelParameters")
    if "BrownConrady" not in model:
        raise InputError(f"{where}: lens model {model} is not supported (Azure Kinect uses Brown–Conrady)")
    if (W, H) not in _MODES:
        raise InputError(f"{where}: no Azure Kinect mode has {W}×{H} images")
    cx, cy, fx, fy = params[:4]
    if sensor == (4096, 2304):  # an early 16:9 colour calibration: the SDK first maps it onto the 4:3 sensor
        cy, fy = (cy * 2304 + 384) / 3072, fy * 2304 / 3072
    (bin_w, bin_h), (crop_x, crop_y) = _MODES[(W, H)]
    K = np.array(
        [[fx * bin_w, 0.0, cx * bin_w - crop_x - 0.5], [0.0, fy * bin_h, cy * bin_h - crop_y - 0.5], [0.0, 0.0, 1.0]]
    )
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"{where}: camera {camera.get('Location')} has non-positive focal lengths")
    k1, k2, k3, k4, k5, k6 = params[4:10]
    p2, p1 = params[12], params[13]
    return Lens(K, (H, W), "brown_conrady", np.array([k1, k2, p1, p2, k3, k4, k5, k6]))


def _world_to_camera(camera: dict, where: str) -> np.ndarray:
    try:
        rotation = np.asarray(camera["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
        translation = np.asarray(camera["Rt"]["Translation"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: camera {camera.get('Location', '?')} has no valid Rt ({exc})") from None
    if not np.all(np.isfinite(translation)):
        raise InputError(f"{where}: camera {camera.get('Location')} translation is not finite")
    return rigid(check_rotation(rotation, f"{where} {camera.get('Location')}"), translation)
