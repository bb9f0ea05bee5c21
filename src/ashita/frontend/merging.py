"""Fragment merging: primitives of one object built from different views become one primitive.

Frame-to-frame association only compares a new segment with the primitives near it; an object seen
from several stops (a car from its front and from its back, a sofa from two rooms) easily ends up as
several primitives whose views never met. As in Hydra's and Clio's map merging, a merge pass
looks at all pairs of primitives and merges a pair when

  - their robust boxes (grown by `pad` on every side) overlap: the intersection volume is at least
    `min_overlap` of the smaller box's volume;
  - their features agree: cosine of the mean features at least `min_cosine`;
  - they are not co-visible as different segments: two primitives observed in the same frame by
    two segments are two things (the segmenter told them apart), unless they share at most
    `max_shared_frames` frames.

Pairs are merged greedily by descending overlap x cosine with a union-find whose co-visibility test
is on whole groups (so A+B+C never holds two segments of one frame), and the pass repeats on the
merged boxes until nothing changes (boxes grow as fragments join, so chains merge).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from ashita import checks
from ashita.frontend.association import Primitive, PrimitiveMap


@dataclass(frozen=True)
class MergeConfig:
    """When two primitives are fragments of one object."""

    enabled: bool = True
    every: int = 25
    """Run a merge pass every this many frames (0: only at the end); always once at the end."""
    pad: float = 0.05
    """Boxes are grown by this many metres on every side before the overlap test (thin boxes of
    one visible face still overlap the box of the object behind them)."""
    min_overlap: float = 0.25
    """Smallest intersection volume, as a share of the smaller padded box, to merge."""
    min_cosine: float = 0.85
    """Smallest cosine between the two primitives' features to merge."""
    max_shared_frames: int = 0
    """Primitives observed together in more frames than this are kept apart (co-visibility)."""
    max_passes: int = 8
    """Merge passes per call (each pass uses the boxes the previous one produced)."""

    def __post_init__(self) -> None:
        checks.integer("every", self.every, 0)
        checks.finite("pad", self.pad, 0.0, checks.MAX_METRES)
        checks.unit_interval("min_overlap", self.min_overlap)
        checks.finite("min_cosine", self.min_cosine, -1.0, 1.0)
        checks.integer("max_shared_frames", self.max_shared_frames, 0)
        checks.integer("max_passes", self.max_passes, 1, 1000)


def _boxes(prims: list[Primitive], std_clip: float, pad: float) -> tuple[np.ndarray, np.ndarray]:
    boxes = [p.box(std_clip) for p in prims]
    lo = np.array([b[0] for b in boxes]).reshape(-1, 3) - pad
    hi = np.array([b[1] for b in boxes]).reshape(-1, 3) + pad
    return lo, hi


def overlap_pairs(
    lo: np.ndarray, hi: np.ndarray, min_overlap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i < j) of boxes whose intersection is at least `min_overlap` of the smaller one:
    (rows, cols, overlap). Candidates come from a sweep along x, so memory stays linear in the
    number of overlapping pairs."""
    n = lo.shape[0]
    if n < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    volume = np.prod(hi - lo, axis=1)
    order = np.argsort(lo[:, 0], kind="stable")
    sorted_lo = lo[order, 0]
    rows, cols = [], []
    # For box k (in x order) the boxes that can overlap it start before its x end.
    ends = np.searchsorted(sorted_lo, hi[order, 0], side="right")
    for k in range(n):
        later = order[k + 1 : ends[k]]
        if later.size:
            rows.append(np.full(later.size, order[k]))
            cols.append(later)
    if not rows:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    i = np.concatenate(rows)
    j = np.concatenate(cols)
    inter = np.prod(np.clip(np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j]), 0.0, None), axis=1)
    share = inter / np.maximum(np.minimum(volume[i], volume[j]), 1e-12)
    keep = share >= min_overlap
    i, j, share = i[keep], j[keep], share[keep]
    swap = i > j
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    return i.astype(np.int64), j.astype(np.int64), share


def merge_fragments(pmap: PrimitiveMap, config: MergeConfig) -> int:
    """Merge fragment primitives of `pmap` in place; returns how many primitives were merged away."""
    if not config.enabled:
        return 0
    total = 0
    for _ in range(config.max_passes):
        merged = _merge_pass(pmap, config)
        total += merged
        if merged == 0:
            break
    return total


def _merge_pass(pmap: PrimitiveMap, config: MergeConfig) -> int:
    prims = pmap.primitives
    n = len(prims)
    if n < 2:
        return 0
    lo, hi = _boxes(prims, pmap.config.box_std_clip, config.pad)
    i, j, share = overlap_pairs(lo, hi, config.min_overlap)
    if i.size == 0:
        return 0
    features = np.stack([p.feature for p in prims])
    cosine = np.einsum("kd,kd->k", features[i], features[j])
    keep = cosine >= config.min_cosine
    i, j, score = i[keep], j[keep], (share * cosine)[keep]
    if i.size == 0:
        return 0
    frames = [Counter(pmap.observations[o].frame for o in p.observations) for p in prims]
    parent = list(range(n))
    group_frames = {k: set(frames[k]) for k in range(n)}

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    merged = 0
    # Best pairs first; ties in a stable order (by the pair's indices).
    for k in np.lexsort((j, i, -score)):
        a, b = find(int(i[k])), find(int(j[k]))
        if a == b:
            continue
        if len(group_frames[a] & group_frames[b]) > config.max_shared_frames:
            continue
        a, b = min(a, b), max(a, b)
        parent[b] = a
        group_frames[a] |= group_frames.pop(b)
        merged += 1
    if merged:
        _rebuild(pmap, [find(k) for k in range(n)])
    return merged


def _rebuild(pmap: PrimitiveMap, root: list[int]) -> None:
    """Replace the primitives by one per group (ordered by their first member), remapping the
    observations."""
    prims = pmap.primitives
    roots = sorted(set(root))
    new_id = {r: k for k, r in enumerate(roots)}
    groups: dict[int, list[Primitive]] = {r: [] for r in roots}
    for k, r in enumerate(root):
        groups[r].append(prims[k])
    memory = pmap.config.keypoint_memory
    rebuilt = []
    for r in roots:
        members = groups[r]
        observations = sorted(o for p in members for o in p.observations)
        votes: Counter = Counter()
        for p in members:
            votes.update(p.instance_votes)
        # Keep the keypoints of the latest observations of the group.
        latest = sorted(members, key=lambda p: max(p.observations))
        keypoints = [kp for p in latest for kp in p.keypoints][-memory:] if memory > 0 else []
        prim = Primitive(
            id=new_id[r],
            feature_sum=np.sum([p.feature_sum for p in members], axis=0),
            mins=np.min([p.mins for p in members], axis=0),
            maxs=np.max([p.maxs for p in members], axis=0),
            n_points=int(sum(p.n_points for p in members)),
            point_sum=np.sum([p.point_sum for p in members], axis=0),
            point_sq_sum=np.sum([p.point_sq_sum for p in members], axis=0),
            keypoints=keypoints,
            observations=observations,
            instance_votes=votes,
        )
        rebuilt.append(prim)
        for o in observations:
            pmap.observations[o].primitive = prim.id
    pmap.primitives[:] = rebuilt
