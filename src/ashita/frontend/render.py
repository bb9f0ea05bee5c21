"""A synthetic RGB-D renderer: ray-casts axis-aligned boxes inside a room shell.

Colour is a per-object base colour with a procedural texture fixed to the surface (hashed world-space
cells, so keypoints repeat across views), Lambert shading per face and optional sensor noise. Depth is
the z-distance along the camera axis; instance masks hold 1-based object ids (the room shell is 0).
`render_sequence` writes the RGB-D directory layout of `ashita.frontend.sequence`, optionally with a
perturbed trajectory (odometry drift and jitter) in poses.txt while rendering from the true one.

Boxes are solid, so whatever stands inside another box (plates in a kitchen cabinet, shampoo in a
shower) is never seen. `open_containers` models a survey in which the robot opens them: every box
that encloses most of another box is drawn as a hollow box without its door face (the side facing
the nearest camera stop), so the camera sees its contents and the inside of its other faces.
"""

from __future__ import annotations

import colorsys
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ashita.data import PrimitiveSet
from ashita.errors import AshitaError
from ashita.frontend.geometry import pixel_rays
from ashita.frontend.sequence import Intrinsics, write_frame, write_sequence_meta

_MAX_INSTANCES = 65535
_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")
"""Face order of `BoxWorld.open_faces`: face 2a is the lower side along axis a, 2a + 1 the upper."""
_CORNER_BITS = [np.array([(k >> a) & 1 for a in range(3)], dtype=bool) for k in range(8)]


@dataclass(frozen=True, eq=False)
class BoxWorld:
    """Axis-aligned boxes (metres, z up) to render, and an optional room shell seen from inside.

    Box k has instance id k + 1 in the masks; `source_ids[k]` is its id in the caller's data.
    """

    mins: np.ndarray
    """(B, 3) lower corners."""
    maxs: np.ndarray
    """(B, 3) upper corners."""
    labels: tuple[str, ...]
    source_ids: np.ndarray
    """(B,) int64 ids of the boxes in the data they came from."""
    shell_min: np.ndarray | None = None
    """(3,) lower corner of the room shell (floor height in z), or None for no shell."""
    shell_max: np.ndarray | None = None
    open_faces: np.ndarray | None = None
    """(B, 6) bool, faces drawn as removed (order -x, +x, -y, +y, -z, +z): a box with an open face
    is hollow, rays through the opening see what is inside it. None: every box is solid."""

    def __post_init__(self) -> None:
        n = self.mins.shape[0]
        if self.mins.shape != (n, 3) or self.maxs.shape != (n, 3):
            raise AshitaError(
                f"box corners must be (B, 3), got {self.mins.shape} and {self.maxs.shape}"
            )
        if len(self.labels) != n or self.source_ids.shape != (n,):
            raise AshitaError(f"need one label and one source id per box ({n} boxes)")
        if n > _MAX_INSTANCES:
            raise AshitaError(
                f"{n} boxes do not fit 16-bit instance masks (at most {_MAX_INSTANCES})"
            )
        if np.any(self.maxs < self.mins):
            raise AshitaError("a box has a max corner below its min corner")
        if self.open_faces is not None and (
            self.open_faces.shape != (n, 6) or self.open_faces.dtype != bool
        ):
            raise AshitaError(
                f"open_faces must be a ({n}, 6) bool array, got {self.open_faces.shape} "
                f"{self.open_faces.dtype}"
            )

    @property
    def instance_ids(self) -> np.ndarray:
        return np.arange(1, len(self.labels) + 1, dtype=np.int64)

    @property
    def floor_z(self) -> float:
        return (
            float(self.shell_min[2]) if self.shell_min is not None else float(self.mins[:, 2].min())
        )

    def label_map(self) -> dict[int, str]:
        return {int(i): lab for i, lab in zip(self.instance_ids, self.labels, strict=True)}

    @classmethod
    def from_boxes(
        cls,
        centers: np.ndarray,
        extents: np.ndarray,
        labels: Sequence[str],
        source_ids: np.ndarray | None = None,
        *,
        shell: bool = True,
        shell_margin: float = 1.0,
        ceiling_height: float = 2.7,
    ) -> BoxWorld:
        """Boxes from centres and extents; the shell encloses them with `shell_margin` metres
        around in x and y, its floor at the lowest box bottom."""
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        extents = np.asarray(extents, dtype=np.float64).reshape(-1, 3)
        mins, maxs = centers - extents / 2, centers + extents / 2
        ids = np.arange(len(centers)) if source_ids is None else np.asarray(source_ids, np.int64)
        shell_min = shell_max = None
        if shell and len(centers):
            floor = mins[:, 2].min()
            shell_min = np.array([*(mins[:, :2].min(axis=0) - shell_margin), floor])
            top = max(floor + ceiling_height, maxs[:, 2].max() + 0.3)
            shell_max = np.array([*(maxs[:, :2].max(axis=0) + shell_margin), top])
        return cls(mins, maxs, tuple(str(lab) for lab in labels), ids, shell_min, shell_max)

    @classmethod
    def from_primitives(cls, prims: PrimitiveSet, **kwargs: Any) -> BoxWorld:
        """The boxes of a primitive set (labels required: they become the ground-truth labels)."""
        if prims.labels is None or any(lab is None for lab in prims.labels):
            raise AshitaError(f"scene '{prims.name}': every primitive needs a label to be rendered")
        return cls.from_boxes(
            prims.centers, prims.extents, [str(lab) for lab in prims.labels], prims.ids, **kwargs
        )


