"""End-to-end frontend on a small rendered room: association, optimisation, segmenters, CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2", reason="frontend extra (opencv-python-headless) not installed")
pytest.importorskip("gtsam", reason="frontend extra (gtsam) not installed")
pytest.importorskip("skimage", reason="frontend extra (scikit-image) not installed")

from ashita.backends.embedding import make_encoder  # noqa: E402
from ashita.cli.main import main  # noqa: E402
from ashita.data import PrimitiveSet, load_scene  # noqa: E402
from ashita.errors import BackendError  # noqa: E402
from ashita.frontend.optimise import OptimisationConfig, _observation_error  # noqa: E402
from ashita.frontend.pipeline import FrontendConfig, run_frontend  # noqa: E402
from ashita.frontend.render import (  # noqa: E402
    BoxWorld,
    PoseNoise,
    default_intrinsics,
    look_around_trajectory,
    render_sequence,
)
from ashita.frontend.segment import SAMConfig, SAMSegmenter  # noqa: E402
from ashita.frontend.synthetic import SurveyConfig, scene_via_frontend  # noqa: E402

LABELS = ["sofa", "table", "chair", "chair", "bed", "lamp", "tv", "plant", "cabinet", "bookshelf"]
CENTERS = np.array(
    [
        [2.0, 1.5, 0.4],
        [0.0, 1.8, 0.37],
        [-1.5, 1.7, 0.45],
        [-2.3, 1.0, 0.45],
        [-2.0, -1.5, 0.3],
        [2.2, -1.6, 0.8],
        [0.0, -2.2, 0.5],
        [1.0, -1.8, 0.5],
        [2.5, 0.0, 0.5],
        [-2.7, -0.3, 0.9],
    ]
)
EXTENTS = np.array(
    [
        [1.6, 0.8, 0.8],
        [1.0, 0.6, 0.74],
        [0.5, 0.5, 0.9],
        [0.5, 0.5, 0.9],
        [1.6, 1.2, 0.6],
        [0.3, 0.3, 1.6],
        [1.0, 0.2, 1.0],
        [0.4, 0.4, 1.0],
        [0.5, 1.0, 1.0],
        [0.4, 1.2, 1.8],
    ]
)


def _poses() -> np.ndarray:
    # A full turn in 20 frames near the room centre, plus the first view again (loop closure).
    return look_around_trajectory(
        np.array([[0.0, 0.0], [0.3, 0.0]]), spin_frames=20, pitch_deg=-25
    )[:21]


@pytest.fixture(scope="module")
def clean_room(tmp_path_factory):
    world = BoxWorld.from_boxes(CENTERS, EXTENTS, LABELS)
    root = tmp_path_factory.mktemp("room")
    render_sequence(world, _poses(), root, intrinsics=default_intrinsics(160, 120))
    return root


@pytest.fixture(scope="module")
def drifting_room(tmp_path_factory):
    world = BoxWorld.from_boxes(CENTERS, EXTENTS, LABELS)
    root = tmp_path_factory.mktemp("drift")
    noise = PoseNoise(drift_translation=0.01, drift_rotation_deg=2.0, seed=0)
    rendered = render_sequence(
        world, _poses(), root, intrinsics=default_intrinsics(160, 120), pose_noise=noise
    )
    return root, rendered


def _center_errors(result, centers: np.ndarray) -> float:
    truth = CENTERS[result.primitive_instances - 1]
    return float(np.linalg.norm(centers - truth, axis=1).mean())


def test_gt_segments_associate_to_their_object(clean_room):
    result = run_frontend(clean_room, FrontendConfig(segmenter="gt"))
    accuracy = result.association_accuracy(include_dropped=True)
    print(f"association accuracy (gt masks, clean poses): {accuracy:.3f}")
    assert accuracy >= 0.95
    # Not a trivial 100 %: one primitive per object, each object once.
    assert len(result.primitives) == len(LABELS)
    assert sorted(result.primitive_instances.tolist()) == list(range(1, len(LABELS) + 1))
    assert sorted(result.primitives.labels) == sorted(LABELS)
    assert result.stats["observations"] > 3 * len(LABELS)
    # Boxes land on their objects.
    assert _center_errors(result, result.primitives.centers) < 0.25
    assert result.primitives.encoder == "wordllama:l2_supercat_256"


def test_optimisation_reduces_primitive_error_under_drift(drifting_room):
    root, rendered = drifting_room
    # A small room of landmark-sized boxes under strong rotation drift: every primitive and every
    # segment is a landmark here (the defaults keep big objects and cut segments out of the graph).
    everything = OptimisationConfig(
        max_landmark_extent=0.0, observation_sigma_size=0.0, landmark_truncated=True
    )
    result = run_frontend(root, FrontendConfig(segmenter="gt", optimisation=everything))
    assert result.association_accuracy() >= 0.95
    before = _center_errors(result, result.centers_before_optimisation)
    after = _center_errors(result, result.primitives.centers)
    print(f"mean primitive centre error: before {before:.3f} m, after {after:.3f} m")
    assert after < before - 0.03

    # The optimised rotations are closer to the true ones than the drifted input.
    def rot_error(poses):
        rel = np.einsum("nji,njk->nik", poses[:, :3, :3], rendered.true_poses[:, :3, :3])
        return np.degrees(
            np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
        ).mean()

    assert rot_error(result.estimated_poses) < rot_error(result.input_poses)


def test_no_optimise_keeps_input_poses(drifting_room):
    root, _ = drifting_room
    cfg = FrontendConfig(segmenter="gt", optimisation=OptimisationConfig(enabled=False))
    result = run_frontend(root, cfg)
    np.testing.assert_allclose(result.estimated_poses, result.input_poses)
    np.testing.assert_allclose(result.centers_before_optimisation, result.primitives.centers)


def test_every_k_frames_optimisation_runs_repeatedly(drifting_room):
    root, _ = drifting_room
    cfg = FrontendConfig(segmenter="gt", optimisation=OptimisationConfig(every=7))
    result = run_frontend(root, cfg)
    assert [run["frames"] for run in result.stats["optimisation"]] == [7, 14, 21]
    assert result.association_accuracy() >= 0.95


def test_graph_segmenter_without_weights(clean_room):
    result = run_frontend(clean_room, FrontendConfig(segmenter="graph"))
    print(
        f"graph segmenter: {len(result.primitives)} primitives, "
        f"association {result.association_accuracy():.3f}"
    )
    assert result.association_accuracy() >= 0.9
    # Over-segmentation is expected (faces, parts) but every object should be found.
    assert set(result.primitive_instances.tolist()) == set(range(1, len(LABELS) + 1))
    assert len(result.primitives) < 8 * len(LABELS)


def test_observation_factor_jacobians_match_numerical():
    import gtsam

    rng = np.random.default_rng(3)
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(size=3)), rng.normal(size=3))
    point = rng.normal(size=3) * 2
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    factor = gtsam.CustomFactor(noise, [0, 1], _observation_error(rng.normal(size=3)))
    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, point)
    analytic = factor.linearize(values).jacobian()[0]
    eps = 1e-6
    numeric = np.zeros((3, 9))
    base = factor.unwhitenedError(values)
    for k in range(9):
        shifted = gtsam.Values()
        delta = np.zeros(9)
        delta[k] = eps
        shifted.insert(0, pose.retract(delta[:6]))
        shifted.insert(1, point + delta[6:])
        numeric[:, k] = (factor.unwhitenedError(shifted) - base) / eps
    np.testing.assert_allclose(analytic, numeric / 0.1, atol=1e-4)


def test_cli_writes_a_scene_the_pipeline_reads(clean_room, tmp_path, capsys):
    out = tmp_path / "scene"
    code = main(["frontend", str(clean_room), "--out", str(out), "--segmenter", "gt", "--quiet"])
    assert code == 0
    scene = load_scene(out)
    assert len(scene) == len(LABELS)
    assert scene.features.shape == (len(LABELS), make_encoder().dim)
    config = json.loads((out / "frontend_config.json").read_text())
    assert config["segmenter"] == "gt" and config["optimisation"]["enabled"] is True
    assert "association accuracy" in capsys.readouterr().out


def test_cli_reports_bad_input_in_one_line(clean_room, tmp_path, capsys):
    code = main(["frontend", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("ashita: error:") and "\n" not in err
    # The gt segmenter needs instance masks.
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("rgb", "depth"):
        (bare / name).mkdir()
        for f in sorted((clean_room / name).iterdir())[:3]:
            (bare / name / f.name).write_bytes(f.read_bytes())
    poses = (clean_room / "poses.txt").read_text().splitlines()[:4]
    (bare / "poses.txt").write_text("\n".join(poses) + "\n")
    (bare / "intrinsics.json").write_text((clean_room / "intrinsics.json").read_text())
    code = main(
        ["frontend", str(bare), "--out", str(tmp_path / "o"), "--segmenter", "gt", "--quiet"]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "instance" in err and "\n" not in err


def test_scene_via_frontend_from_a_primitive_set(tmp_path):
    encoder = make_encoder()
    prims = PrimitiveSet(
        ids=np.arange(len(LABELS)) + 100,
        centers=CENTERS,
        extents=EXTENTS,
        features=encoder.encode(LABELS),
        encoder=encoder.spec,
        name="room",
        labels=tuple(LABELS),
    )
    survey = SurveyConfig(width=96, height=72, spin_frames=12, spacing=3.0)
    result = scene_via_frontend(prims, tmp_path / "scene", survey=survey)
    scene = load_scene(tmp_path / "scene")
    assert scene.name == "room" and scene.encoder == prims.encoder
    assert len(scene) >= 8 and result.association_accuracy() >= 0.9


def test_sam_without_checkpoint_is_a_clear_backend_error(tmp_path):
    with pytest.raises(BackendError, match="checkpoint"):
        SAMSegmenter(SAMConfig())
    with pytest.raises(BackendError, match="not found"):
        SAMSegmenter(SAMConfig(checkpoint=str(tmp_path / "sam_vit_b.pth")))


def test_clip_features_need_an_open_clip_spec():
    from ashita.frontend.features import CLIPFeatures

    with pytest.raises(BackendError, match="open_clip"):
        CLIPFeatures("wordllama:l2_supercat_256")


def test_config_rejects_unknown_choices():
    from ashita.errors import AshitaError

    with pytest.raises(AshitaError, match="segmenter"):
        FrontendConfig(segmenter="magic")  # type: ignore[arg-type]
    assert dataclasses.replace(FrontendConfig(), keypoints="none").keypoints == "none"
