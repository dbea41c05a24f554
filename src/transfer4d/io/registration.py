"""Colour registered to depth: every depth pixel takes the colour its 3D point has in the colour camera.

A depth pixel u with depth z is the point X = z·(x, y, 1), where (x, y) is u undistorted by the depth lens; X goes
into the colour camera (X_c = R·X + t), is projected through the colour lens (distortion applied) and samples the
colour image bilinearly. A z-buffer in the colour image leaves pixels the colour camera cannot see (hidden behind a
nearer surface: the two cameras sit a few cm apart) black, as the vendors' own alignment does.

Lens distortion uses OpenCV's model (k1, k2, p1, p2, k3[, k4, k5, k6]): Brown–Conrady as Azure Kinect's calibration
states it (its parameters reordered), and as librealsense applies its Brown–Conrady variants when projecting
(undistorted → distorted; its "modified"/"inverse" variants scale x, y before the tangential terms, a difference of
second order in the small tangential coefficients).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from transfer4d.errors import InputError

#: Distortion models: ``none``; ``brown_conrady`` (coefficients map undistorted → distorted, OpenCV's convention).
DISTORTION_MODELS = ("none", "brown_conrady")
_ITERATIONS = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
#: How much farther than the nearest point on the same colour pixel a point may be and still be seen (metres):
#: the depth noise of a surface seen at a slant, not a second surface.
OCCLUSION_TOLERANCE_M = 0.02


@dataclass(frozen=True)
class Lens:
    """One camera of a recording.

    K          : (3, 3) float64 pixel intrinsics (pixel centres at integers)
    image_size : (height, width) px
    model      : one of ``DISTORTION_MODELS``
    coeffs     : (k1, k2, p1, p2, k3[, k4, k5, k6]) float64; empty for ``none``
    """

    K: np.ndarray
    image_size: tuple[int, int]
    model: str = "none"
    coeffs: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        if self.model not in DISTORTION_MODELS:
            raise ValueError(f"unknown distortion model {self.model!r}")
        coeffs = np.asarray(self.coeffs, dtype=np.float64).ravel()
        if self.model == "none" or not np.any(coeffs):
            object.__setattr__(self, "model", "none")
            coeffs = np.zeros(0)
        elif coeffs.size not in (4, 5, 8):
            raise ValueError(f"{coeffs.size} distortion coefficients; OpenCV's model takes 4, 5 or 8")
        object.__setattr__(self, "coeffs", coeffs)
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64))

    def describe(self) -> str:
        K, (H, W) = self.K, self.image_size
        text = f"{W}×{H} fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"
        return text + ("" if self.model == "none" else f", {self.model.replace('_', ' ')} distortion")


def _apply_formula(normalized: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """OpenCV's distortion formula on normalised coordinates (N, 2) → (N, 2). Written out: ``cv2.projectPoints``
    takes 0.22 s for the 368k pixels of an Azure Kinect depth frame, this 15 ms."""
    k1, k2, p1, p2, k3, k4, k5, k6 = np.pad(coeffs, (0, 8 - coeffs.size))
    x, y = normalized[:, 0], normalized[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy2 = 2 * x * y
    out = np.empty_like(normalized)
    out[:, 0] = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    out[:, 1] = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    return out


def _invert_formula(normalized: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """The inverse of ``_apply_formula`` (OpenCV's iterative undistortion) on normalised coordinates."""
    out = cv2.undistortPointsIter(normalized.reshape(-1, 1, 2), np.eye(3), coeffs, None, None, _ITERATIONS)
    return out.reshape(-1, 2)


def undistort(pixels: np.ndarray, lens: Lens) -> np.ndarray:
    """Pixels (N, 2) (u right, v down) → undistorted normalised coordinates (N, 2): the ray (x, y, 1)."""
    K = lens.K
    distorted = (np.asarray(pixels, dtype=np.float64) - K[:2, 2]) / np.diag(K)[:2]
    return distorted if lens.model == "none" else _invert_formula(distorted, lens.coeffs)


def project(points: np.ndarray, lens: Lens) -> np.ndarray:
    """Points (N, 3) in the camera's frame (metres, z > 0) → pixels (N, 2), lens distortion applied."""
    points = np.asarray(points, dtype=np.float64)
    normalized = points[:, :2] / points[:, 2:3]
    if lens.model != "none":
        normalized = _apply_formula(normalized, lens.coeffs)
    return normalized * np.diag(lens.K)[:2] + lens.K[:2, 2]


def pixel_rays(lens: Lens) -> np.ndarray:
    """(H, W, 2) float64: the undistorted normalised coordinates of every pixel (X = z·(x, y, 1))."""
    H, W = lens.image_size
    v, u = np.mgrid[0:H, 0:W]
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    return undistort(pixels, lens).reshape(H, W, 2)


class ColorRegistration:
    """Warps colour frames into the depth camera of one recording (the rays are computed once).

    depth_lens, color_lens : the two cameras
    depth_to_color         : (4, 4) float64 rigid transform, metres: X_color = R·X_depth + t
    """

    def __init__(self, depth_lens: Lens, color_lens: Lens, depth_to_color: np.ndarray):
        depth_to_color = np.asarray(depth_to_color, dtype=np.float64)
        if depth_to_color.shape != (4, 4) or not np.all(np.isfinite(depth_to_color)):
            raise InputError("depth→colour extrinsics must be a finite 4×4 rigid transform")
        self.depth_lens = depth_lens
        self.color_lens = color_lens
        self.rotation = depth_to_color[:3, :3]
        self.translation = depth_to_color[:3, 3]
        self.rays = pixel_rays(depth_lens)

    def coordinates(self, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each depth pixel falls in the colour image.

        depth_m : (H, W) metres, 0 = no reading
        returns : (H, W, 2) float32 colour pixel (u, v) and (H, W) bool seen (a reading, in front of the colour
                  camera, inside its image and not hidden by a nearer point)
        """
        H, W = self.depth_lens.image_size
        if depth_m.shape != (H, W):
            raise InputError(f"depth frame is {depth_m.shape[1]}×{depth_m.shape[0]}, its lens is {W}×{H}")
        coords = np.full((H * W, 2), -1.0, dtype=np.float32)
        seen = np.zeros(H * W, dtype=bool)
        valid = np.flatnonzero(depth_m.ravel() > 0)
        if valid.size:
            z = depth_m.ravel()[valid].astype(np.float64)
            rays = self.rays.reshape(-1, 2)[valid]
            R, t = self.rotation, self.translation
            # X_color = R·(z·x, z·y, z) + t, one coordinate at a time (no (N, 3) temporaries)
            points = np.stack([z * (R[i, 0] * rays[:, 0] + R[i, 1] * rays[:, 1] + R[i, 2]) + t[i] for i in range(3)], 1)
            ahead = points[:, 2] > 1e-6
            pixels = np.full((valid.size, 2), -1.0)
            pixels[ahead] = project(points[ahead], self.color_lens)
            Hc, Wc = self.color_lens.image_size
            inside = ahead & (pixels[:, 0] > -0.5) & (pixels[:, 0] < Wc - 0.5)
            inside &= (pixels[:, 1] > -0.5) & (pixels[:, 1] < Hc - 0.5)
            coords[valid] = pixels
            seen[valid] = inside & self._unoccluded(pixels, points[:, 2], inside)
        return coords.reshape(H, W, 2), seen.reshape(H, W)

    def _unoccluded(self, pixels: np.ndarray, z: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Z-buffer over cells about one depth pixel wide in the colour image (a finer grid has holes between the
        projected points through which a hidden surface would show)."""
        scale = self.color_lens.K[0, 0] / self.depth_lens.K[0, 0]
        cell = max(1.0, float(np.ceil(scale)))
        Hc, Wc = self.color_lens.image_size
        grid_w = int(np.ceil(Wc / cell)) + 1
        cells = np.floor((pixels[inside] + 0.5) / cell).astype(np.int64)
        index = cells[:, 1] * grid_w + cells[:, 0]
        nearest = np.full((int(np.ceil(Hc / cell)) + 1) * grid_w, np.inf)
        np.minimum.at(nearest, index, z[inside])
        ok = np.zeros(len(z), dtype=bool)
        ok[inside] = z[inside] <= nearest[index] + OCCLUSION_TOLERANCE_M + 0.01 * z[inside]
        return ok

    def __call__(self, depth_m: np.ndarray, color: np.ndarray) -> np.ndarray:
        """(H, W) metres + (Hc, Wc, 3) uint8 colour → (H, W, 3) uint8 colour registered to depth (black where the
        colour camera does not see the depth pixel's point)."""
        if color.shape[:2] != tuple(self.color_lens.image_size):
            raise InputError(
                f"colour frame is {color.shape[1]}×{color.shape[0]}, its calibration is for "
                f"{self.color_lens.image_size[1]}×{self.color_lens.image_size[0]}"
            )
        coords, seen = self.coordinates(depth_m)
        warped = cv2.remap(
            np.ascontiguousarray(color),
            coords[..., 0],
            coords[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        warped[~seen] = 0
        return warped


def rigid(rotation: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """(3, 3) rotation + (3,) translation in metres → (4, 4) transform."""
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = np.asarray(translation_m, dtype=np.float64).ravel()
    return transform


def check_rotation(rotation: np.ndarray, where: str) -> np.ndarray:
    """A rotation matrix from a file: finite, orthonormal, det +1 (else one ``InputError`` naming ``where``)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
        raise InputError(f"{where}: the rotation is not a finite 3×3 matrix")
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) or np.linalg.det(rotation) < 0:
        raise InputError(f"{where}: the rotation matrix is not a rotation (orthonormal, det +1)")
    return rotation
