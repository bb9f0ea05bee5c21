"""Fragment merging across views, the frontend fidelity metrics and the rgbd bench setting."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ashita.eval.frontend_metrics import FrontendScores, box_iou, score_frontend
from ashita.eval.world import SceneObject
from ashita.frontend.association import AssociationConfig, Observation, PrimitiveMap
from ashita.frontend.geometry import CameraStats
from ashita.frontend.merging import MergeConfig, merge_fragments, overlap_pairs


def test_overlap_pairs_match_brute_force():
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 5, (60, 3))
    hi = lo + rng.uniform(0.05, 1.5, (60, 3))
    i, j, share = overlap_pairs(lo, hi, 0.2)
    found = {(int(a), int(b)): float(s) for a, b, s in zip(i, j, share, strict=True)}
    volume = np.prod(hi - lo, axis=1)
    expected = {}
    for a in range(60):
        for b in range(a + 1, 60):
            inter = np.prod(np.clip(np.minimum(hi[a], hi[b]) - np.maximum(lo[a], lo[b]), 0, None))
            ratio = inter / min(volume[a], volume[b])
            if ratio >= 0.2:
                expected[(a, b)] = ratio
    assert found.keys() == expected.keys() and len(expected) > 5
    for key, value in expected.items():
        assert found[key] == pytest.approx(value)


def _observation(frame: int, lo, hi, feature, instance: int) -> Observation:
    # Points on the corners of the box, in the world frame (identity camera pose).
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
    points = np.repeat(corners, 4, axis=0)
    stats = CameraStats.of(points)
    mins, maxs, point_sum, point_sq_sum = stats.in_world(np.eye(4))
    return Observation(
        frame=frame,
        centroid_camera=points.mean(0),
        centroid_world=points.mean(0),
        mins=mins,
        maxs=maxs,
        n_points=stats.n_points,
        point_sum=point_sum,
        point_sq_sum=point_sq_sum,
        spread=0.1,
        feature=np.asarray(feature, float),
        keypoints=None,
        camera_stats=stats,
        gt_instance=instance,
    )


def _map(observations: list[list[Observation]]) -> PrimitiveMap:
    # Association off (min_score above any score): every observation starts its own primitive.
    pmap = PrimitiveMap(AssociationConfig(min_score=10.0), None)
    for frame in observations:
        pmap.add_frame(frame)
    return pmap


def test_fragments_of_one_object_merge_and_observations_follow():
    car = [1.0, 0.0]
    pmap = _map(
        [
            [_observation(0, [0, 0, 0], [2.0, 1, 1], car, 1)],
            [_observation(1, [1.5, 0, 0], [4.0, 1, 1], car, 1)],
            [_observation(2, [3.5, 0, 0], [5.0, 1, 1], car, 1)],
        ]
    )
    assert len(pmap.primitives) == 3
    merged = merge_fragments(pmap, MergeConfig())
    assert merged == 2 and len(pmap.primitives) == 1
    prim = pmap.primitives[0]
    assert prim.observations == [0, 1, 2]
    assert [o.primitive for o in pmap.observations] == [0, 0, 0]
    np.testing.assert_allclose(prim.mins, [0, 0, 0])
    np.testing.assert_allclose(prim.maxs, [5, 1, 1])
    assert prim.instance_votes[1] == 3


def test_co_visible_or_different_primitives_stay_apart():
    chair, table = [1.0, 0.0], [0.0, 1.0]
    pmap = _map(
        [
            # Two overlapping segments in one frame: the segmenter told them apart.
            [
                _observation(0, [0, 0, 0], [1, 1, 1], chair, 1),
                _observation(0, [0.5, 0, 0], [1.5, 1, 1], chair, 2),
            ],
            # Overlapping, never co-visible, but a different feature.
            [_observation(1, [0.2, 0, 0], [1.2, 1, 1], table, 3)],
            # Same feature, never co-visible, but far away (a twin in another room).
            [_observation(2, [8, 8, 0], [9, 9, 1], chair, 4)],
        ]
    )
    assert merge_fragments(pmap, MergeConfig()) == 0
    assert len(pmap.primitives) == 4
    # Allowing shared frames merges the co-visible pair.
    assert merge_fragments(pmap, MergeConfig(max_shared_frames=1)) == 1
    # Disabled: nothing happens.
    assert (
        merge_fragments(
            _map([[_observation(0, [0, 0, 0], [1, 1, 1], chair, 1)]]), MergeConfig(enabled=False)
        )
        == 0
    )


def test_box_iou_and_frontend_scores():
    assert box_iou(np.zeros(3), np.ones(3), np.zeros(3), np.ones(3)) == pytest.approx(1.0)
    assert box_iou(np.zeros(3), np.ones(3), np.array([0.5, 0, 0]), np.array([1.5, 1, 1])) == (
        pytest.approx(0.5 / 1.5)
    )
    objects = [
        SceneObject(0, "sofa", (1.0, 0.0, 0.5), (2.0, 1.0, 1.0)),
        SceneObject(1, "cup", (5.0, 5.0, 0.05), (0.1, 0.1, 0.1)),
        SceneObject(2, "plate", (9.0, 9.0, 0.5), (0.3, 0.3, 0.05)),
    ]
    centers = np.array([[0.5, 0, 0.5], [1.5, 0, 0.5], [5.0, 5.0, 0.05], [3.0, 3.0, 0.5]])
    extents = np.array([[1.0, 1, 1], [1.0, 1, 1], [0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    scores = score_frontend(centers, extents, np.array([0, 0, 1, -1]), objects, [0, 1])
    assert (scores.objects, scores.visible, scores.covered) == (3, 2, 2)
    assert scores.fragmentation == pytest.approx(1.5)
    assert scores.max_fragments == 2 and scores.spurious == 1
    assert scores.coverage == pytest.approx(2 / 3) and scores.visible_coverage == 1.0
    # Sofa: best part IoU 0.5, union IoU 1; cup: 1.
    assert scores.best_iou == pytest.approx((0.5 + 1.0) / 2)
    assert scores.union_iou == pytest.approx(1.0)
    assert scores.center_error == pytest.approx((0.5 + 0.5 + 0.0) / 3)
    both = FrontendScores.combine([scores, scores])
    assert both.fragmentation == scores.fragmentation and both.objects == 6
    assert FrontendScores.from_json(scores.to_json()) == scores
    empty = score_frontend(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), objects, [])
    assert empty.fragmentation is None and empty.coverage == 0.0


frontend = pytest.mark.skipif(
    not all(
        __import__("importlib").util.find_spec(m) is not None for m in ("cv2", "gtsam", "skimage")
    ),
    reason="frontend extra (opencv-python-headless, gtsam, scikit-image) not installed",
)


def _long_room():
    from ashita.frontend.render import BoxWorld

    # A 4 m long car and a bicycle beside the path, seen from two stops 9 m apart.
    centers = np.array([[0.0, 0.0, 0.75], [-3.0, -1.9, 0.5]])
    extents = np.array([[4.0, 1.8, 1.5], [1.7, 0.5, 1.0]])
    return BoxWorld.from_boxes(centers, extents, ["car", "bicycle"])


@frontend
def test_a_big_object_seen_from_two_stops_is_one_primitive(tmp_path):
    from ashita.frontend.association import AssociationConfig
    from ashita.frontend.pipeline import FrontendConfig, run_frontend
    from ashita.frontend.render import default_intrinsics, look_around_trajectory, render_sequence

    poses = look_around_trajectory(np.array([[-4.5, -3.5], [4.5, -3.5]]), spin_frames=8, step=1.5)
    render_sequence(_long_room(), poses, tmp_path, intrinsics=default_intrinsics(96, 72))
    base = FrontendConfig(segmenter="gt", keypoints="none")
    legacy = dataclasses.replace(
        base,
        association=AssociationConfig(
            w_distance=0.2, distance_to_box=False, candidate_box_margin=-1.0
        ),
        merging=MergeConfig(enabled=False),
    )
    before = run_frontend(tmp_path, legacy)
    after = run_frontend(tmp_path, base)
    print(
        f"car + bicycle: {len(before.primitives)} primitives before, {len(after.primitives)} after"
    )
    assert len(before.primitives) > 2  # the car in two or more fragments
    assert len(after.primitives) == 2
    assert sorted(after.primitive_instances.tolist()) == [1, 2]
    assert after.association_accuracy() == 1.0


def _small_house():
    from ashita.eval.world import House, HouseConfig, ReferenceStep, Room, TaskCase

    room = Room("r0", "kitchen", "kitchen", (-3.0, -2.5), (3.0, 2.5), 2.6)
    objects = (
        SceneObject(0, "fridge", (-2.4, 2.0, 0.9), (0.8, 0.7, 1.8), "r0"),
        SceneObject(1, "kitchen_table", (0.0, 0.0, 0.38), (1.4, 0.9, 0.76), "r0"),
        SceneObject(2, "chair", (1.2, 0.0, 0.45), (0.5, 0.5, 0.9), "r0"),
        SceneObject(3, "chair", (-1.2, 0.0, 0.45), (0.5, 0.5, 0.9), "r0"),
        SceneObject(4, "sofa", (0.0, -2.0, 0.4), (2.4, 0.9, 0.8), "r0"),
    )
    house = House("tiny", 0, HouseConfig(), (room,), objects)
    step = ReferenceStep("t00.s0", "open the fridge", 0, "fridge", False)
    return house, (TaskCase("t00", "get milk", (step,)),)


@frontend
def test_rgbd_case_is_built_cached_and_round_trips(tmp_path, monkeypatch):
    from ashita.backends.embedding import make_encoder
    from ashita.eval import rgbd
    from ashita.eval.cases import load_case, write_case
    from ashita.eval.world import Setting

    house, tasks = _small_house()
    encoder = make_encoder("wordllama:l2_supercat_256")
    config = rgbd.RGBDConfig(
        width=96, height=72, spin_frames=8, up_spin_frames=0, cache_dir=str(tmp_path / "c")
    )
    case, built = rgbd.rgbd_case(house, tasks, encoder, "tiny", config)
    assert case.name == "tiny-rgbd" and case.setting is Setting.RGBD
    assert set(case.primitive_to_object.tolist()) <= {0, 1, 2, 3, 4}
    scores = built.scores
    print(f"tiny house: {scores.to_json()}")
    assert scores.fragmentation is not None and scores.fragmentation <= 1.5
    assert scores.covered >= 4 and scores.spurious == 0
    assert scores.best_iou > 0.3
    # The second build reads the cache: the frontend is not run again.
    monkeypatch.setattr(
        "ashita.frontend.pipeline.run_frontend",
        lambda *a, **k: (_ for _ in ()).throw(AssertionError("not cached")),
    )
    again, built_again = rgbd.rgbd_case(house, tasks, encoder, "tiny", config)
    np.testing.assert_array_equal(again.primitive_to_object, case.primitive_to_object)
    assert built_again.scores == scores
    loaded = load_case(write_case(case, tmp_path / "case"))
    assert loaded.setting is Setting.RGBD and len(loaded.primitives) == len(case.primitives)


def test_rgbd_config_rejects_bad_values():
    from ashita.errors import AshitaError
    from ashita.eval.rgbd import RGBDConfig

    for bad in (
        {"max_houses": -1},
        {"width": 4},
        {"segmenter": "sam"},
        {"association": "nearest"},
        {"drift": -0.1},
        {"spin_frames": 0},
    ):
        with pytest.raises(AshitaError):
            RGBDConfig(**bad)


def test_bench_rgbd_options_are_checked(tmp_path, capsys):
    from ashita.cli.main import main

    out = str(tmp_path / "o")
    assert main(["bench", "--rgbd", "--suite", "relational", "--out", out, "--quiet"]) != 0
    assert "--rgbd" in capsys.readouterr().err
    assert main(["bench", "--rgbd", "--rgbd-houses", "-1", "--out", out, "--quiet"]) != 0
    assert "max_houses" in capsys.readouterr().err
