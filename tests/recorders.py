"""Test helpers: recordings in the cameras' own formats, written from an analytic scene whose truth is known.

The scene (metres, depth-camera frame): a slanted wall and a ball moving in front of it, textured by a smooth colour
function of the 3D point. A rig is a depth and a colour camera a few cm apart, each with Brown–Conrady distortion.
Depth frames are the scene's z in millimetres; colour frames are the texture seen by the colour camera. The lens
model here is written out in numpy (not OpenCV), so the readers are checked against an independent formula.

``write_realsense_bag`` writes the topic layout of librealsense's recorder (file format 3), ``write_k4a_mkv`` the
Matroska layout and ``calibration.json`` of ``k4arecorder`` (EBML written by hand: no muxer writes k4a's layout).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class Rig:
    depth_K: np.ndarray
    depth_hw: tuple[int, int]
    depth_coeffs: np.ndarray  # OpenCV order k1, k2, p1, p2, k3, k4, k5, k6
    color_K: np.ndarray
    color_hw: tuple[int, int]
    color_coeffs: np.ndarray
    rotation: np.ndarray = field(
        default_factory=lambda: Rotation.from_euler("xyz", [0.6, -0.8, 0.3], degrees=True).as_matrix()
    )
    translation: np.ndarray = field(default_factory=lambda: np.array([-0.032, -0.002, 0.004]))  # depth → colour, m


def k4a_rig() -> Rig:
    """Azure Kinect NFOV 2×2 binned depth (320×288) and 720p colour, realistic intrinsics and distortion."""
    return Rig(
        depth_K=np.array([[252.4, 0, 163.2], [0, 252.6, 166.9], [0, 0, 1.0]]),
        depth_hw=(288, 320),
        depth_coeffs=np.array([0.45, -0.05, 1e-4, -5e-5, -0.002, 0.78, 0.05, -0.01]),
        color_K=np.array([[605.1, 0, 638.4], [0, 604.8, 366.2], [0, 0, 1.0]]),
        color_hw=(720, 1280),
        color_coeffs=np.array([0.52, -2.6, 4e-4, -2e-4, 1.5, 0.4, -2.4, 1.4]),
    )


def realsense_rig() -> Rig:
    """RealSense-like 424×240 depth (no distortion, as D4xx depth streams) and 640×360 colour (5 Brown coeffs)."""
    return Rig(
        depth_K=np.array([[213.5, 0, 211.6], [0, 213.5, 119.4], [0, 0, 1.0]]),
        depth_hw=(240, 424),
        depth_coeffs=np.zeros(8),
        color_K=np.array([[458.2, 0, 321.7], [0, 458.0, 180.9], [0, 0, 1.0]]),
        color_hw=(360, 640),
        color_coeffs=np.array([0.12, -0.25, 8e-4, -3e-4, 0.1, 0, 0, 0]),
    )


# ---- the lens model, in numpy ---------------------------------------------------------------------------------


def distort(xy: np.ndarray, c: np.ndarray) -> np.ndarray:
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    return np.stack(
        [x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y],
        axis=-1,
    )


def undistort(xy_d: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Newton's method on ``distort`` (numerical Jacobian)."""
    xy = xy_d.copy()
    eps = 1e-7
    for _ in range(8):
        f = distort(xy, c) - xy_d
        jx = (distort(xy + [eps, 0], c) - distort(xy, c)) / eps
        jy = (distort(xy + [0, eps], c) - distort(xy, c)) / eps
        det = jx[..., 0] * jy[..., 1] - jy[..., 0] * jx[..., 1]
        dx = (jy[..., 1] * f[..., 0] - jy[..., 0] * f[..., 1]) / det
        dy = (-jx[..., 1] * f[..., 0] + jx[..., 0] * f[..., 1]) / det
        xy = xy - np.stack([dx, dy], axis=-1)
    return xy


def pixel_grid(hw):
    v, u = np.mgrid[0 : hw[0], 0 : hw[1]]
    return np.stack([u, v], axis=-1).astype(np.float64)


