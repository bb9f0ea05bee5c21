"""Scenes through the whole frontend: a PrimitiveSet rendered to RGB-D, then rebuilt from it."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ashita import checks
from ashita.data import PrimitiveSet
from ashita.frontend.pipeline import (
    FrontendConfig,
    FrontendResult,
    run_frontend,
    write_frontend_output,
)
from ashita.frontend.render import (
    BoxWorld,
    PoseNoise,
    RenderConfig,
    default_intrinsics,
    look_around_trajectory,
    open_containers,
    render_sequence,
    survey_waypoints,
)


@dataclass(frozen=True)
class SurveyConfig:
    """Camera path and image size for rendering a scene: a grid of stops, a full turn at each."""

    width: int = 160
    height: int = 120
    spacing: float = 2.5
    """Distance between stops (metres)."""
    spin_frames: int = 16
    """Frames per full turn at each stop."""
    step: float = 0.5
    """Camera motion per frame between stops (metres)."""
    camera_height: float = 1.4
    pitch_deg: float = -25.0
    up_spin_frames: int = 0
    """Frames of a second turn at each stop looking up at `up_pitch_deg` (0: none)."""
    up_pitch_deg: float = 20.0
    open_containers: bool = False
    """Open the containers (a robot opening doors as it surveys): every box that encloses most of
    another box is rendered hollow without its side facing the nearest stop, so what stands in
    it (plates in a cabinet, shampoo in a shower) is seen. False: solid boxes, contents hidden."""

    def __post_init__(self) -> None:
        checks.integer("width", self.width, 8, 640)
        checks.integer("height", self.height, 8, 480)
        # below 0.1 m the grid of stops grows without bound (0 never ends)
        checks.finite("spacing", self.spacing, 0.1, checks.MAX_METRES)
        checks.integer("spin_frames", self.spin_frames, 1, 360)
        checks.finite("step", self.step, 0.01, checks.MAX_METRES)
        checks.finite("camera_height", self.camera_height, -checks.MAX_METRES, checks.MAX_METRES)
        checks.finite("pitch_deg", self.pitch_deg, -90.0, 90.0)
        checks.integer("up_spin_frames", self.up_spin_frames, 0, 360)
        checks.finite("up_pitch_deg", self.up_pitch_deg, -90.0, 90.0)


def survey_world(
    prims: PrimitiveSet,
    survey: SurveyConfig | None = None,
    *,
    contents: list[list[int]] | None = None,
) -> tuple[BoxWorld, np.ndarray, np.ndarray]:
    """The world `render_survey` draws for `prims`, its (K, 2) stops, and the (C,) indices of the
    boxes it opens (none unless `survey.open_containers`). `contents`: the `container_contents`
    of `prims`' boxes when the caller has them."""
    survey = survey or SurveyConfig()
    world = BoxWorld.from_primitives(prims)
    stops = survey_waypoints(world, spacing=survey.spacing, camera_height=survey.camera_height)
    opened = np.zeros(0, dtype=np.int64)
    if survey.open_containers:
        world, opened = open_containers(world, stops, contents=contents)
    return world, stops, opened


def render_survey(
    prims: PrimitiveSet,
    rgbd_dir: str | os.PathLike,
    *,
    survey: SurveyConfig | None = None,
    render: RenderConfig | None = None,
    pose_noise: PoseNoise | None = None,
    contents: list[list[int]] | None = None,
):
    """Render `prims` (labels required) along a survey path: a grid of stops, a full turn at each
    (with `survey.open_containers`, containers opened at the side facing their nearest stop).

    Writes the frontend's input layout (rgb/, depth/, instance/, labels.json, intrinsics.json,
    poses.txt) to `rgbd_dir` and returns the renderer's `RenderedSequence`. `contents`: as in
    `survey_world`.
    """
    survey = survey or SurveyConfig()
    world, stops, _ = survey_world(prims, survey, contents=contents)
    waypoints = np.column_stack([stops, np.full(len(stops), world.floor_z + survey.camera_height)])
    poses = look_around_trajectory(
        waypoints,
        step=survey.step,
        spin_frames=survey.spin_frames,
        pitch_deg=survey.pitch_deg,
        up_spin_frames=survey.up_spin_frames,
        up_pitch_deg=survey.up_pitch_deg,
    )
    intrinsics = default_intrinsics(survey.width, survey.height)
    return render_sequence(
        world, poses, rgbd_dir, intrinsics=intrinsics, config=render, pose_noise=pose_noise
    )


def scene_via_frontend(
    prims: PrimitiveSet,
    scene_dir: str | os.PathLike,
    *,
    config: FrontendConfig | None = None,
    survey: SurveyConfig | None = None,
    render: RenderConfig | None = None,
    pose_noise: PoseNoise | None = None,
    rgbd_dir: str | os.PathLike | None = None,
) -> FrontendResult:
    """Render `prims` (labels required) along a survey path and run the frontend on the frames.

    Writes the `ashita.scene/1` directory `scene_dir`. By default the frontend uses ground-truth
    masks and gt-text features in the space of `prims.encoder`, so the output can be compared
    with `prims` itself. `rgbd_dir` keeps the rendered frames (a temporary folder otherwise).
    """
    config = config or FrontendConfig(segmenter="gt", features="gt-text", encoder=prims.encoder)
    config = dataclasses.replace(config, name=prims.name)
    with tempfile.TemporaryDirectory(prefix="ashita-rgbd-") as tmp:
        root = Path(rgbd_dir) if rgbd_dir is not None else Path(tmp)
        render_survey(prims, root, survey=survey, render=render, pose_noise=pose_noise)
        result = run_frontend(root, config)
    write_frontend_output(result, config, scene_dir)
    return result
