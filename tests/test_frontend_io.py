"""RGB-D directory validation, TUM poses, the renderer and back-projection."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("cv2", reason="frontend extra (opencv-python-headless) not installed")

from ashita.errors import FormatError  # noqa: E402
from ashita.frontend.geometry import (  # noqa: E402
    BackprojectionConfig,
    CameraStats,
    segment_cloud,
    statistical_inliers,
)
from ashita.frontend.render import (  # noqa: E402
    BoxWorld,
    Renderer,
    camera_pose,
    default_intrinsics,
    look_around_trajectory,
    render_sequence,
)
from ashita.frontend.sequence import encode_png, format_tum, load_sequence, read_tum  # noqa: E402


def _world(n: int = 3, seed: int = 0) -> BoxWorld:
    rng = np.random.default_rng(seed)
    centers = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), np.full(n, 0.4)])
    centers[:, 0] += np.sign(centers[:, 0]) * 1.0  # keep the room centre free for the camera
    return BoxWorld.from_boxes(centers, np.full((n, 3), 0.8), [f"thing{k}" for k in range(n)])


@pytest.fixture()
def sequence_dir(tmp_path):
    poses = look_around_trajectory(np.array([[0.0, 0.0]]), spin_frames=4)
    render_sequence(_world(), poses, tmp_path, intrinsics=default_intrinsics(48, 36))
    return tmp_path


def test_rendered_directory_loads(sequence_dir):
    seq = load_sequence(sequence_dir)
    assert (
        len(seq) == 4
        and seq.has_instances
        and seq.labels == {1: "thing0", 2: "thing1", 3: "thing2"}
    )
    frame = seq.frame(2)
    assert frame.color.shape == (36, 48, 3) and frame.color.dtype == np.uint8
    assert frame.depth.dtype == np.float32 and frame.depth.max() > 0.5
    np.testing.assert_allclose(frame.pose, seq.poses[2])


def _expect(match: str, root) -> None:
    with pytest.raises(FormatError, match=match) as info:
        load_sequence(root)
    assert "\n" not in str(info.value)


def test_missing_depth_frame(sequence_dir):
    (sequence_dir / "depth" / "000002.png").unlink()
    _expect(r"000002\.png: missing depth for 1 frame", sequence_dir)


def test_missing_instance_mask(sequence_dir):
    (sequence_dir / "instance" / "000001.png").unlink()
    _expect("missing instance mask", sequence_dir)


def test_size_mismatch(sequence_dir):
    (sequence_dir / "depth" / "000003.png").write_bytes(encode_png(np.zeros((10, 12), np.uint16)))
    _expect(r"000003\.png: image is 12x10 but intrinsics.json says 48x36", sequence_dir)


def test_eight_bit_depth_is_rejected(sequence_dir):
    (sequence_dir / "depth" / "000000.png").write_bytes(encode_png(np.zeros((36, 48), np.uint8)))
    _expect("depth must be a 16-bit PNG", sequence_dir)


@pytest.mark.parametrize("value", [0, -1000, "mm"])
def test_bad_depth_scale(sequence_dir, value):
    path = sequence_dir / "intrinsics.json"
    data = json.loads(path.read_text())
    data["depth_scale"] = value
    path.write_text(json.dumps(data))
    _expect("depth_scale", sequence_dir)


def test_pose_count_mismatch(sequence_dir):
    path = sequence_dir / "poses.txt"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1]) + "\n")
    _expect("has 3 poses but there are 4 frames", sequence_dir)


def test_malformed_pose_line(sequence_dir):
    path = sequence_dir / "poses.txt"
    path.write_text(path.read_text() + "9.0 1 2 3\n")
    _expect("expected 8 numbers", sequence_dir)


def test_tum_round_trip(tmp_path):
    poses = look_around_trajectory(np.array([[0.0, 0.0], [2.0, 1.0]]), spin_frames=3)
    stamps = np.arange(len(poses)) * 0.1
    (tmp_path / "p.txt").write_text(format_tum(stamps, poses))
    read_stamps, read_poses = read_tum(tmp_path / "p.txt")
    np.testing.assert_allclose(read_stamps, stamps, atol=1e-6)
    np.testing.assert_allclose(read_poses, poses, atol=1e-7)


def test_render_depth_and_instances_are_exact():
    # One 1 m cube whose near face is 3 m in front of a camera looking along +x.
    world = BoxWorld.from_boxes(np.array([[3.5, 0.0, 1.4]]), np.ones((1, 3)), ["cube"], shell=False)
    intr = default_intrinsics(64, 48)
    frame = Renderer(world, intr).render(camera_pose(np.array([0.0, 0.0, 1.4]), 0.0, 0.0))
    centre = frame.depth[20:28, 28:36]
    np.testing.assert_allclose(centre, 3.0, atol=1e-5)
    assert set(np.unique(frame.instance)) == {0, 1}
    assert (frame.depth[frame.instance == 0] == 0).all()  # nothing else to hit without a shell
    # The cube's angular size: 1 m at 3 m spans 2 * atan(1/6) of the view.
    columns = np.flatnonzero(frame.instance[24] == 1)
    expected = intr.fx * (1 / 3)
    assert abs(columns.size - expected) <= 2


def test_backprojection_lands_on_the_box():
    world = BoxWorld.from_boxes(np.array([[3.0, 0.5, 0.5]]), np.array([[0.6, 0.8, 1.0]]), ["box"])
    intr = default_intrinsics(96, 72)
    pose = camera_pose(np.array([0.0, 0.0, 1.4]), 0.1, -0.3)
    frame = Renderer(world, intr).render(pose)
    cloud = segment_cloud(
        frame.depth,
        frame.instance == 1,
        (intr.fx, intr.fy, intr.cx, intr.cy),
        pose,
        BackprojectionConfig(),
    )
    assert cloud is not None
    assert (cloud.mins >= world.mins[0] - 0.02).all() and (cloud.maxs <= world.maxs[0] + 0.02).all()
    # Camera-frame statistics re-placed with the same pose reproduce the world-frame box.
    mins, maxs, point_sum, _ = CameraStats.of(cloud.points_camera).in_world(pose)
    np.testing.assert_allclose(mins, cloud.mins, atol=1e-9)
    np.testing.assert_allclose(maxs, cloud.maxs, atol=1e-9)
    np.testing.assert_allclose(
        point_sum / cloud.points_world.shape[0], cloud.centroid_world, atol=1e-9
    )


def test_statistical_outlier_rejection_removes_far_points():
    rng = np.random.default_rng(0)
    cloud = np.vstack([rng.normal(0, 0.05, (300, 3)), [[3.0, 3.0, 3.0], [-4.0, 0.0, 2.0]]])
    keep = statistical_inliers(cloud, neighbours=8, std_ratio=2.0)
    assert not keep[-2:].any() and keep[:300].mean() > 0.95
