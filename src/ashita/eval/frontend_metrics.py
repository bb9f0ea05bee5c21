"""Frontend fidelity: how well the primitives an RGB-D frontend built match the scene's objects.

Given the frontend's primitives (boxes), the ground-truth object of each primitive (the majority
instance of its observations; -1 for none) and the objects that were visible at all (seen as a
segment in at least one frame):

  - fragmentation = object primitives / covered objects: how many primitives one object became
    (1.0 is ideal; docs/frontend.md has measured values);
  - coverage = covered objects / objects, and over the visible objects only (objects inside closed
    furniture are never seen by the camera);
  - box IoU: for every covered object the 3D IoU of its best primitive's box and of the union box of
    all its primitives with the object's box, averaged over covered objects;
  - centre error: distance of each object primitive's box centre to its object's centre (metres);
  - spurious: primitives that belong to no object.

Scores are counts and sums, so houses combine by summing (micro-averages), as in `metrics`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.eval.world import SceneObject


def box_iou(
    mins_a: np.ndarray, maxs_a: np.ndarray, mins_b: np.ndarray, maxs_b: np.ndarray
) -> np.ndarray:
    """Row-wise 3D IoU of axis-aligned boxes (broadcasting (..., 3) corners)."""
    inter = np.prod(np.clip(np.minimum(maxs_a, maxs_b) - np.maximum(mins_a, mins_b), 0, None), -1)
    vol_a = np.prod(np.clip(maxs_a - mins_a, 0, None), -1)
    vol_b = np.prod(np.clip(maxs_b - mins_b, 0, None), -1)
    union = vol_a + vol_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _rate(num: float, den: float) -> float | None:
    return None if den == 0 else num / den


@dataclass(frozen=True)
class FrontendScores:
    """Counts and sums of frontend fidelity; rates are properties (None when undefined)."""

    objects: int
    """Ground-truth objects in the scene."""
    visible: int
    """Objects seen as a segment in at least one frame."""
    covered: int
    """Objects with at least one output primitive."""
    primitives: int
    """Output primitives."""
    object_primitives: int
    """Output primitives that belong to an object."""
    spurious: int
    """Output primitives that belong to no object."""
    best_iou_sum: float
    """Sum over covered objects of the best IoU of one of its primitives with its box."""
    union_iou_sum: float
    """Sum over covered objects of the IoU of the union box of its primitives with its box."""
    center_error_sum: float
    """Sum over object primitives of the distance of their centre to the object's centre."""
    max_fragments: int = 0
    """Most primitives any one object became."""

    @property
    def fragmentation(self) -> float | None:
        return _rate(self.object_primitives, self.covered)

    @property
    def coverage(self) -> float | None:
        return _rate(self.covered, self.objects)

    @property
    def visible_coverage(self) -> float | None:
        return _rate(self.covered, self.visible)

    @property
    def best_iou(self) -> float | None:
        return _rate(self.best_iou_sum, self.covered)

    @property
    def union_iou(self) -> float | None:
        return _rate(self.union_iou_sum, self.covered)

    @property
    def center_error(self) -> float | None:
        return _rate(self.center_error_sum, self.object_primitives)

    @classmethod
    def combine(cls, scores: Iterable[FrontendScores]) -> FrontendScores:
        scores = list(scores)
        sums: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            values = [getattr(s, f.name) for s in scores]
            sums[f.name] = max(values, default=0) if f.name == "max_fragments" else sum(values)
        return cls(**sums)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = dataclasses.asdict(self)
        for name in (
            "fragmentation",
            "coverage",
            "visible_coverage",
            "best_iou",
            "union_iou",
            "center_error",
        ):
            out[name] = getattr(self, name)
        return out

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> FrontendScores:
        return cls(**{f.name: obj[f.name] for f in dataclasses.fields(cls)})


def score_frontend(
    centers: np.ndarray,
    extents: np.ndarray,
    primitive_objects: np.ndarray,
    objects: Sequence[SceneObject],
    visible_object_ids: Iterable[int],
) -> FrontendScores:
    """Score primitives ((N, 3) centres and extents, (N,) object id or -1 each) against objects."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    extents = np.asarray(extents, dtype=np.float64).reshape(-1, 3)
    primitive_objects = np.asarray(primitive_objects, dtype=np.int64).reshape(-1)
    by_id = {o.id: o for o in objects}
    belongs = np.array([int(o) in by_id for o in primitive_objects], dtype=bool)
    lo, hi = centers - extents / 2, centers + extents / 2
    best_sum = union_sum = error_sum = 0.0
    covered = 0
    most = 0
    for object_id in sorted(set(primitive_objects[belongs].tolist())):
        obj = by_id[object_id]
        rows = np.flatnonzero(primitive_objects == object_id)
        most = max(most, rows.size)
        covered += 1
        o_lo, o_hi = obj.mins, obj.maxs
        best_sum += float(box_iou(lo[rows], hi[rows], o_lo, o_hi).max())
        union_sum += float(box_iou(lo[rows].min(0), hi[rows].max(0), o_lo, o_hi))
        error_sum += float(np.linalg.norm(centers[rows] - np.asarray(obj.center), axis=1).sum())
    visible = {int(v) for v in visible_object_ids if int(v) in by_id}
    return FrontendScores(
        objects=len(objects),
        visible=len(visible),
        covered=covered,
        primitives=int(primitive_objects.size),
        object_primitives=int(belongs.sum()),
        spurious=int((~belongs).sum()),
        best_iou_sum=best_sum,
        union_iou_sum=union_sum,
        center_error_sum=error_sum,
        max_fragments=most,
    )
