"""Rigid transforms, back-projection of segments and robust world-frame boxes (numpy + scipy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation


def quaternion_to_matrix(quats: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (qx, qy, qz, qw; any norm) -> (N, 3, 3) rotation matrices."""
    return Rotation.from_quat(np.asarray(quats, dtype=np.float64)).as_matrix()


def matrix_to_quaternion(rotations: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (qx, qy, qz, qw), qw >= 0."""
    quats = Rotation.from_matrix(np.asarray(rotations, dtype=np.float64)).as_quat()
    return np.where(quats[:, 3:4] < 0, -quats, quats)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def invert_pose(pose: np.ndarray) -> np.ndarray:
    inverse = np.eye(4)
    inverse[:3, :3] = pose[:3, :3].T
    inverse[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return inverse


def pixel_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(H*W, 3) camera-frame ray directions with z = 1 (so ray length t is the depth), row-major."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.empty((height * width, 3))
    rays[:, 0] = (u.ravel() + 0.5 - cx) / fx
    rays[:, 1] = (v.ravel() + 0.5 - cy) / fy
    rays[:, 2] = 1.0
    return rays


def backproject(
    depth: np.ndarray,
    mask: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    min_depth: float,
    max_depth: float,
    offset: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """Camera-frame points (M, 3) of the mask's pixels whose depth lies in [min_depth, max_depth].

    `mask` covers `depth` from pixel (row, col) = `offset` on (a window of the image)."""
    rows, cols = np.nonzero(mask)
    rows, cols = rows + offset[0], cols + offset[1]
    z = depth[rows, cols].astype(np.float64)
    keep = (z >= min_depth) & (z <= max_depth)
    rows, cols, z = rows[keep], cols[keep], z[keep]
    points = np.empty((z.size, 3))
    points[:, 0] = (cols + 0.5 - cx) / fx * z
    points[:, 1] = (rows + 0.5 - cy) / fy * z
    points[:, 2] = z
    return points


def statistical_inliers(points: np.ndarray, neighbours: int, std_ratio: float) -> np.ndarray:
    """Boolean mask of points whose mean distance to their k nearest neighbours is at most
    mean + std_ratio * std of that statistic over the cloud (PCL/Open3D style outlier removal)."""
    n = points.shape[0]
    if n <= neighbours:
        return np.ones(n, dtype=bool)
    distances, _ = cKDTree(points).query(points, k=neighbours + 1)
    mean_distance = distances[:, 1:].mean(axis=1)
    limit = mean_distance.mean() + std_ratio * mean_distance.std()
    return mean_distance <= limit


@dataclass(frozen=True)
class BackprojectionConfig:
    """How a 2D segment becomes a 3D point cloud and box."""

    min_depth: float = 0.1
    """Nearest valid depth (metres)."""
    max_depth: float = 8.0
    """Farthest valid depth (metres); far depth is noisy on real sensors."""
    max_points: int = 1500
    """Points kept per segment (deterministic even subsampling) before outlier rejection."""
    outlier_neighbours: int = 8
    """k of the statistical outlier test."""
    outlier_std_ratio: float = 2.0
    """A point is an outlier if its mean k-NN distance exceeds mean + ratio * std."""
    min_points: int = 30
    """Segments with fewer valid inlier points are dropped."""
    border_margin: int = 2
    """A segment within this many pixels of the image border counts as truncated."""
    surface_thickness: float = 0.02
    """A segment's box reaches this far (metres) behind its visible surface along the viewing
    rays: the surface seen has the object's body behind it, so a thin object (a mirror, a rug)
    gets a box around its body rather than a box in front of it (0: the visible points only)."""


def hull_vertices(points: np.ndarray) -> np.ndarray:
    """The points on the convex hull of (M, 3) points: the world box of the cloud under any rigid
    motion is the box of these. Falls back to all points for degenerate clouds."""
    from scipy.spatial import ConvexHull, QhullError

    if points.shape[0] <= 8:
        return points.copy()
    try:
        return points[ConvexHull(points, qhull_options="QJ").vertices]
    except (QhullError, ValueError):
        return points.copy()


@dataclass(frozen=True, eq=False)
class CameraStats:
    """Pose-independent summary of a segment's inlier points in the camera frame, enough to place
    its box and moments in the world frame exactly for any camera pose."""

    n_points: int
    point_sum: np.ndarray
    """(3,) sum of the camera-frame points."""
    scatter: np.ndarray
    """(3, 3) sum of outer products p p^T of the camera-frame points."""
    hull: np.ndarray
    """(H, 3) convex-hull vertices of the camera-frame points."""

    @classmethod
    def of(cls, points: np.ndarray, thickness: float = 0.0) -> CameraStats:
        """Statistics of (M, 3) camera-frame points; with `thickness`, the hull (hence the box)
        also holds the points pushed that far away from the camera along their rays."""
        outline = points
        if thickness > 0 and points.shape[0]:
            norms = np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-9)
            outline = np.concatenate([points, points * (1.0 + thickness / norms)])
        return cls(points.shape[0], points.sum(axis=0), points.T @ points, hull_vertices(outline))

    def in_world(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mins, maxs, point_sum, point_sq_sum) of the points moved to the world by `pose`."""
        rotation, t = pose[:3, :3], pose[:3, 3]
        hull = transform_points(pose, self.hull)
        rs = rotation @ self.point_sum
        second = rotation @ self.scatter @ rotation.T + np.outer(rs, t) + np.outer(t, rs)
        second += self.n_points * np.outer(t, t)
        return hull.min(axis=0), hull.max(axis=0), rs + self.n_points * t, np.diag(second).copy()


@dataclass(frozen=True, eq=False)
class SegmentCloud:
    """A segment's inlier points and their statistics, in camera and world frames."""

    points_camera: np.ndarray
    """(M, 3) inlier points in the camera frame."""
    points_world: np.ndarray
    """(M, 3) the same points in the world frame."""

    truncated: bool = False
    """The segment touches the image border, so its centroid is biased towards the view."""

    @property
    def centroid_camera(self) -> np.ndarray:
        return self.points_camera.mean(axis=0)

    @property
    def centroid_world(self) -> np.ndarray:
        return self.points_world.mean(axis=0)

    @property
    def mins(self) -> np.ndarray:
        return self.points_world.min(axis=0)

    @property
    def maxs(self) -> np.ndarray:
        return self.points_world.max(axis=0)

    @property
    def spread(self) -> float:
        """RMS distance of the points from their centroid (metres)."""
        centred = self.points_camera - self.centroid_camera
        return float(np.sqrt((centred**2).sum(axis=1).mean()))


def segment_cloud(
    depth: np.ndarray,
    mask: np.ndarray,
    intrinsics_fxfycxcy: tuple[float, float, float, float],
    pose: np.ndarray,
    config: BackprojectionConfig,
    window: tuple[slice, slice] | None = None,
) -> SegmentCloud | None:
    """Back-project one segment, reject outliers and move it to the world frame (None if too few).

    `mask` is full-frame, or covers only `window` (row and column slices of the image, as
    `scipy.ndimage.find_objects` gives them)."""
    fx, fy, cx, cy = intrinsics_fxfycxcy
    border = config.border_margin
    height, width = depth.shape
    r0, c0 = (window[0].start or 0, window[1].start or 0) if window is not None else (0, 0)
    r1, c1 = r0 + mask.shape[0], c0 + mask.shape[1]
    truncated = False
    if border > 0:
        # Only the mask rows/columns that lie within `border` of the image edge matter.
        top = max(0, border - r0)
        bottom = min(mask.shape[0], max(0, r1 - (height - border)))
        left = max(0, border - c0)
        right = min(mask.shape[1], max(0, c1 - (width - border)))
        truncated = bool(
            (top and mask[:top].any())
            or (bottom and mask[mask.shape[0] - bottom :].any())
            or (left and mask[:, :left].any())
            or (right and mask[:, mask.shape[1] - right :].any())
        )
    points = backproject(
        depth, mask, fx, fy, cx, cy, config.min_depth, config.max_depth, offset=(r0, c0)
    )
    if points.shape[0] > config.max_points:
        stride = points.shape[0] / config.max_points
        points = points[(np.arange(config.max_points) * stride).astype(np.int64)]
    if points.shape[0] < config.min_points:
        return None
    points = points[
        statistical_inliers(points, config.outlier_neighbours, config.outlier_std_ratio)
    ]
    if points.shape[0] < config.min_points:
        return None
    return SegmentCloud(points, transform_points(pose, points), truncated)
