"""Geometric predicates on axis-aligned boxes, with tolerances relative to object sizes.

Each predicate scores how well a head box `a` stands in a relation to landmark box(es) and returns a
log-degree in [-cap, 0]: 0 when the relation clearly holds, falling smoothly with the violation
measured in units of a tolerance that grows with the objects' sizes (a book 3 cm off a shelf's top is
"on" it; a sofa 3 cm off is too). Graded scores make relative relations ("the chair next to the
window") rank candidates: the nearer chair scores higher. Frame: metres, z up (the scene's frame).

Worked examples are in docs/grounding-relations.md. All functions take boxes as (mins, maxs) arrays of
shape (3,) or broadcastable (K, 3) and return arrays of log-degrees.
"""

from __future__ import annotations

import numpy as np

CAP = 8.0
"""Largest penalty (nats) of one relation: a landmark that is far off does not veto everything."""
BASE_TOLERANCE = 0.05
"""Absolute part of every tolerance (metres): sensor noise on box faces."""
RELATIVE_TOLERANCE = 0.15
"""Part of every tolerance that is proportional to the size of the objects involved."""


def _size(mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """Characteristic size: the largest side of a box."""
    return np.max(maxs - mins, axis=-1)


def _tol(*sizes: np.ndarray) -> np.ndarray:
    largest = np.asarray(sizes[0], dtype=np.float64)
    for size in sizes[1:]:
        largest = np.maximum(largest, size)
    return BASE_TOLERANCE + RELATIVE_TOLERANCE * largest


def _soft(violation: np.ndarray, tol: np.ndarray, cap: float = CAP) -> np.ndarray:
    """-(violation / tol)^2, capped: the log-degree of a relation violated by `violation` metres."""
    v = np.maximum(np.asarray(violation, dtype=np.float64), 0.0)
    return -np.minimum((v / tol) ** 2, cap)


def box_gap(amin, amax, bmin, bmax) -> np.ndarray:
    """Euclidean gap between boxes (0 when they touch or overlap)."""
    d = np.maximum(0.0, np.maximum(bmin - amax, amin - bmax))
    return np.linalg.norm(d, axis=-1)


def footprint_overlap(amin, amax, bmin, bmax, tol=0.0) -> np.ndarray:
    """Share of the smaller footprint (xy) that the two footprints share (b grown by `tol`)."""
    tol = np.asarray(tol)[..., None] if np.ndim(tol) else tol
    lo = np.maximum(amin[..., :2], bmin[..., :2] - tol)
    hi = np.minimum(amax[..., :2], bmax[..., :2] + tol)
    inter = np.prod(np.maximum(hi - lo, 0.0), axis=-1)
    area_a = np.prod(np.maximum(amax[..., :2] - amin[..., :2], 1e-6), axis=-1)
    area_b = np.prod(np.maximum(bmax[..., :2] - bmin[..., :2], 1e-6), axis=-1)
    return inter / np.minimum(area_a, area_b)


def on(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` rests on `b`: its bottom lies at b's top face or at a level inside b (a shelf board), and
    its footprint overlaps b's. Tolerance: 0.05 m + 15 % of a's largest side."""
    tol = _tol(_size(amin, amax))
    bottom = amin[..., 2]
    vertical = np.maximum(bmin[..., 2] - bottom, bottom - bmax[..., 2])
    overlap = footprint_overlap(amin, amax, bmin, bmax, tol)
    return _soft(vertical, tol) + np.maximum(np.log(np.clip(overlap, 1e-6, 1.0)), -CAP)


def inside(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` is in `b`: a's centre lies in b's box. Tolerance: 0.05 m + 15 % of b's largest side."""
    centre = (amin + amax) / 2
    tol = _tol(_size(bmin, bmax))
    d = np.linalg.norm(np.maximum(0.0, np.maximum(bmin - centre, centre - bmax)), axis=-1)
    return _soft(d, tol)


def above(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` is above `b`: a's bottom is not below b's top (less a tolerance) and the footprints
    overlap (a lamp over the table, a pot over the burner)."""
    tol = _tol(np.minimum(_size(amin, amax), _size(bmin, bmax)))
    vertical = bmax[..., 2] - amin[..., 2] - tol
    overlap = footprint_overlap(amin, amax, bmin, bmax, tol)
    return _soft(vertical, tol) + np.maximum(np.log(np.clip(overlap, 1e-6, 1.0)), -CAP)


def under(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` is under `b`: b is above a."""
    return above(bmin, bmax, amin, amax)


def near(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` is next to / near / by `b`: the gap between the boxes, in units of 0.05 m + 15 % of the
    larger object's largest side, plus 0.3 m (what "next to" allows between furniture)."""
    tol = 0.3 + _tol(_size(amin, amax), _size(bmin, bmax))
    return _soft(box_gap(amin, amax, bmin, bmax), tol)


def between(amin, amax, bmin, bmax, cmin, cmax) -> np.ndarray:
    """`a` is between `b` and `c`: a's centre projects inside the segment of b's and c's centres (xy)
    and lies close to it, relative to the segment's length and a's size."""
    a = ((amin + amax) / 2)[..., :2]
    b = ((bmin + bmax) / 2)[..., :2]
    c = ((cmin + cmax) / 2)[..., :2]
    seg = c - b
    length2 = np.maximum(np.sum(seg**2, axis=-1), 1e-9)
    t = np.sum((a - b) * seg, axis=-1) / length2
    closest = b + np.clip(t, 0.0, 1.0)[..., None] * seg
    lateral = np.linalg.norm(a - closest, axis=-1)
    tol = 0.25 * np.sqrt(length2) + _tol(_size(amin, amax))
    return _soft(lateral, tol)


def _view(amin, amax, bmin, bmax, viewer):
    a = ((amin + amax) / 2)[..., :2]
    b = ((bmin + bmax) / 2)[..., :2]
    direction = b - np.asarray(viewer, dtype=np.float64)[..., :2]
    norm = np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-9)
    forward = direction / norm
    left = np.stack([-forward[..., 1], forward[..., 0]], axis=-1)
    offset = a - b
    return np.sum(offset * forward, axis=-1), np.sum(offset * left, axis=-1)


def left_of(amin, amax, bmin, bmax, viewer) -> np.ndarray:
    """`a` is left of `b` as seen by a viewer at `viewer` looking at b (z up: left = forward rotated
    90 degrees counter-clockwise), and near it. The relational grounding puts the viewer at the
    previous step's object, else at the task centre."""
    _, lateral = _view(amin, amax, bmin, bmax, viewer)
    tol = _tol(_size(amin, amax), _size(bmin, bmax))
    return _soft(-lateral, tol) + near(amin, amax, bmin, bmax)


def right_of(amin, amax, bmin, bmax, viewer) -> np.ndarray:
    """`a` is right of `b` as seen from `viewer` (see `left_of`)."""
    _, lateral = _view(amin, amax, bmin, bmax, viewer)
    tol = _tol(_size(amin, amax), _size(bmin, bmax))
    return _soft(lateral, tol) + near(amin, amax, bmin, bmax)


def behind(amin, amax, bmin, bmax, viewer) -> np.ndarray:
    """`a` is behind `b` as seen from `viewer`: farther along the line of sight, and near b."""
    depth, _ = _view(amin, amax, bmin, bmax, viewer)
    tol = _tol(_size(amin, amax), _size(bmin, bmax))
    return _soft(-depth, tol) + near(amin, amax, bmin, bmax)


def in_front_of(amin, amax, bmin, bmax, viewer) -> np.ndarray:
    """`a` is in front of `b` as seen from `viewer`: nearer along the line of sight, and near b."""
    depth, _ = _view(amin, amax, bmin, bmax, viewer)
    tol = _tol(_size(amin, amax), _size(bmin, bmax))
    return _soft(depth, tol) + near(amin, amax, bmin, bmax)


def with_(amin, amax, bmin, bmax) -> np.ndarray:
    """`a` is "with b" (the shelf with the books): b rests on a or is in it."""
    return np.maximum(on(bmin, bmax, amin, amax), inside(bmin, bmax, amin, amax))


PAIR = {"on": on, "in": inside, "under": under, "above": above, "near": near, "with": with_}
"""Relations of a head and one landmark."""
VIEWED = {"left_of": left_of, "right_of": right_of, "behind": behind, "in_front_of": in_front_of}
"""Relations of a head and one landmark that need a viewer position."""


def relation_scores(
    kind: str,
    head_boxes: tuple[np.ndarray, np.ndarray],
    landmark_boxes: list[tuple[np.ndarray, np.ndarray]],
    viewer: np.ndarray | None = None,
) -> np.ndarray:
    """(K, L) log-degrees of `kind` between K head boxes and L landmark boxes ((K, L, L') for between).

    head_boxes: (mins (K, 3), maxs (K, 3)); landmark_boxes: one (mins, maxs) pair per landmark name,
    each (L_i, 3). `viewer` (3,) is needed by left_of / right_of / behind / in_front_of.
    """
    amin, amax = (np.asarray(x, dtype=np.float64)[:, None, :] for x in head_boxes)
    if kind == "between":
        (bmin, bmax), (cmin, cmax) = landmark_boxes[:2]
        return between(
            amin[:, :, None],
            amax[:, :, None],
            np.asarray(bmin)[None, :, None],
            np.asarray(bmax)[None, :, None],
            np.asarray(cmin)[None, None],
            np.asarray(cmax)[None, None],
        )
    bmin, bmax = (np.asarray(x, dtype=np.float64)[None] for x in landmark_boxes[0])
    if kind in PAIR:
        return PAIR[kind](amin, amax, bmin, bmax)
    if kind in VIEWED:
        if viewer is None:
            raise ValueError(f"relation '{kind}' needs a viewer position")
        return VIEWED[kind](amin, amax, bmin, bmax, np.asarray(viewer, dtype=np.float64))
    raise ValueError(f"unknown relation '{kind}'")
