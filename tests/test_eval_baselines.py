"""Baselines: object maps, nearest embedding by hand, LLM-over-objects answers mapped to subtasks."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ashita.backends.embedding import normalise_rows
from ashita.data import PrimitiveSet, TaskHierarchy
from ashita.eval.baselines import (
    FlatSceneGraphLLM,
    GroundingQuestion,
    LLMBaselineConfig,
    NearestEmbedding,
    ObjectMapConfig,
    PrimitivesLLM,
    box_gaps,
    nearest_primitive_groundings,
    object_map,
    rename_tasks,
)
from ashita.eval.cases import BenchmarkCase, build_house_cases
from ashita.eval.metrics import score_grounding_case
from ashita.eval.world import HouseConfig, ReferenceStep, SceneObject, Setting, TaskCase
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode


def _prims(encoder, words, centers, extents) -> PrimitiveSet:
    return PrimitiveSet(
        ids=np.arange(10, 10 + len(words), dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64),
        extents=np.asarray(extents, dtype=np.float64),
        features=normalise_rows(encoder.encode(list(words))).astype(np.float32),
        encoder=encoder.spec,
        name="tiny",
    )


@pytest.fixture(scope="module")
def tiny_case(encoder) -> BenchmarkCase:
    # sink and towel in a bathroom; a second towel far away; a sofa; a wall.
    words = ["sink", "towel", "towel", "sofa", "wall"]
    centers = [[0, 0, 0.9], [0.6, 0, 1.0], [6, 0, 1.0], [3, 3, 0.4], [0, -1, 1.3]]
    extents = [[0.5, 0.4, 0.2], [0.3, 0.05, 0.5], [0.3, 0.05, 0.5], [2, 0.9, 0.8], [4, 0.1, 2.6]]
    prims = _prims(encoder, words, centers, extents)
    objects = tuple(
        SceneObject(k, w, tuple(map(float, c)), tuple(map(float, e)), "r")
        for k, (w, c, e) in enumerate(zip(words[:4], centers, extents, strict=False))
    )
    tasks = (
        TaskCase(
            "t00",
            "wash up in the bathroom",
            (
                ReferenceStep("t00.s0", "wash your hands at the sink", 0, "sink", False),
                ReferenceStep("t00.s1", "dry your hands with the towel", 1, "towel", True),
            ),
        ),
    )
    return BenchmarkCase(
        name="tiny-gt",
        setting=Setting.GT,
        primitives=prims,
        primitive_to_object=np.array([0, 1, 2, 3, -1]),
        objects=objects,
        tasks=tasks,
    )


@pytest.fixture(scope="module")
def house_case(encoder) -> BenchmarkCase:
    case = build_house_cases(
        7, HouseConfig(), encoder, "h", n_tasks=3, settings=(Setting.REALISTIC,)
    )[0]
    return replace(case, tasks=case.tasks[:2])


def test_box_gaps_by_hand():
    mins = np.array([[0, 0, 0], [1.5, 0, 0], [0.5, 0.5, 0.5], [4, 4, 0]], dtype=float)
    maxs = mins + 1.0
    gaps = box_gaps(mins, maxs)
    assert gaps[0, 1] == pytest.approx(0.5)  # 0.5 m apart along x
    assert gaps[0, 2] == 0.0  # overlapping
    assert gaps[0, 3] == pytest.approx(np.hypot(3, 3))  # corner to corner in x and y
    np.testing.assert_allclose(gaps, gaps.T)
    assert np.all(np.diag(gaps) == 0)


def test_object_map_fuses_same_label_neighbours_only(encoder):
    # Two chair parts 0.2 m apart fuse; a chair 0.5 m further does not; an adjacent table does not;
    # the wall is structure and stays out.
    words = ["chair", "chair", "chair", "table", "wall"]
    centers = [[0, 0, 0.5], [0.7, 0, 0.5], [2.0, 0, 0.5], [0, 0.9, 0.5], [0, 3, 1.3]]
    extents = [[0.5, 0.5, 1.0]] * 3 + [[1.0, 1.0, 1.0], [4, 0.1, 2.6]]
    prims = _prims(encoder, words, centers, extents)
    bank = WordBank.build(encoder)
    objects = object_map(prims, bank)
    assert [o.label for o in objects] == ["chair", "chair", "table"]
    assert [o.primitives for o in objects] == [(10, 11), (12,), (13,)]
    assert [o.id for o in objects] == [0, 1, 2]
    fused = objects[0]
    np.testing.assert_allclose(fused.center, [0.35, 0, 0.5])
    np.testing.assert_allclose(fused.extent, [1.2, 0.5, 1.0])
    assert 0.9 < fused.confidence <= 1.0 + 1e-6  # features are the label's own embedding
    per_primitive = object_map(prims, bank, ObjectMapConfig(merge=False))
    assert [o.id for o in per_primitive] == [10, 11, 12, 13]  # ids are the primitives' ids
    with_structure = object_map(prims, bank, ObjectMapConfig(drop_structure=False))
    assert with_structure[-1].label == "wall"


def test_nearest_embedding_picks_the_max_cosine_primitive(tiny_case, encoder, llm):
    prims = tiny_case.primitives
    names = ["towel", "sink", "couch", "hand towel"]
    groundings = nearest_primitive_groundings(prims, names, encoder)
    text = normalise_rows(encoder.encode(names))
    feats = prims.features / np.linalg.norm(prims.features, axis=1, keepdims=True)
    expected = prims.ids[np.argmax(text @ feats.T, axis=1)]
    assert [g.primitives[0] for g in groundings] == expected.tolist()
    # by hand: "towel" is primitive 11 (first of the two identical towels), "sink" 10, "couch" 13.
    assert [g.primitives[0] for g in groundings[:3]] == [11, 10, 13]
    assert groundings[0].center == (0.6, 0.0, 1.0)
    assert groundings[0].confidence == pytest.approx(1.0, abs=1e-5)

    for mode in Mode:
        predicted = NearestEmbedding()(tiny_case, llm, encoder, mode)
        items = predicted.items()
        assert items
        sims = normalise_rows(encoder.encode([i.name for _, _, i in items])) @ feats.T
        for (_, _, item), row in zip(items, sims, strict=True):
            assert item.grounding.primitives == (int(prims.ids[np.argmax(row)]),)
            assert item.grounding.confidence == pytest.approx(row.max(), abs=1e-5)


class ScriptedLLM:
    """Answers ground_objects with a fixed plan, recording the tasks it was asked about."""

    spec = "scripted"

    def __init__(self, subtasks):
        self.subtasks = subtasks
        self.asked: list[str] = []

    def answer(self, query):
        assert query.name == "ground_objects"
        self.asked.append(query.fields["task"])
        ids: dict[str, int] = {}
        for obj in query.fields["objects"]:
            ids.setdefault(obj["label"], obj["id"])  # the first object of each label
        return json.dumps(
            {
                "subtasks": [
                    {"description": d, "object_ids": [ids[label] for label in labels]}
                    for d, labels in self.subtasks
                ]
            }
        )


def test_llm_baseline_maps_given_subtasks_to_the_most_similar_answer(tiny_case, encoder):
    plan = [("dry off with the towel", ["towel", "sink"]), ("wash hands in the sink", ["sink"])]
    for question, asked in ((GroundingQuestion.PER_SUBTASK, 2), (GroundingQuestion.PER_TASK, 1)):
        scripted = ScriptedLLM(plan)
        config = LLMBaselineConfig(grounding_question=question)
        predicted = FlatSceneGraphLLM(config)(tiny_case, scripted, encoder, Mode.GROUNDING)
        assert len(scripted.asked) == asked
        subs = {s.id: s for _, s in predicted.subtasks()}
        sink, towel = subs["t00.s0"].target, subs["t00.s1"].target
        assert sink.primitives == (10,)  # "wash your hands at the sink" -> the wash answer -> sink
        assert towel.primitives == (11,)  # the dry answer's main (first) object: the near towel
        scores = score_grounding_case(predicted, tiny_case)
        assert (scores.correct, scores.tasks_correct) == (2, 1)
    # Task analysis: one subtask per answered step, every object an item.
    predicted = FlatSceneGraphLLM()(tiny_case, ScriptedLLM(plan), encoder, Mode.TASK_ANALYSIS)
    (task,) = predicted.tasks
    assert task.id == "t00"
    assert [[i.name for i in s.items] for s in task.subtasks] == [["towel", "sink"], ["sink"]]
    assert task.subtasks[0].grounding.primitives == (11, 10)


@pytest.mark.parametrize("baseline", [FlatSceneGraphLLM(), PrimitivesLLM(), NearestEmbedding()])
def test_baselines_return_valid_grounded_hierarchies(baseline, house_case, encoder, llm):
    prim_ids = set(house_case.primitives.ids.tolist())
    step_ids = [s.id for _, s in house_case.steps()]
    for mode in Mode:
        predicted = baseline(house_case, llm, encoder, mode)
        again = TaskHierarchy.from_json(json.loads(json.dumps(predicted.to_json())))
        assert again.structure() == predicted.structure()
        assert [t.id for t in predicted.tasks] == [t.id for t in house_case.tasks]
        if mode is Mode.GROUNDING:
            assert [s.id for _, s in predicted.subtasks()] == step_ids
        grounded = 0
        for _, sub in predicted.subtasks():
            for item in sub.items:
                g = item.grounding
                if g is None:
                    continue
                grounded += 1
                assert g.primitives and set(g.primitives) <= prim_ids
                assert 0.0 <= g.confidence <= 1.0 + 1e-6
                rows = [
                    int(np.flatnonzero(house_case.primitives.ids == p)[0]) for p in g.primitives
                ]
                lo = house_case.primitives.mins[rows].min(axis=0)
                hi = house_case.primitives.maxs[rows].max(axis=0)
                np.testing.assert_allclose(g.center, (lo + hi) / 2, atol=1e-9)
                np.testing.assert_allclose(g.extent, hi - lo, atol=1e-9)
        assert grounded > 0
        if mode is Mode.GROUNDING:
            assert all(sub.target is not None for _, sub in predicted.subtasks())


def test_rename_tasks_keeps_structure():
    from ashita.data import Item, Subtask, Task

    h = TaskHierarchy(
        tasks=(
            Task("t0", "a", (Subtask("t0.s0", "x", (Item("t0.s0.i0", "cup"),)),)),
            Task("t1", "b", ()),
        )
    )
    renamed = rename_tasks(h, ["t00", "t01"])
    assert [t.id for t in renamed.tasks] == ["t00", "t01"]
    assert renamed.tasks[0].subtasks[0].id == "t00.s0"
    assert renamed.tasks[0].subtasks[0].items[0].id == "t00.s0.i0"
    assert renamed.tasks[0].subtasks[0].items[0].name == "cup"
    with pytest.raises(ValueError):
        rename_tasks(h, ["t00"])
