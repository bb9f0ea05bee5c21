"""The survey that opens containers: contents of closed furniture become visible to the renderer."""

from __future__ import annotations

import numpy as np
import pytest

from ashita.errors import AshitaError
from ashita.frontend.render import (
    BoxWorld,
    Renderer,
    camera_pose,
    container_contents,
    default_intrinsics,
    door_faces,
    open_containers,
)


def _cabinet_world() -> BoxWorld:
    # a cabinet 1.0 wide (x) and 0.4 deep (y) holding a plate; a table with a cup on top
    centers = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.3], [3.0, 0.0, 0.375], [3.0, 0.0, 0.8]])
    extents = np.array([[1.0, 0.4, 1.0], [0.3, 0.3, 0.05], [1.0, 1.0, 0.75], [0.1, 0.1, 0.1]])
    return BoxWorld.from_boxes(centers, extents, ["cabinet", "plate", "table", "cup"])


def _pixels(world: BoxWorld, position, yaw: float) -> np.ndarray:
    frame = Renderer(world, default_intrinsics(96, 72)).render(
        camera_pose(np.asarray(position, dtype=float), yaw, 0.0)
    )
    return np.bincount(frame.instance.ravel(), minlength=len(world.labels) + 1)


def test_containers_are_boxes_enclosing_most_of_a_smaller_box():
    world = _cabinet_world()
    contents = container_contents(world.mins, world.maxs)
    assert contents == [[1], [], [], []]  # the cup stands on the table, not in it
    # three quarters of a box inside is enough at min_enclosed 0.5, not at 0.8
    lo, hi = np.array([[0, 0, 0], [0.85, 0, 0]]), np.array([[1, 1, 1], [1.05, 0.2, 0.2]])
    assert container_contents(lo, hi) == [[1], []]
    assert container_contents(lo, hi, min_enclosed=0.8) == [[], []]


def test_the_door_is_a_broad_side_facing_the_nearest_stop():
    lo, hi = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.4, 1.0]])
    # a stop off the +x end is nearer, but the door is on a broad side (-y or +y)
    assert door_faces(lo, hi, np.array([[1.6, 0.2], [0.5, -2.0]])).tolist() == [2]
    assert door_faces(lo, hi, np.array([[1.6, 0.2], [0.5, 2.5]])).tolist() == [3]
    # a square box may open on any side
    square = door_faces(lo, np.array([[1.0, 1.0, 1.0]]), np.array([[2.0, 0.5], [0.5, 3.0]]))
    assert square.tolist() == [1]
    with pytest.raises(AshitaError):
        door_faces(lo, hi, np.zeros((0, 2)))


def test_an_opened_container_shows_its_contents_only_through_its_door():
    closed = _cabinet_world()
    opened, which = open_containers(closed, np.array([[0.0, -3.0]]))
    assert which.tolist() == [0]
    assert opened.open_faces is not None and opened.open_faces[0].tolist() == [
        False,
        False,
        True,
        False,
        False,
        False,
    ]
    front = (0.0, -3.0, 0.45)  # facing +y, at the plate's height
    assert _pixels(closed, front, np.pi / 2)[2] == 0  # the plate is hidden in the solid box
    seen = _pixels(opened, front, np.pi / 2)
    assert seen[2] > 0 and seen[1] > 0  # plate, and the inside of the cabinet around it
    back = (0.0, 3.0, 0.45)
    assert _pixels(opened, back, -np.pi / 2)[2] == 0  # from behind the cabinet is closed
    np.testing.assert_array_equal(
        _pixels(opened, (3.0, -3.0, 0.6), np.pi / 2), _pixels(closed, (3.0, -3.0, 0.6), np.pi / 2)
    )


def test_inside_of_an_opened_box_is_its_far_faces_and_two_openings_see_through():
    world = BoxWorld.from_boxes(
        np.array([[0.0, 0.0, 0.5], [0.0, 3.0, 0.5]]),
        np.array([[1.0, 1.0, 1.0], [4.0, 0.2, 2.0]]),
        ["box", "screen"],
        shell=False,
    )
    faces = np.zeros((2, 6), dtype=bool)
    faces[0, 2] = True
    pose = camera_pose(np.array([0.0, -3.0, 0.5]), np.pi / 2, 0.0)
    renderer = Renderer(world, default_intrinsics(96, 72))
    solid = renderer.render(pose)
    hollow = Renderer(
        BoxWorld(world.mins, world.maxs, world.labels, world.source_ids, open_faces=faces),
        default_intrinsics(96, 72),
    ).render(pose)
    centre = (36, 48)
    assert solid.instance[centre] == hollow.instance[centre] == 1
    assert solid.depth[centre] == pytest.approx(2.5, abs=1e-3)  # the front face
    assert hollow.depth[centre] == pytest.approx(3.5, abs=1e-3)  # the inside of the back face
    faces[0, 3] = True  # front and back open: the ray passes through to the screen behind
    through = Renderer(
        BoxWorld(world.mins, world.maxs, world.labels, world.source_ids, open_faces=faces),
        default_intrinsics(96, 72),
    ).render(pose)
    assert through.instance[centre] == 2
    with pytest.raises(AshitaError):
        BoxWorld(
            world.mins,
            world.maxs,
            world.labels,
            world.source_ids,
            open_faces=np.zeros((2, 5), bool),
        )


