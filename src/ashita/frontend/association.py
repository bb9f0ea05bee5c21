"""Association of a frame's segment observations to the growing set of 3D primitives.

Score of new observation i and existing primitive j (docs/method.md, section 2):
    s(i, j) = w_text * cos(f_i, f_j) + w_visual * sum of keypoint-match scores
between the keypoints inside i's segment and those stored for j from its last observations.
An optional penalty `w_distance` per metre between i's centroid and j's box (0 inside the box; the
centroid distance with `distance_to_box` off) breaks ties between look-alikes (off with
w_distance = 0). Candidates are the primitives whose centroid lies within `candidate_radius` of i's
centroid, and those whose box (grown by `candidate_box_margin`) holds i's centroid: a partial view of
a big object (one end of a sofa) has its centroid far from the object's but inside its box.
A Hungarian assignment maximises the total score, pairs below `min_score` are not matched, and
unmatched observations start new primitives. Fragments that this frame-to-frame step leaves apart
are merged by `ashita.frontend.merging`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from ashita.frontend.geometry import CameraStats
from ashita.frontend.keypoints import KeypointMatcher, Keypoints


@dataclass(frozen=True)
class AssociationConfig:
    """Weights and gates of the association score."""

    w_text: float = 1.0
    """Weight of the feature cosine."""
    w_visual: float = 0.02
    """Weight of the summed keypoint-match scores (each in (0, 1])."""
    w_distance: float = 1.0
    """Penalty per metre between the observation's centroid and the primitive's box (or centroid,
    see `distance_to_box`): a tie-breaker beyond the score of docs/method.md, section 2, for
    look-alike neighbours (two chairs with the same label); 0 gives exactly that score."""
    distance_to_box: bool = True
    """Measure the penalty's distance to the primitive's robust box (0 inside it) rather than to
    its centroid, so that views of different ends of one big object are not penalised."""
    min_score: float = 0.75
    """Smallest score accepted as a match."""
    candidate_radius: float = 1.0
    """Primitives whose centroid is this close (metres) are candidates."""
    candidate_box_margin: float = 0.1
    """Primitives whose robust box grown by this margin (metres) holds the observation's centroid
    are candidates too (negative: off)."""
    keypoint_memory: int = 2
    """A primitive keeps the keypoints of this many of its latest observations."""
    max_stored_keypoints: int = 400
    """Cap on the keypoints a primitive keeps."""
    box_std_clip: float = 3.0
    """The box (union of observation boxes) is clipped to centroid +- this many point standard
    deviations per axis, which keeps a stray observation from inflating it (0 = no clipping)."""


@dataclass(eq=False)
class Observation:
    """One segment of one frame, back-projected."""

    frame: int
    centroid_camera: np.ndarray
    centroid_world: np.ndarray
    mins: np.ndarray
    maxs: np.ndarray
    n_points: int
    point_sum: np.ndarray
    point_sq_sum: np.ndarray
    spread: float
    feature: np.ndarray
    keypoints: Keypoints | None
    camera_stats: CameraStats
    """The points in the camera frame, to re-place the observation after pose optimisation."""
    truncated: bool = False
    """The segment touches the image border."""
    gt_instance: int = -1
    """Majority ground-truth instance of the segment (-1 when unknown), for evaluation only."""
    primitive: int = -1


@dataclass(eq=False)
class Primitive:
    """A 3D primitive being built (mutable during the frontend run)."""

    id: int
    feature_sum: np.ndarray
    mins: np.ndarray
    maxs: np.ndarray
    n_points: int
    point_sum: np.ndarray
    point_sq_sum: np.ndarray
    keypoints: list[Keypoints] = field(default_factory=list)
    observations: list[int] = field(default_factory=list)
    instance_votes: Counter = field(default_factory=Counter)

    @property
    def centroid(self) -> np.ndarray:
        return self.point_sum / self.n_points

    @property
    def feature(self) -> np.ndarray:
        return self.feature_sum / max(np.linalg.norm(self.feature_sum), 1e-30)

    def point_std(self) -> np.ndarray:
        mean = self.centroid
        return np.sqrt(np.maximum(self.point_sq_sum / self.n_points - mean**2, 0.0))

    def stored_keypoints(self) -> Keypoints | None:
        return Keypoints.concatenate(self.keypoints) if self.keypoints else None

    def box(self, std_clip: float) -> tuple[np.ndarray, np.ndarray]:
        """(mins, maxs) of the robust box."""
        if std_clip <= 0:
            return self.mins, self.maxs
        spread = std_clip * self.point_std()
        lo = np.maximum(self.mins, self.centroid - spread)
        hi = np.minimum(self.maxs, self.centroid + spread)
        return np.minimum(lo, hi), np.maximum(lo, hi)

    def rebuild(self, observations: list[Observation], poses: np.ndarray) -> None:
        """Recompute box and point statistics from the observations placed with new poses."""
        placed = [
            observations[i].camera_stats.in_world(poses[observations[i].frame])
            for i in self.observations
        ]
        self.mins = np.min([p[0] for p in placed], axis=0)
        self.maxs = np.max([p[1] for p in placed], axis=0)
        self.point_sum = np.sum([p[2] for p in placed], axis=0)
        self.point_sq_sum = np.sum([p[3] for p in placed], axis=0)

    def shift(self, delta: np.ndarray) -> None:
        """Move the primitive (box and point statistics) by `delta`."""
        old = self.centroid
        self.mins = self.mins + delta
        self.maxs = self.maxs + delta
        new = old + delta
        self.point_sq_sum = self.point_sq_sum + self.n_points * (new**2 - old**2)
        self.point_sum = self.point_sum + self.n_points * delta


class PrimitiveMap:
    """All primitives and observations of a run."""

    def __init__(self, config: AssociationConfig, matcher: KeypointMatcher | None):
        self.config = config
        self.matcher = matcher
        self.primitives: list[Primitive] = []
        self.observations: list[Observation] = []

    def score_matrix(self, new: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
        """(N, M) scores of new observations against all primitives, and (N, M) bool candidates."""
        cfg = self.config
        n, m = len(new), len(self.primitives)
        scores = np.zeros((n, m))
        candidate = np.zeros((n, m), dtype=bool)
        if n == 0 or m == 0:
            return scores, candidate
        centroids = np.stack([p.centroid for p in self.primitives])
        new_centroids = np.stack([o.centroid_world for o in new])
        tree = cKDTree(centroids)
        for i, obs in enumerate(new):
            candidate[i, tree.query_ball_point(obs.centroid_world, cfg.candidate_radius)] = True
        if cfg.candidate_box_margin >= 0 or cfg.distance_to_box:
            boxes = [p.box(cfg.box_std_clip) for p in self.primitives]
            lo = np.array([b[0] for b in boxes])
            hi = np.array([b[1] for b in boxes])
        if cfg.candidate_box_margin >= 0:
            margin = cfg.candidate_box_margin
            candidate |= np.all(
                (new_centroids[:, None] >= lo[None] - margin)
                & (new_centroids[:, None] <= hi[None] + margin),
                axis=2,
            )
        rows, cols = np.nonzero(candidate)
        new_features = np.stack([o.feature for o in new])
        features = np.stack([p.feature for p in self.primitives])
        scores[rows, cols] = cfg.w_text * np.einsum("kd,kd->k", new_features[rows], features[cols])
        if cfg.w_distance:
            if cfg.distance_to_box:
                points = new_centroids[rows]
                outside = np.maximum(lo[cols] - points, 0.0) + np.maximum(points - hi[cols], 0.0)
                gaps = np.linalg.norm(outside, axis=1)
            else:
                gaps = np.linalg.norm(new_centroids[rows] - centroids[cols], axis=1)
            scores[rows, cols] -= cfg.w_distance * gaps
        if self.matcher is not None and cfg.w_visual != 0:
            stored = {j: self.primitives[j].stored_keypoints() for j in np.unique(cols)}
            for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
                mine, theirs = new[i].keypoints, stored[j]
                if mine is not None and theirs is not None and len(mine) and len(theirs):
                    scores[i, j] += cfg.w_visual * self.matcher.match_scores(mine, theirs).sum()
        return scores, candidate

    def associate(self, new: list[Observation]) -> np.ndarray:
        """Hungarian assignment of a frame's observations; (N,) primitive index or -1 (new)."""
        scores, candidate = self.score_matrix(new)
        assignment = np.full(len(new), -1, dtype=np.int64)
        valid = candidate & (scores >= self.config.min_score)
        if not valid.any():
            return assignment
        cols = np.flatnonzero(valid.any(axis=0))
        rows = np.flatnonzero(valid.any(axis=1))
        sub_valid = valid[np.ix_(rows, cols)]
        # Invalid pairs get a cost no valid assignment can prefer.
        big = 1.0 + np.abs(scores).max() * (len(rows) + 1)
        cost = np.where(sub_valid, -scores[np.ix_(rows, cols)], big)
        r, c = linear_sum_assignment(cost)
        keep = sub_valid[r, c]
        assignment[rows[r[keep]]] = cols[c[keep]]
        return assignment

    def add_frame(self, new: list[Observation]) -> np.ndarray:
        """Associate and merge one frame's observations; (N,) primitive index of each."""
        assignment = self.associate(new)
        for obs, j in zip(new, assignment, strict=True):
            if j < 0:
                self._start(obs)
            else:
                self._merge(self.primitives[int(j)], obs)
        return np.array([o.primitive for o in new], dtype=np.int64)

    def _start(self, obs: Observation) -> None:
        prim = Primitive(
            id=len(self.primitives),
            feature_sum=np.zeros_like(obs.feature, dtype=np.float64),
            mins=obs.mins.copy(),
            maxs=obs.maxs.copy(),
            n_points=0,
            point_sum=np.zeros(3),
            point_sq_sum=np.zeros(3),
        )
        self.primitives.append(prim)
        self._merge(prim, obs)

    def _merge(self, prim: Primitive, obs: Observation) -> None:
        # Running mean of unit features: the normalised sum is the renormalised mean.
        prim.feature_sum = prim.feature_sum + obs.feature / max(np.linalg.norm(obs.feature), 1e-30)
        prim.mins = np.minimum(prim.mins, obs.mins)
        prim.maxs = np.maximum(prim.maxs, obs.maxs)
        prim.n_points += obs.n_points
        prim.point_sum = prim.point_sum + obs.point_sum
        prim.point_sq_sum = prim.point_sq_sum + obs.point_sq_sum
        if obs.keypoints is not None and len(obs.keypoints):
            kept = obs.keypoints
            if len(kept) > self.config.max_stored_keypoints:
                kept = kept.select(np.arange(self.config.max_stored_keypoints))
            prim.keypoints = (prim.keypoints + [kept])[-self.config.keypoint_memory :]
        obs.primitive = prim.id
        prim.observations.append(len(self.observations))
        prim.instance_votes[obs.gt_instance] += 1
        self.observations.append(obs)
