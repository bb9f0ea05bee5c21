"""Joint optimisation of camera poses and primitive positions in a GTSAM factor graph.

Variables: one Pose3 per frame (camera-to-world) and one Point3 per landmark primitive (see
`OptimisationConfig.max_landmark_extent`). Factors: a prior on
each pose from the input trajectory (the first one tight, to fix the gauge), BetweenFactorPose3 on
consecutive poses with the trajectory's relative motion (odometry), and one CustomFactor per
observation: the primitive's position seen in the camera frame, `pose.transformTo(point)`, against
the centroid of the observed segment, with a Huber kernel. Solved by Levenberg-Marquardt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ashita.errors import BackendError


@dataclass(frozen=True)
class OptimisationConfig:
    """Noise model and schedule of the pose/primitive factor graph."""

    enabled: bool = True
    every: int = 0
    """Optimise every this many frames (later frames then start from the corrected pose);
    0 = once, at the end."""
    anchor_sigma_translation: float = 1e-3
    """Prior on the first pose (metres): fixes the gauge."""
    anchor_sigma_rotation_deg: float = 0.05
    prior_sigma_translation: float = 1.0
    """Prior of every other pose around its input value (metres): the trajectory drifts."""
    prior_sigma_rotation_deg: float = 10.0
    odometry_sigma_translation: float = 0.02
    """Noise of the frame-to-frame motion of the input trajectory (metres)."""
    odometry_sigma_rotation_deg: float = 0.5
    observation_sigma: float = 0.05
    """Base noise of an observed primitive centroid (metres, per axis)."""
    observation_sigma_spread: float = 0.1
    """Extra noise per metre of the segment's RMS spread: a partial view of a big object moves
    its centroid more."""
    observation_sigma_size: float = 0.5
    """Extra noise per metre of the landmark's largest box side: the centroid of the visible
    surface moves with the viewpoint by up to half the object's depth."""
    truncated_sigma_factor: float = 2.0
    """Noise multiplier for segments cut by the image border (their centroid is biased)."""
    max_landmark_extent: float = 1.2
    """Only primitives whose box's largest side is at most this (metres) enter the graph as
    landmarks (0: all): the centroid of a partial or one-sided view of a bigger object moves with
    the viewpoint, and treating it as a fixed point bends an exact trajectory."""
    landmark_truncated: bool = False
    """Also use segments cut by the image border as landmark observations."""
    huber: float = 1.345
    """Huber threshold (in sigmas) on observation residuals; wrong associations get less pull."""
    max_iterations: int = 100


@dataclass(frozen=True, eq=False)
class OptimisationResult:
    poses: np.ndarray
    """(N, 4, 4) optimised camera-to-world poses."""
    points: np.ndarray
    """(M, 3) optimised primitive positions."""
    initial_error: float
    final_error: float
    iterations: int


def _gtsam():
    try:
        import gtsam
    except ImportError as exc:
        raise BackendError(
            "pose optimisation needs GTSAM: pip install 'ashita[frontend]' (or pip install gtsam); "
            "or run with --no-optimise"
        ) from exc
    return gtsam


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def optimise_poses_and_points(
    trajectory: np.ndarray,
    initial_poses: np.ndarray,
    initial_points: np.ndarray,
    observation_frames: np.ndarray,
    observation_points: np.ndarray,
    observation_centroids: np.ndarray,
    observation_spreads: np.ndarray,
    observation_truncated: np.ndarray,
    config: OptimisationConfig,
    observation_sizes: np.ndarray | None = None,
) -> OptimisationResult:
    """Optimise poses and primitive positions.

    trajectory: (N, 4, 4) input poses (priors and odometry); initial_poses: (N, 4, 4) start values;
    initial_points: (M, 3); observation_*: per observation the frame index (K,), the primitive
    index (K,), the segment centroid in the camera frame (K, 3), the segment's spread (K,) and
    whether it touched the image border (K,); `observation_sizes` (K,): the largest box side of
    the observed primitive (metres; adds `observation_sigma_size` noise per metre).
    """
    gtsam = _gtsam()
    n_frames, n_points = trajectory.shape[0], initial_points.shape[0]

    def x(k: int) -> int:
        return gtsam.symbol("x", k)

    def p(j: int) -> int:
        return gtsam.symbol("p", j)

    def sigmas(rot_deg: float, trans: float) -> object:
        return gtsam.noiseModel.Diagonal.Sigmas(
            np.array([math.radians(rot_deg)] * 3 + [trans] * 3, dtype=np.float64)
        )

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    measured = [gtsam.Pose3(pose) for pose in trajectory]
    anchor = sigmas(config.anchor_sigma_rotation_deg, config.anchor_sigma_translation)
    prior = sigmas(config.prior_sigma_rotation_deg, config.prior_sigma_translation)
    odometry = sigmas(config.odometry_sigma_rotation_deg, config.odometry_sigma_translation)
    for k in range(n_frames):
        graph.add(gtsam.PriorFactorPose3(x(k), measured[k], anchor if k == 0 else prior))
        values.insert(x(k), gtsam.Pose3(initial_poses[k]))
        if k > 0:
            graph.add(
                gtsam.BetweenFactorPose3(
                    x(k - 1), x(k), measured[k - 1].between(measured[k]), odometry
                )
            )
    for j in range(n_points):
        values.insert(p(j), np.asarray(initial_points[j], dtype=np.float64))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(config.huber)
    sizes = (
        np.zeros(len(observation_frames))
        if observation_sizes is None
        else np.asarray(observation_sizes, dtype=np.float64)
    )
    for frame, point, centroid, spread, truncated, size in zip(
        observation_frames,
        observation_points,
        observation_centroids,
        observation_spreads,
        observation_truncated,
        sizes,
        strict=True,
    ):
        sigma = config.observation_sigma + config.observation_sigma_spread * float(spread)
        sigma += config.observation_sigma_size * float(size)
        if truncated:
            sigma *= config.truncated_sigma_factor
        noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(3, sigma))
        graph.add(
            gtsam.CustomFactor(
                noise,
                [x(int(frame)), p(int(point))],
                _observation_error(np.asarray(centroid, np.float64)),
            )
        )
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial_error = graph.error(values)
    result = optimizer.optimize()
    poses = np.stack([result.atPose3(x(k)).matrix() for k in range(n_frames)])
    points = (
        np.stack([result.atPoint3(p(j)) for j in range(n_points)]) if n_points else np.zeros((0, 3))
    )
    return OptimisationResult(
        poses, points, float(initial_error), float(graph.error(result)), int(optimizer.iterations())
    )


def _observation_error(measured: np.ndarray):
    """Error function of a CustomFactor on (pose, point): pose.transformTo(point) - measured."""

    def error(factor, values, jacobians):
        keys = factor.keys()
        pose = values.atPose3(keys[0])
        point = values.atPoint3(keys[1])
        rotation = pose.rotation().matrix()
        local = rotation.T @ (point - pose.translation())
        if jacobians is not None:
            # Derivatives for GTSAM's right perturbation of Pose3 ([rotation, translation]).
            jacobians[0] = np.hstack([_skew(local), -np.eye(3)])
            jacobians[1] = rotation.T
        return local - measured

    return error