def to_pixels(xy, K):
    return xy * np.diag(K)[:2] + K[:2, 2]


_RAYS: dict = {}


def rays(K, hw, coeffs):
    """(H, W, 3) ray directions with z = 1 of every pixel (cached: every frame of a rig has the same)."""
    key = (K.tobytes(), tuple(hw), coeffs.tobytes())
    if key not in _RAYS:
        xy = undistort((pixel_grid(hw) - K[:2, 2]) / np.diag(K)[:2], coeffs)
        _RAYS[key] = np.concatenate([xy, np.ones((*hw, 1))], axis=-1)
    return _RAYS[key]


# ---- the scene ------------------------------------------------------------------------------------------------

WALL_NORMAL = np.array([0.15, -0.1, -1.0]) / np.linalg.norm([0.15, -0.1, -1.0])
WALL_OFFSET = -2.2  # n·X = offset
BALL_RADIUS = 0.28


def ball_centre(t: int) -> np.ndarray:
    return np.array([0.25 * np.sin(0.6 * t) - 0.05, 0.05, 1.35 + 0.05 * t])


def _hit(origin, directions, t):
    """Ray parameter s of the first hit (origin + s·d), and which surface (0 wall, 1 ball)."""
    s_wall = (WALL_OFFSET - WALL_NORMAL @ origin) / (directions @ WALL_NORMAL)
    oc = origin - ball_centre(t)
    a = np.einsum("...i,...i", directions, directions)
    b = directions @ oc
    disc = b * b - a * (oc @ oc - BALL_RADIUS**2)
    s_ball = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    s_ball = np.where(s_ball > 0, s_ball, np.inf)
    s_wall = np.where(s_wall > 0, s_wall, np.inf)
    return np.minimum(s_wall, s_ball), s_ball < s_wall


def texture(points: np.ndarray) -> np.ndarray:
    """Smooth RGB (0–255 float) of 3D points (…, 3), wavelengths ~0.3 m."""
    phases = points @ np.array([[18.0, 0.0, 12.0], [0.0, 22.0, 6.0], [14.0, 14.0, 0.0]]).T + [0.0, 1.0, 2.0]
    return 128 + 90 * np.sin(phases)


def render_depth_mm(rig: Rig, t: int) -> np.ndarray:
    """(H, W) uint16 depth of frame t in millimetres (z of the first hit)."""
    d = rays(rig.depth_K, rig.depth_hw, rig.depth_coeffs)
    s, _ = _hit(np.zeros(3), d, t)
    return np.rint(np.where(np.isfinite(s), s, 0) * 1000).astype(np.uint16)


def render_color(rig: Rig, t: int) -> np.ndarray:
    """(Hc, Wc, 3) uint8 texture seen by the colour camera at frame t."""
    d_color = rays(rig.color_K, rig.color_hw, rig.color_coeffs)
    d = d_color @ rig.rotation  # colour-frame directions into the depth frame (Rᵀ·d)
    origin = -rig.rotation.T @ rig.translation
    s, _ = _hit(origin, d, t)
    return np.clip(np.rint(texture(origin + s[..., None] * d)), 0, 255).astype(np.uint8)


def truth_color_pixels(rig: Rig, depth_mm: np.ndarray, t: int):
    """Where each depth pixel's point falls in the colour image (H, W, 2), its true colour (H, W, 3), and whether the
    colour camera sees it (H, W) bool."""
    points = rays(rig.depth_K, rig.depth_hw, rig.depth_coeffs) * (depth_mm[..., None] / 1000.0)
    in_color = points @ rig.rotation.T + rig.translation
    pixels = to_pixels(distort(in_color[..., :2] / in_color[..., 2:], rig.color_coeffs), rig.color_K)
    origin = -rig.rotation.T @ rig.translation
    towards = points - origin
    s, _ = _hit(origin, towards, t)
    seen = (depth_mm > 0) & (s > 1 - 1e-3)  # nothing hit before the point itself
    Hc, Wc = rig.color_hw
    seen &= (pixels[..., 0] > 0) & (pixels[..., 0] < Wc - 1) & (pixels[..., 1] > 0) & (pixels[..., 1] < Hc - 1)
    return pixels, texture(points), seen


