"""The RGB-D frontend: frames -> segments -> features -> 3D observations -> associated primitives,
with a GTSAM optimisation of poses and primitive positions; the result is an `ashita.scene/1`."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from ashita.backends.embedding import DEFAULT_ENCODER
from ashita.data import PrimitiveSet, save_scene
from ashita.data.io import atomic_write_json
from ashita.errors import AshitaError
from ashita.frontend.association import AssociationConfig, Observation, PrimitiveMap
from ashita.frontend.features import (
    CLIPFeatureConfig,
    FeatureName,
    GroundTruthTextConfig,
    SegmentFeatures,
    make_features,
)
from ashita.frontend.geometry import (
    BackprojectionConfig,
    CameraStats,
    invert_pose,
    segment_cloud,
)
from ashita.frontend.keypoints import (
    KeypointMatcher,
    KeypointName,
    LightGlueConfig,
    ORBConfig,
    make_matcher,
)
from ashita.frontend.merging import MergeConfig, merge_fragments
from ashita.frontend.optimise import OptimisationConfig, optimise_poses_and_points
from ashita.frontend.segment import (
    GraphSegmenterConfig,
    SAMConfig,
    SegmenterName,
    SegmentFilterConfig,
    majority_instance,
    make_segmenter,
)
from ashita.frontend.sequence import RGBDFrame, RGBDSequence, load_sequence

_SEGMENTERS = ("gt", "graph", "sam")
_FEATURES = ("gt-text", "clip")
_KEYPOINTS = ("orb", "lightglue", "none")


@dataclass(frozen=True)
class FrontendConfig:
    """Everything the frontend run depends on (written next to its output)."""

    segmenter: SegmenterName = "graph"
    """gt (instance masks), graph (Felzenszwalb + depth edges, no weights) or sam (checkpoint)."""
    features: FeatureName = "gt-text"
    """gt-text (ground-truth label text embedding + noise) or clip (open_clip image crops)."""
    encoder: str = DEFAULT_ENCODER
    """Text encoder spec whose space the features live in (open_clip:MODEL for clip)."""
    keypoints: KeypointName = "orb"
    """Visual term of the association score: orb, lightglue or none."""
    min_observations: int = 2
    """Primitives seen in fewer frames are left out of the scene (spurious segments)."""
    frame_stride: int = 1
    """Use every n-th frame."""
    name: str = "scene"
    """Name recorded in scene.json."""
    filters: SegmentFilterConfig = SegmentFilterConfig()
    graph: GraphSegmenterConfig = GraphSegmenterConfig()
    sam: SAMConfig = SAMConfig()
    gt_text: GroundTruthTextConfig = GroundTruthTextConfig()
    clip: CLIPFeatureConfig = CLIPFeatureConfig()
    orb: ORBConfig = ORBConfig()
    lightglue: LightGlueConfig = LightGlueConfig()
    backprojection: BackprojectionConfig = BackprojectionConfig()
    association: AssociationConfig = AssociationConfig()
    merging: MergeConfig = MergeConfig()
    """Merging of fragment primitives across views (boxes, features, co-visibility)."""
    optimisation: OptimisationConfig = OptimisationConfig()

    def __post_init__(self) -> None:
        for value, known, what in (
            (self.segmenter, _SEGMENTERS, "segmenter"),
            (self.features, _FEATURES, "features"),
            (self.keypoints, _KEYPOINTS, "keypoints"),
        ):
            if value not in known:
                raise AshitaError(f"unknown {what} '{value}' (known: {', '.join(known)})")
        if self.frame_stride < 1 or self.min_observations < 1:
            raise AshitaError("frame_stride and min_observations must be at least 1")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class FrontendResult:
    """The primitives and what is needed to evaluate how they were built."""

    primitives: PrimitiveSet
    input_poses: np.ndarray
    """(F, 4, 4) the trajectory of the used frames, as read."""
    estimated_poses: np.ndarray
    """(F, 4, 4) poses after optimisation (the input poses when not optimised)."""
    frame_indices: np.ndarray
    """(F,) sequence index of each used frame."""
    centers_before_optimisation: np.ndarray
    """(N, 3) box centres of the output primitives before the final optimisation."""
    observation_frames: np.ndarray
    """(K,) used-frame position of each kept observation."""
    observation_primitives: np.ndarray
    """(K,) row in `primitives` each observation was merged into (-1: primitive dropped)."""
    observation_instances: np.ndarray
    """(K,) ground-truth majority instance of each observation's segment (-1 unknown)."""
    primitive_instances: np.ndarray
    """(N,) majority ground-truth instance of the observations of each primitive (-1 unknown)."""
    stats: dict[str, Any] = field(default_factory=dict)

    def association_accuracy(self, *, include_dropped: bool = False) -> float:
        """Share of observations whose ground-truth instance is the majority instance of the
        primitive they were merged into (observations without ground truth are skipped)."""
        known = self.observation_instances > 0
        if not include_dropped:
            known &= self.observation_primitives >= 0
        if not known.any():
            return float("nan")
        rows = self.observation_primitives[known]
        majority = np.where(rows >= 0, self.primitive_instances[np.maximum(rows, 0)], -2)
        return float(np.mean(majority == self.observation_instances[known]))


