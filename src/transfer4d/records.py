"""Typed records passed between stages. Imports only ``errors`` from the package.

Conventions (see docs/conventions.md): metres, camera frame x right / y down / z forward, time-first
sequences ``(T, V, 3)``, rotations ``(..., 3, 3)``, float64 in memory for geometry, float32 on disk for bulk.

Skeleton convention shared by ground truth, the skeleton stage and transfer: every joint frame is axis-aligned
(rotation = identity) at its rest position. At frame t the world transform of joint j is
``M[t, j] = M[t, parent(j)] @ [[local_rotations[t, j], rest_offset_j], [0, 1]]`` with
``rest_offset_j = rest_joint_positions[j] - rest_joint_positions[parent(j)]``; the root's local transform is
``[[local_rotations[t, 0], root_translations[t]], [0, 1]]``. A rest-pose point p moves with joint j as
``M[t, j] @ [p - rest_joint_positions[j], 1]`` (linear blend skinning sums these with skin weights).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from transfer4d.errors import ShapeError


def _check(name: str, array: np.ndarray, shape: tuple, dims: dict[str, int]) -> None:
    """Check ``array.shape`` against ``shape`` (ints or dimension names bound across fields in ``dims``)."""
    if array.ndim != len(shape):
        raise ShapeError(f"{name} must have shape {shape}, got {array.shape}")
    for axis, (want, got) in enumerate(zip(shape, array.shape, strict=True)):
        if isinstance(want, int):
            if want != got:
                raise ShapeError(f"{name} must have shape {shape}, got {array.shape} (axis {axis})")
        elif want in dims and dims[want] != got:
            raise ShapeError(
                f"{name} has {want}={got} (shape {array.shape}) but another array has {want}={dims[want]}"
            )
        else:
            dims[want] = got


class FrameNotLoadedError(LookupError):
    """A frame of a ``FrameSubset`` that was not loaded was asked for (a bug in the caller, not a user error)."""


class FrameSubset:
    """Some frames of a per-frame array of shape (T, ...), held without the others.

    ``gt.npz``'s per-pixel truth (pixel_face (T, H, W), pixel_bary (T, H, W, 3)) is large; a stage that needs
    only the source frame's reads just that frame (``load_ground_truth(path, pixel_frames=[s])``) into one of
    these. Index it as the full array, by frame: ``a[t]`` and ``a[t, rows, cols]`` give frame t's data for a
    loaded frame and raise ``FrameNotLoadedError`` for any other (never zeros); ``a[i:j]`` keeps the loaded
    frames within that range, renumbered as slicing the full array would. Whole-array use (``np.asarray(a)``,
    ``a >= 0``, iteration) raises ``TypeError``.

    data       : (k, ...) the loaded frames, in the order of ``frames``
    frames     : k distinct frame indices in [0, num_frames), increasing
    num_frames : T, the full array's first dimension
    shape      : (T, ...) the full array's shape; ``ndim``, ``dtype`` as the full array's
    """

    __slots__ = ("data", "frames", "num_frames", "_row")

    def __init__(self, data: np.ndarray, frames, num_frames: int):
        frames = tuple(int(t) for t in frames)
        if data.ndim < 1 or data.shape[0] != len(frames):
            raise ShapeError(f"FrameSubset: {len(frames)} frames but data has shape {data.shape}")
        if list(frames) != sorted(set(frames)) or (frames and not 0 <= frames[0] <= frames[-1] < num_frames):
            raise ShapeError(f"FrameSubset: frames must be increasing in [0, {num_frames}), got {frames}")
        self.data = data
        self.frames = frames
        self.num_frames = int(num_frames)
        self._row = {t: i for i, t in enumerate(frames)}

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.num_frames,) + self.data.shape[1:]

    @property
    def ndim(self) -> int:
        return self.data.ndim

    @property
    def dtype(self) -> np.dtype:
        return self.data.dtype

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        return f"FrameSubset(shape={self.shape}, dtype={self.dtype}, frames={self.frames})"

    def __getitem__(self, key):
        first, rest = (key[0], key[1:]) if isinstance(key, tuple) and key else (key, ())
        if isinstance(first, slice):
            if rest:
                raise TypeError("FrameSubset: a slice of frames takes no further indices")
            picked = range(self.num_frames)[first]
            keep = [(j, self._row[t]) for j, t in enumerate(picked) if t in self._row]
            return FrameSubset(self.data[[i for _, i in keep]], [j for j, _ in keep], len(picked))
        if isinstance(first, bool) or not isinstance(first, int | np.integer):
            raise TypeError(f"FrameSubset: index by frame number or a slice of frames, not {first!r}")
        t = int(first) + (self.num_frames if first < 0 else 0)
        if t not in self._row:
            raise FrameNotLoadedError(
                f"frame {int(first)} was not loaded (loaded frames: {list(self.frames)} of {self.num_frames})"
            )
        return self.data[(self._row[t],) + rest]

    def __iter__(self):
        raise TypeError("FrameSubset: iterate over .frames and index those")

    def __array__(self, dtype=None, copy=None):
        raise TypeError(
            f"FrameSubset holds frames {list(self.frames)} of {self.num_frames} only; index a loaded frame"
        )


@dataclass(frozen=True)
class Capture:
    """A depth video, as recorded.

    depth_m     : (T, H, W) float32 — metres along z, 0 = no reading
    K           : (3, 3) float64 — intrinsics
    frame_names : (T,) file stems (or ``frame_000000`` … for a depth stack)
    masks       : (T, H, W) bool or None — object masks where the capture has them
    mask_present: (T,) bool — which frames had a mask file (all False when ``masks`` is None)
    source      : where it was read from (folder or file), for messages
    color       : (T, H, W, 3) uint8 RGB registered to depth (same size and camera), or None
    background_m: (H, W) float32 — depth of the empty scene (a recording without the object, ``--background``;
                  0 = no reading), or None
    background_source : where ``background_m`` was read from, for messages
    fps         : frames per second (30 unless the user or the capture's ground truth says otherwise)
    """

    depth_m: np.ndarray
    K: np.ndarray
    frame_names: tuple[str, ...]
    masks: np.ndarray | None = None
    mask_present: np.ndarray | None = None
    source: str = ""
    color: np.ndarray | None = None
    background_m: np.ndarray | None = None
    background_source: str = ""
    fps: float = 30.0

    def __post_init__(self):
        dims: dict[str, int] = {}
        _check("depth_m", self.depth_m, ("T", "H", "W"), dims)
        if self.background_m is not None:
            _check("background_m", self.background_m, ("H", "W"), dims)
        _check("K", self.K, (3, 3), dims)
        if len(self.frame_names) != dims["T"]:
            raise ShapeError(f"frame_names has {len(self.frame_names)} names for {dims['T']} frames")
        if self.masks is not None:
            _check("masks", self.masks, ("T", "H", "W"), dims)
            if self.mask_present is None:
                raise ShapeError("mask_present is required with masks")
            _check("mask_present", self.mask_present, ("T",), dims)
        if self.color is not None:
            _check("color", self.color, ("T", "H", "W", 3), dims)
            if self.color.dtype != np.uint8:
                raise ShapeError(f"color must be uint8, got {self.color.dtype}")

    @property
    def num_frames(self) -> int:
        return self.depth_m.shape[0]

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return self.depth_m.shape[1], self.depth_m.shape[2]


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of a synthetic capture (``gt.npz``). Skeleton fields are None for ``.anime`` renders.

    faces                : (F, 3) int64 — complete mesh triangles
    vertices             : (T, V, 3) float64 — complete mesh per frame, metres, camera frame
    rest_vertices        : (V, 3) float64 — rest pose (same frame as rest_joint_positions)
    pixel_face           : (T, H, W) int32 — complete-mesh face under each pixel, −1 = background; or a
                           ``FrameSubset`` of shape (T, H, W) holding only some frames (``load_ground_truth(
                           path, pixel_frames=[s])``): ``pixel_face[t]`` raises ``FrameNotLoadedError`` for a
                           frame that was not loaded
    pixel_bary           : (T, H, W, 3) float32 — barycentrics within ``pixel_face`` (a ``FrameSubset`` with
                           the same frames when ``pixel_face`` is one)
    joint_names          : (J,) str
    joint_parents        : (J,) int64 — −1 for the root (joint 0)
    rest_joint_positions : (J, 3) float64
    joint_positions      : (T, J, 3) float64
    joint_transforms     : (T, J, 4, 4) float64 — world transforms M[t, j] (see module docstring)
    local_rotations      : (T, J, 3, 3) float64
    root_translations    : (T, 3) float64
    skin_weights         : (V, J) float64 — ≤ 4 non-zero per row, rows sum to 1
    """

    faces: np.ndarray
    vertices: np.ndarray
    rest_vertices: np.ndarray
    pixel_face: np.ndarray | None = None
    pixel_bary: np.ndarray | None = None
    joint_names: tuple[str, ...] | None = None
    joint_parents: np.ndarray | None = None
    rest_joint_positions: np.ndarray | None = None
    joint_positions: np.ndarray | None = None
    joint_transforms: np.ndarray | None = None
    local_rotations: np.ndarray | None = None
    root_translations: np.ndarray | None = None
    skin_weights: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        dims: dict[str, int] = {}
        _check("faces", self.faces, ("F", 3), dims)
        _check("vertices", self.vertices, ("T", "V", 3), dims)
        _check("rest_vertices", self.rest_vertices, ("V", 3), dims)
        if self.pixel_face is not None:
            _check("pixel_face", self.pixel_face, ("T", "H", "W"), dims)
            _check("pixel_bary", self.pixel_bary, ("T", "H", "W", 3), dims)
            subsets = [isinstance(a, FrameSubset) for a in (self.pixel_face, self.pixel_bary)]
            if any(subsets) and not (all(subsets) and self.pixel_face.frames == self.pixel_bary.frames):
                raise ShapeError("pixel_face and pixel_bary must hold the same frames")
        if self.joint_parents is not None:
            _check("joint_parents", self.joint_parents, ("J",), dims)
            _check("rest_joint_positions", self.rest_joint_positions, ("J", 3), dims)
            _check("joint_positions", self.joint_positions, ("T", "J", 3), dims)
            _check("joint_transforms", self.joint_transforms, ("T", "J", 4, 4), dims)
            _check("local_rotations", self.local_rotations, ("T", "J", 3, 3), dims)
            _check("root_translations", self.root_translations, ("T", 3), dims)
            _check("skin_weights", self.skin_weights, ("V", "J"), dims)
            if len(self.joint_names) != dims["J"]:
                raise ShapeError(f"joint_names has {len(self.joint_names)} names for {dims['J']} joints")

    @property
    def has_skeleton(self) -> bool:
        return self.joint_parents is not None

    @property
    def num_frames(self) -> int:
        return self.vertices.shape[0]


@dataclass(frozen=True)
class Track:
    """Tracked incomplete source mesh (``track.npz``), from the track stage or from ground truth (``--from-gt``).

    vertices          : (V, 3) float64 — source mesh at the source frame, metres, camera frame
    faces             : (F, 3) int64
    normals           : (V, 3) float64 — unit vertex normals (pointing towards the camera)
    source_frame      : index of the source frame in the capture
    vertex_pixel      : (V, 2) int64 — (row, column) of each vertex's pixel in the source frame; −1 for vertices
                        added to the model later (fusion)
    trajectory        : (T, V, 3) float64 — where each model vertex is at every frame
    node_positions    : (N, 3) float64 — deformation graph nodes (N = 0 for ground-truth tracks)
    node_edges        : (E, 2) int64
    node_rotations    : (T, N, 3, 3) float64
    node_translations : (T, N, 3) float64
    fps               : frames per second of the capture (the animation's timing downstream)
    first_seen        : (V,) int64 — the frame in which each vertex entered the model (None: the source frame
                        for all)
    first_pixel       : (V, 2) int64 — its pixel (row, column) in that frame (None: ``vertex_pixel``)
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    source_frame: int
    vertex_pixel: np.ndarray
    trajectory: np.ndarray
    node_positions: np.ndarray
    node_edges: np.ndarray
    node_rotations: np.ndarray
    node_translations: np.ndarray
    fps: float = 30.0
    first_seen: np.ndarray | None = None
    first_pixel: np.ndarray | None = None

    def __post_init__(self):
        V = self.vertices.shape[0] if self.vertices.ndim == 2 else 0
        if self.first_seen is None:
            object.__setattr__(self, "first_seen", np.full(V, self.source_frame, dtype=np.int64))
        if self.first_pixel is None:
            object.__setattr__(self, "first_pixel", np.asarray(self.vertex_pixel))
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ShapeError(f"fps must be a positive number, got {self.fps}")
        dims: dict[str, int] = {}
        _check("vertices", self.vertices, ("V", 3), dims)
        _check("faces", self.faces, ("F", 3), dims)
        _check("normals", self.normals, ("V", 3), dims)
        _check("vertex_pixel", self.vertex_pixel, ("V", 2), dims)
        _check("first_seen", self.first_seen, ("V",), dims)
        _check("first_pixel", self.first_pixel, ("V", 2), dims)
        _check("trajectory", self.trajectory, ("T", "V", 3), dims)
        _check("node_positions", self.node_positions, ("N", 3), dims)
        _check("node_edges", self.node_edges, ("E", 2), dims)
        _check("node_rotations", self.node_rotations, ("T", "N", 3, 3), dims)
        _check("node_translations", self.node_translations, ("T", "N", 3), dims)

    @property
    def added(self) -> np.ndarray:
        """(V,) bool — the vertices added to the model after the source frame (fusion)."""
        return np.asarray(self.vertex_pixel)[:, 0] < 0


@dataclass(frozen=True)
class MotionSkeleton:
    """A skeleton and its motion: what transfer consumes (from ``skeleton.npz`` or from ``gt.npz``).

    Joint 0 is the root; parents precede children. See the module docstring for the transform convention.

    joint_names          : (J,) str
    joint_parents        : (J,) int64 — −1 for the root
    rest_joint_positions : (J, 3) float64 — metres, camera frame of the source frame
    local_rotations      : (T, J, 3, 3) float64 — rotation of each joint relative to its parent, rest = identity
    root_translations    : (T, 3) float64 — root joint position per frame
    joint_positions      : (T, J, 3) float64 — world joint positions per frame (consistent with the above)
    """

    joint_names: tuple[str, ...]
    joint_parents: np.ndarray
    rest_joint_positions: np.ndarray
    local_rotations: np.ndarray
    root_translations: np.ndarray
    joint_positions: np.ndarray

    def __post_init__(self):
        dims: dict[str, int] = {}
        _check("joint_parents", self.joint_parents, ("J",), dims)
        _check("rest_joint_positions", self.rest_joint_positions, ("J", 3), dims)
        _check("local_rotations", self.local_rotations, ("T", "J", 3, 3), dims)
        _check("root_translations", self.root_translations, ("T", 3), dims)
        _check("joint_positions", self.joint_positions, ("T", "J", 3), dims)
        if len(self.joint_names) != dims["J"]:
            raise ShapeError(f"joint_names has {len(self.joint_names)} names for {dims['J']} joints")
        parents = np.asarray(self.joint_parents)
        if parents[0] != -1 or np.any(parents[1:] >= np.arange(1, len(parents))) or np.any(parents[1:] < 0):
            raise ShapeError("joint_parents must have the root first (−1) and every parent before its child")