# ---- RealSense .bag -------------------------------------------------------------------------------------------


def write_realsense_bag(
    path: Path,
    rig: Rig,
    depth_frames: list[np.ndarray],
    depth_times: list[float],
    color_frames: list[np.ndarray] | None = None,
    color_times: list[float] | None = None,
    *,
    units_option: bool = True,
    trailing_units: bool = False,
    color_encoding: str = "rgb8",
    depth_encoding: str = "mono16",
    with_depth: bool = True,
) -> Path:
    """A bag with librealsense's topics: depth on sensor_0 (the reference stream), colour on sensor_1."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("uint32 fps\nstring encoding\nbool is_recommended", "realsense_msgs/msg/StreamInfo"))
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def header(seq, time_s, frame_id="0"):
        sec = int(time_s)
        return Header(seq=seq, stamp=Time(sec=sec, nanosec=int(round((time_s - sec) * 1e9))), frame_id=frame_id)

    def camera_info(K, hw, coeffs):
        ROI = T["sensor_msgs/msg/RegionOfInterest"]
        P = np.zeros(12)
        P[[0, 2, 5, 6, 10]] = [K[0, 0], K[0, 2], K[1, 1], K[1, 2], 1]
        model = "Brown Conrady" if np.any(coeffs) else "None"
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(0, 0.0),
            height=hw[0],
            width=hw[1],
            distortion_model=model,
            D=np.asarray(coeffs[:5], float),
            K=K.ravel().astype(float),
            R=np.eye(3).ravel(),
            P=P,
            binning_x=0,
            binning_y=0,
            roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def transform(rotation, translation):
        x, y, z, w = Rotation.from_matrix(rotation).as_quat()
        Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        return T["geometry_msgs/msg/Transform"](
            translation=Vector3(x=float(translation[0]), y=float(translation[1]), z=float(translation[2])),
            rotation=Quaternion(x=x, y=y, z=z, w=w),
        )

    def image(seq, time_s, pixels, encoding, channels):
        H, W = pixels.shape[:2]
        data = np.ascontiguousarray(pixels).view(np.uint8).ravel()
        return T["sensor_msgs/msg/Image"](
            header=header(seq, time_s, "1" if trailing_units else "0"),
            height=H,
            width=W,
            encoding=encoding,
            is_bigendian=0,
            step=W * channels * pixels.dtype.itemsize,
            data=data,
        )

    static = 0
    with Writer(path) as writer:

        def put(topic, msgtype, message, time_ns=static, extra=b""):
            connection = connections.get(topic)
            if connection is None:
                connection = connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(connection, time_ns, bytes(ts.serialize_ros1(message, msgtype)) + extra)

        connections: dict = {}
        put("/file_version", "std_msgs/msg/UInt32", T["std_msgs/msg/UInt32"](data=3))
        KeyValue = T["diagnostic_msgs/msg/KeyValue"]
        put("/device_0/info", "diagnostic_msgs/msg/KeyValue", KeyValue(key="Name", value="Intel RealSense D435"))
        put("/device_0/sensor_0/info", "diagnostic_msgs/msg/KeyValue", KeyValue(key="Name", value="Stereo Module"))
        if units_option:
            put(
                "/device_0/sensor_0/option/Depth Units/value",
                "std_msgs/msg/Float32",
                T["std_msgs/msg/Float32"](data=0.001),
            )
        info = T["realsense_msgs/msg/StreamInfo"]
        depth_prefix, color_prefix = "/device_0/sensor_0/Depth_0", "/device_0/sensor_1/Color_0"
        if with_depth:
            put(
                f"{depth_prefix}/info",
                "realsense_msgs/msg/StreamInfo",
                info(fps=30, encoding="mono16", is_recommended=True),
            )
            put(
                f"{depth_prefix}/info/camera_info",
                "sensor_msgs/msg/CameraInfo",
                camera_info(rig.depth_K, rig.depth_hw, rig.depth_coeffs),
            )
            put(f"{depth_prefix}/tf/0", "geometry_msgs/msg/Transform", transform(np.eye(3), np.zeros(3)))
        if color_frames is not None:
            put("/device_0/sensor_1/info", "diagnostic_msgs/msg/KeyValue", KeyValue(key="Name", value="RGB Camera"))
            put(
                f"{color_prefix}/info",
                "realsense_msgs/msg/StreamInfo",
                info(fps=30, encoding=color_encoding, is_recommended=True),
            )
            put(
                f"{color_prefix}/info/camera_info",
                "sensor_msgs/msg/CameraInfo",
                camera_info(rig.color_K, rig.color_hw, rig.color_coeffs),
            )
            put(f"{color_prefix}/tf/0", "geometry_msgs/msg/Transform", transform(rig.rotation, rig.translation))
        events = [(t, "depth", i) for i, t in enumerate(depth_times)] if with_depth else []
        events += [(t, "color", i) for i, t in enumerate(color_times or [])]
        for time_s, stream, i in sorted(events):
            time_ns = int(round(time_s * 1e9)) + 1
            if stream == "depth":
                message = image(i, time_s, depth_frames[i], depth_encoding, 1)
                extra = struct.pack("<f", 0.001) if trailing_units else b""
                put(f"{depth_prefix}/image/data", "sensor_msgs/msg/Image", message, time_ns, extra)
            else:
                pixels, channels = _color_pixels(color_frames[i], color_encoding)
                put(
                    f"{color_prefix}/image/data",
                    "sensor_msgs/msg/Image",
                    image(i, time_s, pixels, color_encoding, channels),
                    time_ns,
                )
    return path


def _color_pixels(rgb: np.ndarray, encoding: str):
    if encoding == "rgb8":
        return rgb, 3
    if encoding == "bgr8":
        return rgb[..., ::-1], 3
    if encoding == "bgra8":
        return np.concatenate([rgb[..., ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1), 4
    raise ValueError(encoding)


# ---- Azure Kinect .mkv ----------------------------------------------------------------------------------------


def _vint(n: int) -> bytes:
    for length in range(1, 9):
        if n < (1 << (7 * length)) - 1:
            return ((1 << (7 * length)) | n).to_bytes(length, "big")
    raise ValueError(n)


def _el(element_id: int, payload) -> bytes:
    if isinstance(payload, str):
        payload = payload.encode()
    elif isinstance(payload, int):
        payload = payload.to_bytes(max(1, (payload.bit_length() + 7) // 8), "big")
    elif isinstance(payload, float):
        payload = struct.pack(">d", payload)
    elif isinstance(payload, list):
        payload = b"".join(payload)
    return element_id.to_bytes((element_id.bit_length() + 7) // 8, "big") + _vint(len(payload)) + payload


def _bitmapinfoheader(width, height, bits, fourcc: bytes) -> bytes:
    return struct.pack("<IiiHH4sIiiII", 40, width, height, 1, bits, fourcc, width * height * bits // 8, 0, 0, 0, 0)


#: The SDK's binned resolution and crop offset of a mode (mode-specific calibration).
K4A_MODES = {
    (320, 288): ((512, 512), (96, 90)),
    (640, 576): ((1024, 1024), (192, 180)),
    (1280, 720): ((1280, 960), (0, 120)),
    (1920, 1080): ((1920, 1440), (0, 180)),
}


def k4a_calibration_json(rig: Rig) -> bytes:
    """``calibration.json`` as the device stores it: normalised whole-sensor intrinsics, world→camera Rt (depth at
    identity... here the world is a frame apart from both, to check the composition)."""

    def camera(K, hw, coeffs, location, purpose, sensor):
        (bin_w, bin_h), (crop_x, crop_y) = K4A_MODES[(hw[1], hw[0])]
        k1, k2, p1, p2, k3, k4, k5, k6 = coeffs
        params = [
            (K[0, 2] + crop_x + 0.5) / bin_w,
            (K[1, 2] + crop_y + 0.5) / bin_h,
            K[0, 0] / bin_w,
            K[1, 1] / bin_h,
            k1,
            k2,
            k3,
            k4,
            k5,
            k6,
            0.0,
            0.0,
            p2,
            p1,
            1.7,
        ]
        return {
            "Intrinsics": {
                "ModelParameterCount": 14,
                "ModelParameters": [float(v) for v in params],
                "ModelType": "CALIBRATION_LensDistortionModelBrownConrady",
            },
            "Location": location,
            "Purpose": purpose,
            "MetricRadius": 1.7,
            "SensorWidth": sensor[0],
            "SensorHeight": sensor[1],
            "Shutter": "CALIBRATION_ShutterTypeUndefined",
        }

    world_to_depth_r = Rotation.from_euler("y", 6.0, degrees=True).as_matrix()  # the depth camera is not the world
    world_to_depth_t = np.array([0.001, 0.0, -0.002])
    world_to_color_r = rig.rotation @ world_to_depth_r
    world_to_color_t = rig.rotation @ world_to_depth_t + rig.translation
    depth = camera(
        rig.depth_K,
        rig.depth_hw,
        rig.depth_coeffs,
        "CALIBRATION_CameraLocationD0",
        "CALIBRATION_CameraPurposeDepth",
        (1024, 1024),
    )
    color = camera(
        rig.color_K,
        rig.color_hw,
        rig.color_coeffs,
        "CALIBRATION_CameraLocationPV0",
        "CALIBRATION_CameraPurposePhotoVideo",
        (4096, 3072),
    )
    depth["Rt"] = {"Rotation": world_to_depth_r.ravel().tolist(), "Translation": world_to_depth_t.tolist()}
    color["Rt"] = {"Rotation": world_to_color_r.ravel().tolist(), "Translation": world_to_color_t.tolist()}
    return (
        json.dumps(
            {
                "CalibrationInformation": {
                    "Cameras": [depth, color],
                    "InertialSensors": [],
                    "Metadata": {"SerialId": "000123456789"},
                }
            }
        )
        + "\0"
    ).encode()


def write_k4a_mkv(
    path: Path,
    rig: Rig,
    depth_frames: list[np.ndarray],
    depth_times: list[float],
    color_frames: list[np.ndarray] | None = None,
    color_times: list[float] | None = None,
    *,
    color_format: str = "MJPG",
    calibration: bytes | None = b"default",
    depth_track: bool = True,
    truncate_bytes: int = 0,
    short_depth_frame: int | None = None,
) -> Path:
    """A k4arecorder-style MKV: COLOR track 1, DEPTH track 2, IR track 3 (zeros), time scale 1 µs, one cluster per
    capture of BlockGroups, the calibration attachment and K4A tags."""
    (Hd, Wd), (Hc, Wc) = rig.depth_hw, rig.color_hw
    tracks, tags = [], []

    def track(number, name, width, height, bits, fourcc, mode_tag, mode):
        uid = 1000 + number
        video = _el(0xE0, [_el(0xB0, width), _el(0xBA, height)])
        tracks.append(
            _el(
                0xAE,
                [
                    _el(0xD7, number),
                    _el(0x73C5, uid),
                    _el(0x83, 1),
                    _el(0x9C, 0),
                    _el(0x536E, name),
                    _el(0x86, "V_MS/VFW/FOURCC"),
                    _el(0x63A2, _bitmapinfoheader(width, height, bits, fourcc)),
                    _el(0x23E383, 33333333),
                    video,
                ],
            )
        )
        tags.append(
            _el(
                0x7373,
                [
                    _el(0x63C0, [_el(0x68CA, 30), _el(0x63C5, uid)]),
                    _el(0x67C8, [_el(0x45A3, mode_tag), _el(0x4487, mode)]),
                ],
            )
        )

    bits = {"MJPG": 24, "NV12": 12, "YUY2": 16, "BGRA": 32}
    if color_frames is not None:
        track(1, "COLOR", Wc, Hc, bits[color_format], color_format.encode(), "K4A_COLOR_MODE", f"{color_format}_720P")
    if depth_track:
        track(2, "DEPTH", Wd, Hd, 16, b"b16g", "K4A_DEPTH_MODE", "NFOV_2X2BINNED")
    track(3, "IR", Wd, Hd, 16, b"b16g", "K4A_IR_MODE", "ACTIVE")
    global_tags = {"K4A_START_OFFSET_NS": "200000", "K4A_DEVICE_SERIAL_NUMBER": "000123456789"}
    for name, value in global_tags.items():
        tags.append(_el(0x7373, [_el(0x63C0, [_el(0x68CA, 50)]), _el(0x67C8, [_el(0x45A3, name), _el(0x4487, value)])]))
    calibration = k4a_calibration_json(rig) if calibration == b"default" else calibration
    attachments = []
    if calibration is not None:
        attachments.append(
            _el(
                0x1941A469,
                [
                    _el(
                        0x61A7,
                        [
                            _el(0x466E, "calibration.json"),
                            _el(0x4660, "application/octet-stream"),
                            _el(0x465C, calibration),
                            _el(0x46AE, 777),
                        ],
                    )
                ],
            )
        )
    events = [(t, 2, i) for i, t in enumerate(depth_times)] if depth_track else []
    events += [(t, 1, i) for i, t in enumerate(color_times or [])]
    events += [(t, 3, i) for i, t in enumerate(depth_times)]
    clusters, by_time = [], {}
    for time_s, number, i in sorted(events):
        by_time.setdefault(int(round(time_s * 1e6)), []).append((number, i))
    for time_us, blocks in sorted(by_time.items()):
        groups = []
        for number, i in blocks:
            if number == 1:
                payload = _color_payload(color_frames[i], color_format)
            elif number == 2:
                payload = depth_frames[i].astype(">u2").tobytes()
                payload = payload[:-100] if i == short_depth_frame else payload  # a damaged block
            else:
                payload = np.zeros((Hd, Wd), ">u2").tobytes()
            block = _vint(number) + struct.pack(">hB", 0, 0) + payload
            groups.append(_el(0xA0, [_el(0xA1, block), _el(0x9B, 33333)]))
        clusters.append(_el(0x1F43B675, [_el(0xE7, time_us)] + groups))
    header = _el(
        0x1A45DFA3,
        [
            _el(0x4286, 1),
            _el(0x42F7, 1),
            _el(0x42F2, 4),
            _el(0x42F3, 8),
            _el(0x4282, "matroska"),
            _el(0x4287, 4),
            _el(0x4285, 2),
        ],
    )
    info = _el(0x1549A966, [_el(0x2AD7B1, 1000), _el(0x4D80, "k4arecord"), _el(0x5741, "k4arecorder")])
    segment = _el(0x18538067, [info, _el(0x1654AE6B, tracks)] + attachments + [_el(0x1254C367, tags)] + clusters)
    data = header + segment
    Path(path).write_bytes(data[: len(data) - truncate_bytes])
    return Path(path)


def _color_payload(rgb: np.ndarray, color_format: str) -> bytes:
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    if color_format == "MJPG":
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 97])
        assert ok
        return jpeg.tobytes()
    if color_format == "BGRA":
        return np.concatenate([bgr, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1).tobytes()
    if color_format == "NV12":
        i420 = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420)
        H, W = rgb.shape[:2]
        y, u, v = i420[:H], i420[H : H + H // 4].reshape(-1), i420[H + H // 4 :].reshape(-1)
        uv = np.stack([u, v], axis=-1).reshape(H // 2, W)
        return np.concatenate([y, uv]).tobytes()
    raise ValueError(color_format)


def scene_frames(rig: Rig, frames: int, *, empty_first: int = 0):
    """Depth (uint16 mm) and colour frames of the scene; the first ``empty_first`` depth frames have no reading."""
    depth = [render_depth_mm(rig, t) for t in range(frames)]
    for t in range(empty_first):
        depth[t] = np.zeros_like(depth[t])
    color = [render_color(rig, t) for t in range(frames)]
    return depth, color