def container_contents(
    mins: np.ndarray, maxs: np.ndarray, min_enclosed: float = 0.5, chunk: int = 256
) -> list[list[int]]:
    """For each box, the boxes it contains: those with at least `min_enclosed` of their volume
    inside it and a smaller volume than it (a plate in a cabinet, a pillow on a couch's seat)."""
    mins = np.asarray(mins, dtype=np.float64)
    maxs = np.asarray(maxs, dtype=np.float64)
    n = mins.shape[0]
    volume = np.prod(np.maximum(maxs - mins, 0.0), axis=1)
    contents: list[list[int]] = [[] for _ in range(n)]
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        # rows: candidate containers, columns: candidate contents
        overlap = np.prod(
            np.clip(
                np.minimum(maxs[start:stop, None], maxs[None])
                - np.maximum(mins[start:stop, None], mins[None]),
                0.0,
                None,
            ),
            axis=2,
        )
        inside = (overlap >= min_enclosed * volume[None]) & (volume[None] > 0)
        inside &= volume[start:stop, None] > volume[None]
        for row, col in zip(*np.nonzero(inside), strict=True):
            contents[start + int(row)].append(int(col))
    return contents


def door_faces(mins: np.ndarray, maxs: np.ndarray, viewpoints: np.ndarray) -> np.ndarray:
    """(B,) index (0..3, the `_FACES` order) of each box's door: of its two broad vertical faces
    (across its shorter horizontal side, the depth of a cabinet, couch or shelf standing with its
    back to a wall; all four sides of a square box), the one facing the nearest viewpoint in front
    of it (a camera stop: the side a robot walks up to and opens).

    viewpoints: (K, 2) or (K, 3) positions (only x, y are used). A box with no viewpoint in front
    of a candidate side opens the candidate side nearest to a viewpoint."""
    mins = np.asarray(mins, dtype=np.float64)[:, :2]
    maxs = np.asarray(maxs, dtype=np.float64)[:, :2]
    if len(viewpoints) == 0:
        raise AshitaError("door_faces needs at least one viewpoint")
    points = np.asarray(viewpoints, dtype=np.float64).reshape(len(viewpoints), -1)[:, :2]
    center = (mins + maxs) / 2
    in_front = np.full((len(mins), 4), np.inf)
    nearest = np.full((len(mins), 4), np.inf)
    for face in range(4):
        axis, upper = divmod(face, 2)
        face_center = center.copy()
        face_center[:, axis] = maxs[:, axis] if upper else mins[:, axis]
        offset = points[None] - face_center[:, None]
        dist = np.linalg.norm(offset, axis=2)
        ahead = (offset[:, :, axis] > 0) if upper else (offset[:, :, axis] < 0)
        in_front[:, face] = np.where(ahead, dist, np.inf).min(axis=1)
        nearest[:, face] = dist.min(axis=1)
    size = maxs - mins
    # faces 0, 1 lie across x (broad when the box is shallower in x), faces 2, 3 across y
    candidate = np.column_stack([size[:, 0] <= size[:, 1]] * 2 + [size[:, 1] <= size[:, 0]] * 2)
    in_front = np.where(candidate, in_front, np.inf)
    nearest = np.where(candidate, nearest, np.inf)
    distances = np.where(np.isfinite(in_front).any(axis=1, keepdims=True), in_front, nearest)
    return distances.argmin(axis=1)


