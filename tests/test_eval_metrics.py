"""Metrics (docs/metrics.md) on a hand-made scene whose scores are worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ashita.data.hierarchy import Grounding, Item, Subtask, Task, TaskHierarchy
from ashita.eval.metrics import (
    GroundingScores,
    TaskAnalysisScores,
    containing_objects,
    score_grounding,
    score_task_analysis,
    subtask_objects,
)
from ashita.eval.world import ReferenceStep, SceneObject, TaskCase

# Two sinks (a twin pair), a cabinet with a cup inside it, a towel.
OBJECTS = (
    SceneObject(0, "sink", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), "kitchen_1"),
    SceneObject(1, "sink", (5.0, 0.0, 1.0), (1.0, 1.0, 1.0), "bathroom_1"),
    SceneObject(2, "cabinet", (0.0, 5.0, 1.0), (2.0, 2.0, 2.0), "kitchen_1"),
    SceneObject(3, "cup", (0.0, 5.0, 0.5), (0.2, 0.2, 0.2), "kitchen_1", support=2, relation="in"),
    SceneObject(4, "towel", (10.0, 0.0, 1.0), (1.0, 1.0, 1.0), "bathroom_1"),
)
TASKS = (
    TaskCase(
        "t00",
        "kitchen task",
        (
            ReferenceStep("t00.s0", "turn on the faucet", 0, "sink", True),
            ReferenceStep("t00.s1", "grab the cup", 3, "cup", False),
        ),
    ),
    TaskCase(
        "t01",
        "bath task",
        (
            ReferenceStep("t01.s0", "wash at the basin", 1, "sink", True),
            ReferenceStep("t01.s1", "dry with the towel", 4, "towel", False),
            ReferenceStep("t01.s2", "open the cabinet", 2, "cabinet", False),
        ),
    ),
)


def g(x: float, y: float, z: float, confidence: float = 1.0) -> Grounding:
    return Grounding(center=(x, y, z), extent=(0.1, 0.1, 0.1), radius=0.2, confidence=confidence)


def sub(sid: str, *groundings: Grounding | None) -> Subtask:
    items = tuple(
        Item(id=f"{sid}.i{k}", name=f"item{k}", grounding=gr) for k, gr in enumerate(groundings)
    )
    return Subtask(id=sid, description=sid, items=items)


def test_containment_picks_the_smallest_box():
    points = np.array([[0, 5, 0.5], [0, 5, 1.5], [0.5, 0.5, 1.5], [3, 3, 3]])
    assert containing_objects(points, OBJECTS).tolist() == [
        3,
        2,
        0,
        -1,
    ]  # closed boxes: a corner counts
    assert containing_objects(np.zeros((0, 3)), OBJECTS).tolist() == []


def test_containment_prefers_the_box_the_grounding_overlaps_most():
    couch = SceneObject(10, "couch", (0.0, 0.0, 0.45), (2.0, 0.9, 0.9), "living_room_1")
    cushion = SceneObject(11, "pillow", (0.05, 0.0, 0.7), (0.2, 0.5, 0.5), "living_room_1")
    objects = (couch, cushion)
    centre = np.array([[0.0, 0.0, 0.5]])  # inside both boxes
    assert containing_objects(centre, objects).tolist() == [11]  # no extent: the smallest box
    assert containing_objects(centre, objects, np.array([[2.0, 0.9, 0.9]])).tolist() == [10]
    assert containing_objects(centre, objects, np.array([[0.2, 0.4, 0.5]])).tolist() == [11]
    couch_item = sub(
        "s", Grounding(center=(0.0, 0.0, 0.5), extent=(2.0, 0.9, 0.9), radius=1.0, confidence=0.9)
    )
    assert subtask_objects(couch_item, objects) == frozenset({10})


def test_grounding_scores_by_hand():
    predicted = TaskHierarchy(
        tasks=(
            Task("t00", "kitchen task", (sub("t00.s0", g(0.2, 0, 1)), sub("t00.s1", g(0, 5, 0.5)))),
            Task(
                "t01",
                "bath task",
                (
                    sub("t01.s0", g(0, 0, 1)),  # the kitchen's twin sink: wrong
                    sub("t01.s1", g(10, 0, 1, 0.9), g(5, 0, 1, 0.2)),  # most confident item counts
                    # t01.s2 not predicted at all
                ),
            ),
        )
    )
    scores = score_grounding(predicted, TASKS, OBJECTS, missing_object_ids={3})
    assert (scores.steps, scores.correct, scores.tasks, scores.tasks_correct) == (5, 3, 2, 1)
    assert scores.s_acc == pytest.approx(3 / 5) and scores.t_acc == pytest.approx(1 / 2)
    assert (scores.twin_steps, scores.twin_correct, scores.s_acc_twin) == (2, 1, 0.5)
    assert (scores.unique_steps, scores.unique_correct) == (3, 2)
    assert scores.s_acc_unique == pytest.approx(2 / 3)
    assert scores.unpredicted == 1 and scores.unperceived == 1
    assert [o.correct for o in scores.outcomes] == [True, True, False, True, False]
    assert scores.outcomes[2].predicted_center == (0.0, 0.0, 1.0)
    both = GroundingScores.combine([scores, scores])
    assert (both.steps, both.correct, both.s_acc, both.t_acc) == (10, 6, scores.s_acc, scores.t_acc)
    assert json.loads(json.dumps(scores.to_json()))["s_acc"] == pytest.approx(0.6)


def test_grounding_with_renamed_subtasks_and_empty_prediction():
    predicted = TaskHierarchy(tasks=(Task("a", "x", (sub("a.1", g(0, 5, 1.5)), sub("a.2", None))),))
    scores = score_grounding(
        predicted, TASKS, OBJECTS, subtask_to_step={"a.1": "t01.s2", "a.2": "t00.s0"}
    )
    assert (scores.correct, scores.unpredicted, scores.tasks_correct) == (1, 4, 0)
    empty = score_grounding(TaskHierarchy(), TASKS, OBJECTS)
    assert (empty.correct, empty.s_acc, empty.t_acc, empty.unpredicted) == (0, 0.0, 0.0, 5)
    none = score_grounding(TaskHierarchy(), (), OBJECTS)
    assert none.s_acc is None and none.t_acc is None and none.s_acc_twin is None


def _analysis_prediction() -> TaskHierarchy:
    return TaskHierarchy(
        tasks=(
            Task(
                "t00",
                "kitchen task",
                (
                    sub("a", g(0, 0, 1)),  # {sink 0}: correct
                    sub("b", g(0, 5, 0.5)),  # cup inside cabinet -> {cup}: correct
                    sub("c", g(0.1, 0, 1)),  # {sink 0} again: duplicate, incorrect
                ),
            ),
            Task(
                "t01",
                "bath task",
                (
                    sub("d", g(5, 0, 1, 0.9), g(10, 0, 1, 0.5)),  # {sink 1, towel}: incorrect
                    sub("e", g(10, 0, 1)),  # {towel}: correct
                    sub("f", None),  # nothing grounded: incorrect
                ),
            ),
        )
    )


def test_task_analysis_scores_by_hand():
    scores = score_task_analysis(_analysis_prediction(), TASKS, OBJECTS)
    # t00: C=2 I=1 M=0; t01: C=1 I=2 M=2 (its sink and cabinet steps).
    assert (scores.correct, scores.incorrect, scores.missed) == (3, 3, 2)
    assert scores.s_rec == pytest.approx(3 / 5) and scores.s_prec == pytest.approx(3 / 6)
    assert (scores.tasks, scores.tasks_ok, scores.t_acc) == (2, 0, 0.0)
    assert (scores.duplicates, scores.ungrounded, scores.tasks_empty, scores.tasks_unmatched) == (
        1,
        1,
        0,
        0,
    )
    first = scores.outcomes[0]
    assert [s.matched_step for s in first.subtasks] == ["t00.s0", "t00.s1", None]
    assert first.subtasks[2].duplicate and first.subtasks[1].objects == (3,)
    assert scores.outcomes[1].subtasks[0].objects == (1, 4)


def test_task_analysis_by_target_item_only():
    scores = score_task_analysis(_analysis_prediction(), TASKS, OBJECTS, use_target_only=True)
    # Subtask d now grounds to its most confident item, sink 1: t01 has C=2 I=1 M=1.
    assert (scores.correct, scores.incorrect, scores.missed) == (4, 2, 1)
    assert scores.s_rec == pytest.approx(4 / 5) and scores.s_prec == pytest.approx(4 / 6)


def test_task_analysis_edge_cases():
    good = (sub("p", g(5, 0, 1)), sub("q", g(10, 0, 1)), sub("r", g(0, 5, 1.5)))
    nowhere = sub("s", g(50, 50, 50))
    predicted = TaskHierarchy(
        tasks=(
            Task("x", "  KITCHEN task ", ()),  # matched by text, but produced nothing
            Task("y", "bath task", (*good, nowhere)),
            Task("z", "unrelated extra task", (sub("z1", g(0, 0, 1)),)),
        )
    ).with_null_task()
    scores = score_task_analysis(predicted, TASKS, OBJECTS)
    assert [o.predicted_task_id for o in scores.outcomes] == ["x", "y"]
    # t00: nothing estimated -> 2 missed, task fails; t01: 3 correct + 1 grounded nowhere.
    assert (scores.correct, scores.incorrect, scores.missed, scores.ungrounded) == (3, 1, 2, 0)
    assert (scores.tasks_ok, scores.tasks_empty) == (0, 1)
    assert scores.outcomes[1].subtasks[3].objects == ()
    only_good = TaskHierarchy(tasks=(Task("t01", "renamed", good),))
    ok = score_task_analysis(only_good, TASKS, OBJECTS)
    assert (ok.correct, ok.incorrect, ok.missed, ok.tasks_ok, ok.t_acc) == (3, 0, 2, 1, 0.5)
    assert ok.s_prec == 1.0 and ok.tasks_unmatched == 1
    nothing = score_task_analysis(TaskHierarchy(), TASKS, OBJECTS)
    assert nothing.s_prec is None and nothing.s_rec == 0.0 and nothing.t_acc == 0.0
    assert nothing.tasks_unmatched == 2 and nothing.tasks_empty == 2
    both = TaskAnalysisScores.combine([scores, ok])
    assert (both.correct, both.incorrect, both.missed, both.tasks) == (6, 1, 4, 4)
    mapped = score_task_analysis(only_good, TASKS, OBJECTS, task_map={"t01": "t01"})
    assert mapped.tasks_unmatched == 1 and mapped.correct == 3


def test_repeated_reference_targets_are_matched_once_each():
    tasks = (
        TaskCase(
            "t00",
            "cabinet twice",
            (
                ReferenceStep("t00.s0", "open it", 2, "cabinet", False),
                ReferenceStep("t00.s1", "close it", 2, "cabinet", False),
            ),
        ),
    )
    subs = tuple(sub(f"k{j}", g(0, 5, 1.5)) for j in range(3))
    scores = score_task_analysis(
        TaskHierarchy(tasks=(Task("t00", "cabinet twice", subs),)), tasks, OBJECTS
    )
    assert (scores.correct, scores.incorrect, scores.missed, scores.duplicates) == (2, 1, 0, 1)
    assert subtask_objects(subs[0], OBJECTS) == frozenset({2})
