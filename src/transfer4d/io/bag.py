"""RealSense recordings (RealSense Viewer / ``rs-record``'s ``.bag``) read without librealsense.

Layout (librealsense ``src/media/ros``, file format 3): a ROS 1 bag; per stream ``/device_0/sensor_S/<Stream>_I/``
with ``image/data`` (``sensor_msgs/Image``: depth ``mono16``/``16UC1``, colour ``rgb8``/``bgr8``/``rgba8``/``bgra8``/
``yuv422``/``YUYV``), ``info/camera_info`` (``sensor_msgs/CameraInfo``: K, and D = k1, k2, p1, p2, k3) and ``tf/0``
(``geometry_msgs/Transform``: reference stream → this stream, metres; the reference is the depth stream on D4xx and
L5xx); the depth unit is the option ``/device_0/sensor_S/option/Depth Units/value`` (``std_msgs/Float32``). Newer
writers append the depth unit as a float32 after an image's data (header ``frame_id`` "1"). Frame times are the
header stamps (the camera's frame timestamps).

rosbags (pure Python) reads the bag: no librealsense build, and no playback device that drops or repeats frames.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from transfer4d.errors import InputError
from transfer4d.io.recording import Calibration, Frame, RecorderFile
from transfer4d.io.registration import Lens, rigid

_IMAGE_TOPIC = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Depth|Color)_(\d+)/image/data$")
_DEPTH_ENCODINGS = ("mono16", "16UC1")
_COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "yuv422", "YUYV")
_IMAGE = "sensor_msgs/msg/Image"
#: librealsense's distortion model names that are Brown–Conrady (applied as OpenCV's model, see registration.py).
_BROWN = ("brown conrady", "modified brown conrady", "inverse brown conrady", "plumb_bob")


class RealSenseBag(RecorderFile):
    format_name = "RealSense bag"

    def __init__(self, path: Path):
        from rosbags.rosbag1 import Reader, ReaderError
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.typestore = get_typestore(Stores.ROS1_NOETIC)
        self.reader = Reader(path)
        try:
            self.reader.open()
        except (ReaderError, OSError, struct.error, ValueError, KeyError) as exc:
            if "index" in str(exc).lower():
                raise InputError(
                    f"{path}: the bag's index is damaged or missing (a recording cut short?); "
                    "ROS's `rosbag reindex` rebuilds it"
                ) from None
            raise InputError(f"{path}: not a readable ROS 1 bag ({exc})") from None
        images = {}
        for connection in self.reader.connections:
            match = _IMAGE_TOPIC.match(connection.topic)
            if match and connection.msgtype == _IMAGE:
                images.setdefault(match.group(3), (connection, match.group(1, 2, 3, 4)))
        if "Depth" not in images:
            topics = sorted({c.topic for c in self.reader.connections if c.topic.endswith("/image/data")})
            raise InputError(
                f"{path}: no depth stream (/device_0/sensor_N/Depth_0/image/data; image topics: "
                f"{', '.join(topics) or 'none'}); not a RealSense recording?"
            )
        self.depth_connection, depth_key = images["Depth"]
        self.color_connection, color_key = images.get("Color", (None, None))
        self.calibration = self._calibration(depth_key, color_key)
        self.depth_encoding = self._encoding(self.depth_connection)
        self.color_encoding = self._encoding(self.color_connection) if self.color_connection is not None else ""

    # ---- the small topics: calibration, units, extrinsics ----------------------------------------------------

    def _first(self, topic: str):
        connections = [c for c in self.reader.connections if c.topic == topic]
        if not connections:  # (rosbags reads every topic when given none)
            return None
        for connection, _, raw in self.reader.messages(connections=connections):
            try:
                return self.typestore.deserialize_ros1(raw, connection.msgtype)
            except Exception as exc:  # rosbags' SerdeError, struct errors: a damaged message
                raise InputError(f"{self.path}: unreadable message on {topic} ({exc})") from None
        return None

    def _encoding(self, connection) -> str:
        """The image encoding of a stream, from its first message."""
        for _, _, raw in self.reader.messages(connections=[connection]):
            return self._image(raw, connection.topic)[0].encoding
        return ""

    def _prefix(self, key) -> str:
        device, sensor, stream, index = key
        return f"/device_{device}/sensor_{sensor}/{stream}_{index}"

    def _lens(self, key) -> tuple[Lens, str]:
        topic = f"{self._prefix(key)}/info/camera_info"
        info = self._first(topic)
        if info is None:
            raise InputError(f"{self.path}: no camera_info for the {key[2].lower()} stream ({topic})")
        K = np.asarray(info.K, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or info.width <= 0 or info.height <= 0:
            raise InputError(f"{self.path}: {topic} holds no valid intrinsics (K={K.ravel().tolist()})")
        model = (info.distortion_model or "none").strip().lower()
        coeffs = np.asarray(info.D, dtype=np.float64)[:5]
        if model in _BROWN and coeffs.size:
            coeffs = np.pad(coeffs, (0, 5 - coeffs.size))
            lens = Lens(K, (int(info.height), int(info.width)), "brown_conrady", coeffs)
        elif model in ("none", "") or not np.any(coeffs):
            lens = Lens(K, (int(info.height), int(info.width)))
        else:
            raise InputError(f"{self.path}: {topic}: distortion model {info.distortion_model!r} is not supported")
        return lens, info.distortion_model

    def _transform(self, key) -> np.ndarray:
        """Reference → stream (4, 4); identity when the file has none (the reference stream itself)."""
        message = self._first(f"{self._prefix(key)}/tf/0")
        if message is None:
            return np.eye(4)
        q = np.array([message.rotation.x, message.rotation.y, message.rotation.z, message.rotation.w])
        t = np.array([message.translation.x, message.translation.y, message.translation.z])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t)) and np.linalg.norm(q) > 0):
            raise InputError(f"{self.path}: {self._prefix(key)}/tf/0 is not a valid transform")
        return rigid(Rotation.from_quat(q).as_matrix(), t)  # scalar-last (x, y, z, w), as ROS stores it

    def _calibration(self, depth_key, color_key) -> Calibration:
        depth_lens, _ = self._lens(depth_key)
        device, sensor = depth_key[:2]
        units = self._first(f"/device_{device}/sensor_{sensor}/option/Depth Units/value")
        depth_scale = _float32(units.data) if units is not None else None
        if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
            raise InputError(f"{self.path}: Depth Units option is {depth_scale}; metres per unit must be positive")
        self.units_from_option = depth_scale is not None
        color_lens = depth_to_color = None
        if color_key is not None:
            color_lens, _ = self._lens(color_key)
            depth_to_color = self._transform(color_key) @ np.linalg.inv(self._transform(depth_key))
        name = ""
        for connection in self.reader.connections:
            if connection.topic == f"/device_{device}/info" and connection.msgtype.endswith("KeyValue"):
                for _, _, raw in self.reader.messages(connections=[connection]):
                    pair = self.typestore.deserialize_ros1(raw, connection.msgtype)
                    if pair.key == "Name":
                        name = pair.value
        return Calibration(depth_lens, depth_scale or 0.001, color_lens, depth_to_color, name or "RealSense")

    # ---- the image streams ------------------------------------------------------------------------------------

    def frames(self) -> Iterator[tuple[str, Frame]]:
        connections = [c for c in (self.depth_connection, self.color_connection) if c is not None]
        for connection, bag_time_ns, raw in self.reader.messages(
            connections=connections
        ):  # (damaged chunks: see damaged_file_errors)
            message, trailing_units = self._image(raw, connection.topic)
            stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
            time_s = stamp if stamp > 0 else 1e-9 * bag_time_ns
            if connection is self.depth_connection:
                if not self.units_from_option and trailing_units:
                    self.calibration = _with_scale(self.calibration, trailing_units)
                    self.units_from_option = True
                yield "depth", Frame(time_s, lambda m=message: self._depth(m))
            else:
                yield "color", Frame(time_s, lambda m=message: self._color(m))

    def close(self) -> None:
        self.reader.close()

    def depth_frames_hint(self) -> int | None:
        return self.depth_connection.msgcount

    def _image(self, raw: bytes, topic: str):
        from rosbags.serde import SerdeError

        try:
            return self.typestore.deserialize_ros1(raw, _IMAGE), 0.0
        except SerdeError:
            pass
        try:  # a newer librealsense image: the depth unit follows the data
            return self.typestore.deserialize_ros1(raw[:-4], _IMAGE), _float32(struct.unpack("<f", raw[-4:])[0])
        except SerdeError as exc:
            raise InputError(f"{self.path}: unreadable image message on {topic} ({exc})") from None

    def _pixels(self, message, channels: int, itemsize: int) -> np.ndarray:
        H, W = message.height, message.width
        row = W * channels * itemsize
        if message.step < row or len(message.data) < message.step * H:
            raise InputError(f"{self.path}: an image of {W}×{H} {message.encoding} holds {len(message.data)} bytes")
        return np.asarray(message.data[: message.step * H]).reshape(H, message.step)[:, :row]

    def _depth(self, message) -> np.ndarray:
        if message.encoding not in _DEPTH_ENCODINGS:
            raise InputError(f"{self.path}: depth image encoding {message.encoding!r}, expected mono16/16UC1")
        rows = self._pixels(message, 1, 2)
        order = ">u2" if message.is_bigendian else "<u2"
        return np.ascontiguousarray(rows).view(order).astype(np.uint16)

    def _color(self, message) -> np.ndarray:
        encoding = message.encoding
        if encoding not in _COLOR_ENCODINGS:
            raise InputError(f"{self.path}: colour encoding {encoding!r} is not one of {', '.join(_COLOR_ENCODINGS)}")
        channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}.get(encoding, 2)
        image = np.ascontiguousarray(self._pixels(message, channels, 1)).reshape(
            message.height, message.width, channels
        )
        if encoding == "rgb8":
            return image
        if encoding in ("rgba8", "bgra8", "bgr8"):
            image = image[..., :3]
            return np.ascontiguousarray(image if encoding == "rgba8" else image[..., ::-1])
        code = cv2.COLOR_YUV2RGB_UYVY if encoding == "yuv422" else cv2.COLOR_YUV2RGB_YUY2
        return cv2.cvtColor(image, code)


def _float32(value: float) -> float:
    """A float32 from the file as the decimal it was written as (0.001, not 0.0010000000474974513)."""
    return float(str(np.float32(value)))


def _with_scale(calibration: Calibration, depth_scale: float) -> Calibration:
    from dataclasses import replace

    return replace(calibration, depth_scale=float(depth_scale))