class Frontend:
    """Builds primitives frame by frame; `finish` optimises and returns the result."""

    def __init__(
        self,
        sequence: RGBDSequence,
        config: FrontendConfig | None = None,
        *,
        features: SegmentFeatures | None = None,
        matcher: KeypointMatcher | None = None,
    ):
        self.sequence = sequence
        self.config = config = config or FrontendConfig()
        filters = config.filters
        graph = dataclasses.replace(config.graph, filters=filters)
        sam = dataclasses.replace(config.sam, filters=filters)
        self.segmenter = make_segmenter(config.segmenter, graph=graph, sam=sam, filters=filters)
        self.features = features or make_features(
            config.features,
            encoder=config.encoder,
            labels=sequence.labels,
            gt_text=config.gt_text,
            clip=config.clip,
        )
        self.matcher = (
            matcher
            if matcher is not None
            else make_matcher(config.keypoints, orb=config.orb, lightglue=config.lightglue)
        )
        self.map = PrimitiveMap(config.association, self.matcher)
        self.frame_indices = np.arange(0, len(sequence), config.frame_stride)
        self.input_poses = sequence.poses[self.frame_indices]
        self.poses = self.input_poses.copy()
        self._done = 0
        self._optimised_upto = 0
        self._counts = {"segments": 0, "no_feature": 0, "no_depth": 0, "merged": 0}
        self._optimisation_runs: list[dict[str, float]] = []

    def __len__(self) -> int:
        return int(self.frame_indices.size)

    def step(self) -> None:
        """Process the next used frame."""
        position = self._done
        frame = self.sequence.frame(int(self.frame_indices[position]))
        if position > 0:
            # Carry the latest correction forward: new frames follow the optimised trajectory.
            previous = self.input_poses[position - 1]
            self.poses[position] = self.poses[position - 1] @ invert_pose(previous) @ frame.pose
        observations = self._observe(frame, position, self.poses[position])
        self.map.add_frame(observations)
        self._done += 1
        merge_every = self.config.merging.every
        if merge_every > 0 and self._done % merge_every == 0:
            self._counts["merged"] += merge_fragments(self.map, self.config.merging)
        every = self.config.optimisation.every
        if self.config.optimisation.enabled and every > 0 and self._done % every == 0:
            self._optimise()

    def _observe(self, frame: RGBDFrame, position: int, pose: np.ndarray) -> list[Observation]:
        segments = self.segmenter.segment(frame)
        k = int(segments.max())
        self._counts["segments"] += k
        if k == 0:
            return []
        features, ok = self.features.extract(frame, segments)
        if frame.instance is not None:
            instances, _ = majority_instance(segments, frame.instance)
        else:
            instances = np.full(k, -1, dtype=np.int64)
        keypoints = self.matcher.detect(frame.color) if self.matcher is not None else None
        keypoints_by_label = keypoints.by_label(segments, k) if keypoints is not None else None
        intr = self.sequence.intrinsics
        observations = []
        # One bounding window per segment: masks are built inside it, never over the full frame.
        windows = ndimage.find_objects(segments, max_label=k)
        for label in range(1, k + 1):
            if not ok[label - 1]:
                self._counts["no_feature"] += 1
                continue
            window = windows[label - 1]
            if window is None:
                self._counts["no_depth"] += 1
                continue
            cloud = segment_cloud(
                frame.depth,
                segments[window] == label,
                (intr.fx, intr.fy, intr.cx, intr.cy),
                pose,
                self.config.backprojection,
                window=window,
            )
            if cloud is None:
                self._counts["no_depth"] += 1
                continue
            stats = CameraStats.of(
                cloud.points_camera, self.config.backprojection.surface_thickness
            )
            mins, maxs, point_sum, point_sq_sum = stats.in_world(pose)
            observations.append(
                Observation(
                    frame=position,
                    centroid_camera=cloud.centroid_camera,
                    centroid_world=cloud.centroid_world,
                    mins=mins,
                    maxs=maxs,
                    n_points=stats.n_points,
                    point_sum=point_sum,
                    point_sq_sum=point_sq_sum,
                    spread=cloud.spread,
                    camera_stats=stats,
                    truncated=cloud.truncated,
                    feature=features[label - 1].astype(np.float64),
                    keypoints=keypoints_by_label[label - 1]
                    if keypoints_by_label is not None
                    else None,
                    gt_instance=int(instances[label - 1]),
                )
            )
        return observations

    def _optimise(self) -> None:
        """Optimise all frames so far on the landmark primitives' observations, then re-place
        every primitive's observations with the optimised poses."""
        done = self._done
        cfg = self.config.optimisation
        prims = self.map.primitives
        clip = self.config.association.box_std_clip
        # Landmarks: primitives small enough that the centroid of a view does not move with the
        # viewpoint. A partial view of a bed or one face of a wardrobe would pull the trajectory.
        sizes = np.array([np.max(p.box(clip)[1] - p.box(clip)[0]) for p in prims]).reshape(-1)
        landmark = (
            sizes <= cfg.max_landmark_extent
            if cfg.max_landmark_extent > 0
            else np.ones(len(prims), bool)
        )
        obs = [
            o
            for o in self.map.observations
            if o.frame < done
            and o.primitive >= 0
            and landmark[o.primitive]
            and (cfg.landmark_truncated or not o.truncated)
        ]
        if not obs or not prims:
            return
        used = sorted({o.primitive for o in obs})
        point_of = {j: k for k, j in enumerate(used)}
        result = optimise_poses_and_points(
            trajectory=self.input_poses[:done],
            initial_poses=self.poses[:done],
            initial_points=np.stack([prims[j].centroid for j in used]),
            observation_frames=np.array([o.frame for o in obs]),
            observation_points=np.array([point_of[o.primitive] for o in obs]),
            observation_centroids=np.stack([o.centroid_camera for o in obs]),
            observation_spreads=np.array([o.spread for o in obs]),
            observation_truncated=np.array([o.truncated for o in obs]),
            config=cfg,
            observation_sizes=sizes[[o.primitive for o in obs]],
        )
        self.poses[:done] = result.poses
        points = dict(zip(used, result.points, strict=True))
        for j, prim in enumerate(prims):
            # Re-place the observations with the optimised poses; a landmark then moves onto its
            # optimised position.
            prim.rebuild(self.map.observations, self.poses)
            if j in points:
                prim.shift(points[j] - prim.centroid)
        self._optimised_upto = done
        self._optimisation_runs.append(
            {
                "frames": done,
                "initial_error": result.initial_error,
                "final_error": result.final_error,
                "iterations": result.iterations,
            }
        )

    def finish(self) -> FrontendResult:
        """Merge fragments, optimise (if enabled), merge again on the corrected poses and collect
        the primitives seen often enough."""
        self._counts["merged"] += merge_fragments(self.map, self.config.merging)
        if self.config.optimisation.enabled and self._optimised_upto < self._done:
            self._optimise()
            self._counts["merged"] += merge_fragments(self.map, self.config.merging)
        return self._result(self._centers_with(self.input_poses))

    def _centers_with(self, poses: np.ndarray) -> np.ndarray:
        """(M, 3) robust box centres of the current primitives with their observations placed by
        `poses` (the input trajectory: the centres before any optimisation)."""
        clip = self.config.association.box_std_clip
        centers = []
        for prim in self.map.primitives:
            placed = dataclasses.replace(prim)
            placed.rebuild(self.map.observations, poses)
            centers.append(sum(placed.box(clip)) / 2)
        return np.array(centers).reshape(-1, 3)

    def _result(self, centers_before: np.ndarray) -> FrontendResult:
        cfg = self.config
        prims = self.map.primitives
        seen = np.array(
            [len({self.map.observations[i].frame for i in p.observations}) for p in prims]
        )
        keep = np.flatnonzero(seen >= cfg.min_observations) if prims else np.zeros(0, np.int64)
        row_of = np.full(len(prims), -1, dtype=np.int64)
        row_of[keep] = np.arange(keep.size)
        boxes = [prims[j].box(cfg.association.box_std_clip) for j in keep]
        mins = np.array([b[0] for b in boxes]).reshape(-1, 3)
        maxs = np.array([b[1] for b in boxes]).reshape(-1, 3)
        majority = np.array(
            [prims[j].instance_votes.most_common(1)[0][0] for j in keep], dtype=np.int64
        )
        labels_map = self.sequence.labels
        labels = None
        if labels_map and self.sequence.has_instances:
            labels = tuple(labels_map.get(int(i)) for i in majority)
            if all(lab is None for lab in labels):
                labels = None
        features = np.array([prims[j].feature for j in keep], dtype=np.float32)
        if keep.size == 0:
            raise AshitaError(
                f"{self.sequence.root}: no primitive was observed in {cfg.min_observations} frame(s); "
                "check depth, the segmenter and the trajectory"
            )
        primitives = PrimitiveSet(
            ids=np.arange(keep.size, dtype=np.int64),
            centers=(mins + maxs) / 2,
            extents=maxs - mins,
            features=features,
            encoder=self.features.spec,
            name=cfg.name,
            labels=labels,
        )
        obs = self.map.observations
        stats = {
            "frames": int(self._done),
            "segments": self._counts["segments"],
            "segments_without_feature": self._counts["no_feature"],
            "segments_without_depth": self._counts["no_depth"],
            "observations": len(obs),
            "primitives_merged": self._counts["merged"],
            "primitives_built": len(prims),
            "primitives_kept": int(keep.size),
            "optimisation": self._optimisation_runs,
        }
        return FrontendResult(
            primitives=primitives,
            input_poses=self.input_poses,
            estimated_poses=self.poses.copy(),
            frame_indices=self.frame_indices,
            centers_before_optimisation=centers_before[keep] if keep.size else np.zeros((0, 3)),
            observation_frames=np.array([o.frame for o in obs], dtype=np.int64),
            observation_primitives=row_of[np.array([o.primitive for o in obs], dtype=np.int64)]
            if obs
            else np.zeros(0, np.int64),
            observation_instances=np.array([o.gt_instance for o in obs], dtype=np.int64),
            primitive_instances=majority,
            stats=stats,
        )