def open_containers(
    world: BoxWorld,
    viewpoints: np.ndarray,
    min_enclosed: float = 0.5,
    *,
    contents: list[list[int]] | None = None,
) -> tuple[BoxWorld, np.ndarray]:
    """`world` with every container drawn open at its door face (`door_faces` from `viewpoints`),
    and the (C,) indices of the opened boxes. Boxes already open in `world` stay open.
    `contents`: the world's `container_contents` at `min_enclosed` when the caller has them."""
    if contents is None:
        contents = container_contents(world.mins, world.maxs, min_enclosed)
    opened = np.array([k for k, inner in enumerate(contents) if inner], dtype=np.int64)
    faces = (
        np.zeros((len(world.labels), 6), dtype=bool)
        if world.open_faces is None
        else world.open_faces.copy()
    )
    if opened.size:
        doors = door_faces(world.mins[opened], world.maxs[opened], viewpoints)
        faces[opened, doors] = True
    return replace(world, open_faces=faces), opened


@dataclass(frozen=True)
class RenderConfig:
    """Appearance and sensor model of the renderer."""

    texture_cell: float = 0.06
    """Edge of the fine texture cells on every surface (metres)."""
    texture_contrast: float = 0.5
    """Brightness swing of the texture (0 = flat colour)."""
    color_noise: float = 2.0
    """Std of per-pixel colour noise (8-bit levels), drawn anew for each frame."""
    depth_noise: float = 0.0
    """Std of depth noise relative to depth (0.01 = 1 % of the distance)."""
    near: float = 0.05
    """Surfaces closer than this along the ray are not seen (metres)."""
    max_depth: float = 20.0
    """Depth beyond this is written as 0 (no measurement)."""
    chunk_rays: int = 16384
    """Rays intersected with all boxes at once (bounds memory: rays x boxes x 3 floats)."""
    seed: int = 0


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 metres, 0 where nothing was hit."""
    instance: np.ndarray
    """(H, W) int32, box k is k + 1, shell and background 0."""


def _hash01(*keys: np.ndarray) -> np.ndarray:
    """Deterministic per-element hash of integer arrays to [0, 1)."""
    h = np.full(np.broadcast(*keys).shape, 0x9E3779B97F4A7C15, dtype=np.uint64)
    for key in keys:
        h ^= np.asarray(key).astype(np.int64).astype(np.uint64) + np.uint64(0x9E3779B9)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(31)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(29)
    return (h >> np.uint64(40)).astype(np.float64) / float(1 << 24)


def _base_colors(n: int) -> np.ndarray:
    """(n + 3, 3) colours in [0, 1]: boxes by golden-ratio hues, then floor, walls, ceiling."""
    colors = [
        colorsys.hsv_to_rgb((0.13 + k * 0.618034) % 1.0, 0.55 + 0.35 * ((k * 7) % 3) / 2, 0.9)
        for k in range(n)
    ]
    colors += [(0.62, 0.52, 0.40), (0.78, 0.78, 0.74), (0.92, 0.92, 0.92)]
    return np.asarray(colors, dtype=np.float64)


class Renderer:
    """Ray-caster for one world and one camera; reuse it for all frames of a sequence."""

    def __init__(self, world: BoxWorld, intrinsics: Intrinsics, config: RenderConfig | None = None):
        self.world = world
        self.intrinsics = intrinsics
        self.config = config or RenderConfig()
        i = intrinsics
        self._rays = pixel_rays(i.width, i.height, i.fx, i.fy, i.cx, i.cy)
        self._colors = _base_colors(len(world.labels))
        self._light = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])

    def render(self, pose: np.ndarray, frame_index: int = 0) -> RenderedFrame:
        """Render from a camera-to-world pose (4, 4)."""
        cfg, world = self.config, self.world
        h, w = self.intrinsics.height, self.intrinsics.width
        origin = pose[:3, 3]
        directions = self._rays @ pose[:3, :3].T
        safe = np.where(np.abs(directions) < 1e-12, 1e-12, directions)
        inverse = 1.0 / safe
        n_rays = directions.shape[0]
        depth = np.full(n_rays, np.inf)
        hit_box = np.full(n_rays, -1, dtype=np.int64)
        axis = np.zeros(n_rays, dtype=np.int64)
        lo = (world.mins - origin).astype(np.float32)
        hi = (world.maxs - origin).astype(np.float32)
        # Boxes wholly behind the camera cannot be hit: drop them before the per-ray work.
        corners = np.stack([np.where(bits, hi, lo) for bits in _CORNER_BITS], axis=1)
        in_front = (corners @ pose[:3, 2].astype(np.float32) > cfg.near).any(axis=1)
        candidates = np.flatnonzero(in_front)
        lo, hi = lo[candidates], hi[candidates]
        # Columns of the boxes with an open face (hollow containers), and their faces.
        hollow = (
            np.zeros(0, dtype=np.int64)
            if world.open_faces is None
            else np.flatnonzero(world.open_faces[candidates].any(axis=1))
        )
        hollow_faces = (
            world.open_faces[candidates[hollow]] if world.open_faces is not None else None
        )
        slot = np.full(candidates.size, -1, dtype=np.int64)
        slot[hollow] = np.arange(hollow.size)
        inverse32 = inverse.astype(np.float32)
        for start in range(0, n_rays if candidates.size else 0, cfg.chunk_rays):
            stop = min(start + cfg.chunk_rays, n_rays)
            inv = inverse32[start:stop]
            t_near = np.full((stop - start, candidates.size), -np.inf, dtype=np.float32)
            t_far = np.full((stop - start, candidates.size), np.inf, dtype=np.float32)
            for a in range(3):
                t1 = inv[:, a, None] * lo[None, :, a]
                t2 = inv[:, a, None] * hi[None, :, a]
                np.maximum(t_near, np.minimum(t1, t2), out=t_near)
                np.minimum(t_far, np.maximum(t1, t2), out=t_far)
            t_near[(t_near > t_far) | (t_near <= cfg.near)] = np.inf
            exit_axis = None
            if hollow.size and hollow_faces is not None:
                exit_axis = self._open_boxes(t_near, t_far, inv, lo, hi, hollow, hollow_faces)
            best = t_near.argmin(axis=1)
            rows = np.arange(stop - start)
            t_best = t_near[rows, best]
            found = np.isfinite(t_best)
            depth[start:stop] = t_best
            hit_box[start:stop] = np.where(found, candidates[best], -1)
            face = np.minimum(inv * lo[best], inv * hi[best])
            axis[start:stop] = face.argmax(axis=1)
            if exit_axis is not None:
                # a ray through an opening sees the inside of the face it leaves by
                k = slot[best]
                inner_axis = np.where(k >= 0, exit_axis[rows, np.maximum(k, 0)], -1)
                axis[start:stop] = np.where(inner_axis >= 0, inner_axis, axis[start:stop])
        if world.shell_min is not None:
            t_a = (world.shell_min - origin) * inverse
            t_b = (world.shell_max - origin) * inverse
            t_exit_axes = np.maximum(t_a, t_b)
            t_exit = t_exit_axes.min(axis=1)
            shell_axis = t_exit_axes.argmin(axis=1)
            use_shell = (hit_box < 0) & (t_exit > cfg.near)
            depth = np.where(use_shell, t_exit, depth)
            axis = np.where(use_shell, shell_axis, axis)
        else:
            use_shell = np.zeros(n_rays, dtype=bool)
        seen = (hit_box >= 0) | use_shell
        points = origin + directions * np.where(seen, depth, 0.0)[:, None]
        color = self._shade(points, directions, axis, hit_box, use_shell, seen)
        rng = np.random.default_rng([cfg.seed, frame_index])
        if cfg.color_noise > 0:
            color = color + rng.normal(0.0, cfg.color_noise, color.shape)
        depth_m = np.where(seen, depth, 0.0)
        if cfg.depth_noise > 0:
            depth_m = depth_m * (1.0 + rng.normal(0.0, cfg.depth_noise, depth_m.shape))
        depth_m = np.where((depth_m > cfg.max_depth) | ~seen, 0.0, depth_m)
        instance = np.where(hit_box >= 0, hit_box + 1, 0)
        return RenderedFrame(
            color=np.clip(color, 0, 255).astype(np.uint8).reshape(h, w, 3),
            depth=depth_m.astype(np.float32).reshape(h, w),
            instance=instance.astype(np.int32).reshape(h, w),
        )

    def _open_boxes(
        self,
        t_near: np.ndarray,
        t_far: np.ndarray,
        inv: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        hollow: np.ndarray,
        faces: np.ndarray,
    ) -> np.ndarray:
        """Hollow boxes (columns `hollow` of the chunk, open `faces` (K, 6)): a ray entering by
        an open face hits the inside of the face it leaves by (t_far), or nothing when that one
        is open too. Updates `t_near` in place; returns (R, K) the axis of the inner face hit, -1
        where the ray hits the box from outside or misses it."""
        n_rays = t_near.shape[0]
        t1 = inv[:, :, None] * lo[hollow].T[None]
        t2 = inv[:, :, None] * hi[hollow].T[None]
        entry_axis = np.minimum(t1, t2).argmax(axis=1)
        exit_axis = np.maximum(t1, t2).argmin(axis=1)
        negative = inv < 0
        rows = np.arange(n_rays)[:, None]
        # moving up an axis a ray enters by the lower face (2a) and leaves by the upper (2a + 1)
        entry_face = 2 * entry_axis + negative[rows, entry_axis]
        exit_face = 2 * exit_axis + 1 - negative[rows, exit_axis]
        cols = np.arange(hollow.size)[None, :]
        entry_open = faces[cols, entry_face]
        exit_open = faces[cols, exit_face]
        hit = np.isfinite(t_near[:, hollow])
        through = hit & entry_open
        inner = through & ~exit_open & (t_far[:, hollow] > self.config.near)
        t_near[:, hollow] = np.where(
            through, np.where(inner, t_far[:, hollow], np.inf), t_near[:, hollow]
        )
        return np.where(inner, exit_axis, -1)

    def _shade(
        self,
        points: np.ndarray,
        directions: np.ndarray,
        axis: np.ndarray,
        hit_box: np.ndarray,
        use_shell: np.ndarray,
        seen: np.ndarray,
    ) -> np.ndarray:
        n_boxes = len(self.world.labels)
        rows = np.arange(points.shape[0])
        # The visible face's normal points back at the camera along the hit axis.
        normal = np.zeros_like(points)
        normal[rows, axis] = -np.sign(directions[rows, axis])
        surface = np.where(hit_box >= 0, hit_box, n_boxes + 1)
        shell_kind = np.where(
            axis == 2, np.where(normal[:, 2] > 0, n_boxes, n_boxes + 2), n_boxes + 1
        )
        surface = np.where(use_shell, shell_kind, surface)
        base = self._colors[surface]
        # Texture coordinates: the two axes spanning the face.
        u_axis = np.where(axis == 0, 1, 0)
        v_axis = np.where(axis == 2, 1, 2)
        u, v = points[rows, u_axis], points[rows, v_axis]
        cell = self.config.texture_cell
        fine = _hash01(np.floor(u / cell), np.floor(v / cell), axis, surface)
        coarse = _hash01(np.floor(u / (3 * cell)), np.floor(v / (3 * cell)), axis + 3, surface)
        texture = 1.0 + self.config.texture_contrast * (0.6 * fine + 0.4 * coarse - 0.5)
        lambert = 0.55 + 0.45 * np.abs(normal @ self._light)
        color = base * (lambert * texture)[:, None] * 255.0
        return np.where(seen[:, None], color, 0.0)


@dataclass(frozen=True)
class PoseNoise:
    """Perturbation of the written trajectory: odometry drift (a random walk on the relative
    motions) and independent jitter per frame."""

    drift_translation: float = 0.0
    """Std of the translation error added to each frame-to-frame motion (metres)."""
    drift_rotation_deg: float = 0.0
    """Std of the rotation error added to each frame-to-frame motion (degrees, per axis)."""
    jitter_translation: float = 0.0
    """Std of an independent translation error per frame (metres)."""
    jitter_rotation_deg: float = 0.0
    """Std of an independent rotation error per frame (degrees, per axis)."""
    seed: int = 0


def _exp_se3(rotvec: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = translation
    return pose


def perturb_poses(poses: np.ndarray, noise: PoseNoise) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses with drift and jitter (frame 0 keeps its drift-free pose)."""
    rng = np.random.default_rng(noise.seed)
    n = poses.shape[0]
    drift_rot = rng.normal(0, math.radians(noise.drift_rotation_deg), (n, 3))
    drift_trans = rng.normal(0, noise.drift_translation, (n, 3))
    jitter_rot = rng.normal(0, math.radians(noise.jitter_rotation_deg), (n, 3))
    jitter_trans = rng.normal(0, noise.jitter_translation, (n, 3))
    drifted = np.empty_like(poses)
    drifted[0] = poses[0]
    for k in range(1, n):
        motion = np.linalg.inv(poses[k - 1]) @ poses[k]
        drifted[k] = drifted[k - 1] @ motion @ _exp_se3(drift_rot[k], drift_trans[k])
    out = np.empty_like(poses)
    for k in range(n):
        out[k] = drifted[k] @ _exp_se3(jitter_rot[k], jitter_trans[k])
    return out