def test_rgbd_survey_option_and_cache_keys():
    from ashita.eval.rgbd import RGBDConfig

    assert RGBDConfig().survey == "open"
    assert "survey" not in RGBDConfig(survey="closed").render_json()  # earlier renders' keys
    assert RGBDConfig().render_json()["survey"] == "open"
    with pytest.raises(AshitaError):
        RGBDConfig(survey="ajar")  # type: ignore[arg-type]


def test_render_cli_opens_containers(tmp_path):
    pytest.importorskip("cv2")
    from ashita.backends.embedding import make_encoder
    from ashita.cli.main import main
    from ashita.data import PrimitiveSet, save_scene
    from ashita.frontend.sequence import load_sequence

    world = _cabinet_world()
    encoder = make_encoder()
    labels = list(world.labels)
    prims = PrimitiveSet(
        np.arange(4),
        (world.mins + world.maxs) / 2,
        world.maxs - world.mins,
        encoder.encode(labels).astype(np.float32),
        encoder.spec,
        labels=labels,
    )
    save_scene(prims, tmp_path / "scene")
    seen = {}
    for flag in ([], ["--open-containers"]):
        out = tmp_path / f"rgbd{len(flag)}"
        argv = ["render", str(tmp_path / "scene"), "--out", str(out), "--spin-frames", "8"]
        argv += ["--spacing", "1.5"]
        assert main([*argv, "--width", "64", "--height", "48", *flag]) == 0
        sequence = load_sequence(out)
        seen[bool(flag)] = {
            int(i) for k in range(len(sequence)) for i in np.unique(sequence.frame(k).instance)
        }
    assert 2 not in seen[False] and 2 in seen[True]  # the plate (instance 2) only when opened


def test_fidelity_benchmark_pairs_seen_steps_by_position_across_houses():
    import importlib.util
    from pathlib import Path

    from ashita.eval.metrics import GroundingScores, StepOutcome

    spec = importlib.util.spec_from_file_location(
        "frontend_fidelity", Path(__file__).parents[1] / "benchmarks" / "frontend_fidelity.py"
    )
    assert spec is not None and spec.loader is not None
    fidelity = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fidelity)

    def scores(correct: list[bool], perceived: list[bool]) -> GroundingScores:
        outcomes = tuple(
            StepOutcome("t00.s0", "t00", k, False, True, c, p)
            for k, (c, p) in enumerate(zip(correct, perceived, strict=True))
        )
        zero = dict.fromkeys(
            ("tasks", "tasks_correct", "twin_steps", "twin_correct", "unpredicted"), 0
        )
        return GroundingScores(
            steps=len(correct),
            correct=sum(correct),
            unique_steps=len(correct),
            unique_correct=sum(correct),
            unperceived=perceived.count(False),
            outcomes=outcomes,
            **zero,
        )

    # two houses' step "t00.s0": the reference is right in house A, wrong in house B
    ours = GroundingScores.combine([scores([True], [True]), scores([False], [True])])
    ref = GroundingScores.combine([scores([True], [True]), scores([False], [True])])
    assert fidelity._seen(ours, ref) == (0.5, 0.5)  # keyed by step id it would give 0.0
    with pytest.raises(ValueError):
        fidelity._seen(ours, scores([True], [True]))


def test_frontend_markdown_names_the_survey_and_the_containers_opened():
    from ashita.eval.frontend_metrics import score_frontend
    from ashita.eval.rgbd import frontend_markdown
    from ashita.eval.world import SceneObject

    objects = [SceneObject(0, "cabinet", (0.0, 0.0, 0.5), (1.0, 0.4, 1.0))]
    scores = score_frontend(
        np.array([[0.0, 0.0, 0.5]]), np.array([[1.0, 0.4, 1.0]]), np.array([0]), objects, [0]
    ).to_json()
    house = {"house": "h", "frontend": scores, "stats": {}}
    for survey, stats, cell in (
        ("open", {"containers": 2, "opened_containers": ["cabinet", "shower"]}, "| 2 of 2 |"),
        ("closed", {"containers": 2, "opened_containers": []}, "| 0 of 2 |"),
        ("closed", {}, "| – |"),  # a record written before containers were counted
    ):
        report = {
            "survey": survey,
            "houses": [house | {"stats": stats}],
            "frontend": scores,
            "grounding_check": [],
        }
        text = frontend_markdown(report)
        assert f"Survey: containers {'opened' if survey == 'open' else 'closed'}" in text
        assert cell in text.splitlines()[6]