def run_frontend(
    sequence: RGBDSequence | str | os.PathLike,
    config: FrontendConfig | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
    features: SegmentFeatures | None = None,
    matcher: KeypointMatcher | None = None,
) -> FrontendResult:
    """Run the whole frontend on an RGB-D directory (or an opened sequence)."""
    if not isinstance(sequence, RGBDSequence):
        sequence = load_sequence(sequence)
    frontend = Frontend(sequence, config, features=features, matcher=matcher)
    start = time.perf_counter()
    for k in range(len(frontend)):
        frontend.step()
        if progress is not None:
            progress(k + 1, len(frontend))
    result = frontend.finish()
    seconds = time.perf_counter() - start
    result.stats["seconds"] = round(seconds, 3)
    result.stats["frames_per_second"] = round(len(frontend) / max(seconds, 1e-9), 3)
    return result


def write_frontend_output(
    result: FrontendResult, config: FrontendConfig, out_dir: str | os.PathLike
) -> None:
    """Write the scene (`ashita.scene/1`), the resolved config and the run statistics."""
    out = Path(out_dir)
    save_scene(result.primitives, out)
    atomic_write_json(out / "frontend_config.json", config.to_json())
    stats = dict(result.stats)
    if (result.observation_instances > 0).any():
        stats["association_accuracy"] = result.association_accuracy()
    atomic_write_json(out / "frontend_stats.json", stats)