def camera_pose(position: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """Camera-to-world pose looking along (yaw, pitch) (radians; z up, yaw from +x towards +y)."""
    forward = np.array(
        [math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)]
    )
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([right, down, forward])
    pose[:3, 3] = position
    return pose


def look_around_trajectory(
    waypoints: np.ndarray,
    *,
    height: float = 1.4,
    step: float = 0.35,
    spin_frames: int = 0,
    sweep_deg: float = 40.0,
    sweep_period: int = 10,
    pitch_deg: float = -20.0,
    up_spin_frames: int = 0,
    up_pitch_deg: float = 20.0,
) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses walking a polyline and looking around.

    waypoints: (K, 2) floor positions (z = `height`) or (K, 3) positions. Along each leg the camera
    moves `step` metres per frame, facing the direction of travel swept left and right by
    `sweep_deg` over `sweep_period` frames; at each waypoint it turns a full circle in
    `spin_frames` frames (0: no turn), then, with `up_spin_frames`, a second turn looking up at
    `up_pitch_deg` (to see what hangs from the ceiling).
    """
    points = np.asarray(waypoints, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3) or len(points) == 0:
        raise AshitaError(f"waypoints must be (K, 2) or (K, 3), got shape {points.shape}")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.full(len(points), height)])
    pitch = math.radians(pitch_deg)
    sweep = math.radians(sweep_deg)
    poses: list[np.ndarray] = []
    heading = math.atan2(*(points[1, 1::-1] - points[0, 1::-1])) if len(points) > 1 else 0.0
    counter = 0

    def spin(position: np.ndarray, start_yaw: float) -> None:
        nonlocal counter
        for k in range(spin_frames):
            poses.append(camera_pose(position, start_yaw + 2 * math.pi * k / spin_frames, pitch))
            counter += 1
        up = math.radians(up_pitch_deg)
        for k in range(up_spin_frames):
            poses.append(camera_pose(position, start_yaw - 2 * math.pi * k / up_spin_frames, up))
            counter += 1

    for leg in range(len(points)):
        spin(points[leg], heading)
        if leg + 1 == len(points):
            break
        delta = points[leg + 1] - points[leg]
        length = float(np.linalg.norm(delta[:2]))
        if length < 1e-9:
            continue
        heading = math.atan2(delta[1], delta[0])
        n_steps = max(1, math.ceil(length / step))
        for k in range(n_steps):
            yaw = heading + sweep * math.sin(2 * math.pi * counter / max(1, sweep_period))
            poses.append(camera_pose(points[leg] + delta * (k / n_steps), yaw, pitch))
            counter += 1
    if not poses:
        poses.append(camera_pose(points[-1], heading, pitch))
    return np.stack(poses)


def survey_waypoints(
    world: BoxWorld, *, spacing: float = 2.5, clearance: float = 0.5, camera_height: float = 1.4
) -> np.ndarray:
    """(K, 2) free floor positions on a grid over the room, in a back-and-forth order."""
    lo = world.shell_min if world.shell_min is not None else world.mins.min(axis=0)
    hi = world.shell_max if world.shell_max is not None else world.maxs.max(axis=0)
    xs = _centred_grid(lo[0] + clearance, hi[0] - clearance, spacing)
    ys = _centred_grid(lo[1] + clearance, hi[1] - clearance, spacing)
    if xs.size == 0 or ys.size == 0:
        return np.array([(lo[:2] + hi[:2]) / 2])
    floor = world.floor_z
    blocking = world.mins[:, 2] < floor + camera_height + 0.2
    b_lo = world.mins[blocking, :2] - clearance
    b_hi = world.maxs[blocking, :2] + clearance
    points = []
    for row, y in enumerate(ys):
        for x in xs if row % 2 == 0 else xs[::-1]:
            inside = np.all((b_lo <= [x, y]) & ([x, y] <= b_hi), axis=1)
            if not inside.any():
                points.append((x, y))
    if not points:
        return np.array([(lo[:2] + hi[:2]) / 2])
    return np.asarray(points)


def _centred_grid(start: float, stop: float, spacing: float) -> np.ndarray:
    if stop < start:
        return np.zeros(0)
    n = int(math.floor((stop - start) / spacing)) + 1
    return start + ((stop - start) - (n - 1) * spacing) / 2 + spacing * np.arange(n)


def default_intrinsics(width: int = 160, height: int = 120, hfov_deg: float = 70.0) -> Intrinsics:
    """A pinhole camera with the given horizontal field of view, depth in millimetres."""
    fx = width / 2 / math.tan(math.radians(hfov_deg) / 2)
    return Intrinsics(fx, fx, width / 2, height / 2, width, height, 1000.0)


@dataclass(frozen=True, eq=False)
class RenderedSequence:
    """What `render_sequence` wrote: the true and the written (possibly perturbed) poses."""

    root: Path
    true_poses: np.ndarray
    written_poses: np.ndarray
    world: BoxWorld


def render_sequence(
    world: BoxWorld,
    poses: np.ndarray,
    out_dir: str | os.PathLike,
    *,
    intrinsics: Intrinsics | None = None,
    config: RenderConfig | None = None,
    pose_noise: PoseNoise | None = None,
    frame_rate: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
) -> RenderedSequence:
    """Render every pose and write an RGB-D directory (rgb/, depth/, instance/, intrinsics.json,
    poses.txt, labels.json). With `pose_noise`, poses.txt holds the perturbed trajectory."""
    intrinsics = intrinsics or default_intrinsics()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise AshitaError(f"poses must be (N, 4, 4), got shape {poses.shape}")
    if not 0 < intrinsics.depth_scale * (config or RenderConfig()).max_depth < 65536:
        raise AshitaError(
            f"depth_scale {intrinsics.depth_scale} cannot hold the depth range in 16 bits"
        )
    out = Path(out_dir)
    renderer = Renderer(world, intrinsics, config)
    written = perturb_poses(poses, pose_noise) if pose_noise is not None else poses.copy()
    for k, pose in enumerate(poses):
        frame = renderer.render(pose, k)
        depth_png = np.round(frame.depth * intrinsics.depth_scale).astype(np.uint16)
        write_frame(out, f"{k:06d}", frame.color, depth_png, frame.instance)
        if progress is not None:
            progress(k + 1, len(poses))
    stamps = np.arange(len(poses)) / frame_rate
    write_sequence_meta(out, intrinsics, stamps, written, world.label_map())
    return RenderedSequence(out, poses, written, world)
