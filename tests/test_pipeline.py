"""The alternating loop (docs/method.md, sections 1 and 5) on small scenes built here, with the offline LLM."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ashita.data import Grounding, Item, Subtask, Task, TaskHierarchy
from ashita.hierarchy.refine import (
    RefineConfig,
    Refinement,
    far_subtasks,
    leave_out_far_subtasks,
    refine_hierarchy,
    suggest_items,
)
from ashita.hierarchy.scene_update import scene_hierarchy_update
from ashita.hierarchy.spatial import apply_groundings, item_spatial_priors
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode, PipelineConfig, run_pipeline
from scene_fixtures import dinner_and_bathroom, kitchen_bathroom


class ScriptedLLM:
    """An LLM answering from a script of JSON texts per question (records what it was asked)."""

    spec = "scripted"

    def __init__(self, answers):
        self.answers = answers
        self.asked = []

    def answer(self, query):
        self.asked.append(query)
        return self.answers[query.name](query.fields)


def test_grounding_mode_fills_items_and_grounds_each_subtask(encoder, llm):
    prims, owners = kitchen_bathroom()
    given = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "clean up the bathroom",
                (Subtask("t.s0", "scrub the toilet"), Subtask("t.s1", "wipe the mirror")),
            ),
        )
    )
    result = run_pipeline(prims, given, encoder, llm, mode=Mode.GROUNDING)
    subs = {s.id: s for _, s in result.hierarchy.subtasks()}
    assert subs["t.s0"].items and subs["t.s1"].items
    row = prims.index_of()
    assert {int(owners[row[p]]) for p in subs["t.s0"].target.primitives} == {11}
    assert {int(owners[row[p]]) for p in subs["t.s1"].target.primitives} == {10}
    # Grounding mode never adds subtasks.
    assert [s.id for s in result.hierarchy.tasks[0].subtasks] == ["t.s0", "t.s1"]


def test_task_analysis_loop_logs_every_round_and_is_deterministic(encoder, llm):
    prims, _ = kitchen_bathroom()
    config = PipelineConfig(iterations=3)
    first = run_pipeline(prims, dinner_and_bathroom(), encoder, llm, config)
    second = run_pipeline(prims, dinner_and_bathroom(), encoder, llm, config)
    assert 1 <= len(first.log) <= 4  # rounds, plus the final grounding of late additions
    assert [entry.iteration for entry in first.log] == list(range(1, len(first.log) + 1))
    assert first.hierarchy.to_json() == second.hierarchy.to_json()
    assert first.scene.graph.to_json() == second.scene.graph.to_json()


def test_refinement_adds_items_above_r_s_and_new_subtasks_above_r_t():
    hierarchy = dinner_and_bathroom()
    suggestions = {"dinner.s0": ("knife", "sofa"), "bath.s0": ("toilet paper",)}

    def scores(fields):
        table = {"knife": 0.95, "sofa": 0.1, "toilet paper": 0.5}
        if fields["action"] == "quick bathroom cleaning":
            table["toilet paper"] = 0.9
        return json.dumps({"scores": {item: table[item] for item in fields["items"]}})

    def steps(fields):
        assert fields["items"] == ["toilet paper"]
        return (
            '{"subtasks": [{"description": "restock the toilet paper", "items": ["toilet paper"]}]}'
        )

    llm = ScriptedLLM({"score_items": scores, "new_subtasks": steps})
    refined = refine_hierarchy(hierarchy, suggestions, llm, RefineConfig())
    assert refined.added_items == (("dinner.s0", "knife"),)
    assert refined.added_subtasks == (("bath", "restock the toilet paper", ("toilet paper",)),)
    names = {s.id: [i.name for i in s.items] for _, s in refined.hierarchy.subtasks()}
    assert names["dinner.s0"] == ["plate", "fork", "knife"]
    assert names["bath.s2"] == ["toilet paper"]
    # Without new subtasks (grounding mode) the leftovers are never offered to the task.
    llm = ScriptedLLM({"score_items": scores, "new_subtasks": steps})
    only_items = refine_hierarchy(hierarchy, suggestions, llm, RefineConfig(new_subtasks=False))
    assert not only_items.added_subtasks
    assert all(q.name == "score_items" for q in llm.asked)


def _placed(task_id, points):
    """A task with one subtask per (x, y, z) point, each with one item grounded there."""
    subs = tuple(
        Subtask(
            f"{task_id}.s{k}",
            f"step {k}",
            (Item(f"{task_id}.s{k}.i0", "cup", Grounding(p, (0.1,) * 3, 0.1, 0.9)),),
        )
        for k, p in enumerate(points)
    )
    return Task(task_id, "a task", subs)


def test_a_subtask_grounded_far_from_the_rest_of_its_task_is_left_out():
    near = [(0.0, 0.0, 0.5), (1.0, 0.0, 0.5), (0.0, 1.5, 0.5)]
    grounded = TaskHierarchy(
        tasks=(
            _placed("a", [*near, (6.0, 4.0, 0.5)]),  # nearest other step (1, 0): 6.40 m
            _placed("b", [*near, (1.0, 5.0, 0.4), (1.0, 2.0, 9.0)]),  # height does not count
            _placed("c", [(0.0, 0.0, 0.5), (9.0, 0.0, 0.5), (0.0, 9.0, 0.5)]),  # all spread out
            _placed("d", [(0.0, 0.0, 0.5), (20.0, 0.0, 0.5)]),  # two steps: nothing to judge
        )
    )
    far = far_subtasks(grounded, 5.0)
    assert far == {"a.s3": pytest.approx(np.hypot(5.0, 4.0), abs=1e-3)}
    assert set(far_subtasks(grounded, 2.9)) == {"a.s3", "b.s3"}  # b.s3: 3.0 m from (1, 2)
    assert far_subtasks(grounded, 0.0) == {}  # 0 keeps every subtask
    refinement = Refinement(grounded.ungrounded(), (), (), {})
    kept = leave_out_far_subtasks(refinement, grounded, RefineConfig(far_subtask_distance=5.0))
    assert kept.changed and [r[0] for r in kept.removed_subtasks] == ["a.s3"]
    assert [s.id for s in kept.hierarchy.tasks[0].subtasks] == ["a.s0", "a.s1", "a.s2"]
    assert [len(t.subtasks) for t in kept.hierarchy.tasks] == [3, 5, 3, 2]
    off = RefineConfig(far_subtask_distance=0.0)
    assert not leave_out_far_subtasks(refinement, grounded, off).changed
    with pytest.raises(Exception, match="far_subtask_distance"):
        RefineConfig(far_subtask_distance=-1.0)


def test_invalid_llm_answers_are_reported_not_dropped():
    hierarchy = dinner_and_bathroom()
    llm = ScriptedLLM({"score_items": lambda fields: '{"scores": {"knife": 7}}'})
    with pytest.raises(Exception, match="score"):
        refine_hierarchy(hierarchy, {"dinner.s0": ("knife",)}, llm, RefineConfig())
    assert len(llm.asked) == 3  # the question and two retries


def test_word_generator_suggests_names_of_pruned_primitives(encoder):
    prims, _ = kitchen_bathroom()
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "dry your hands",
                (Subtask("t.s0", "use a towel", (Item("t.s0.i0", "towel"),)),),
            ),
        )
    )
    scene = scene_hierarchy_update(prims, hierarchy, encoder)
    suggestions = suggest_items(
        scene.pruned_by_subtask, prims, WordBank.build(encoder), hierarchy, RefineConfig()
    )
    # The losing towel twin is pruned: its nearest word is "towel" itself, already in the subtask,
    # so it is not suggested again; anything suggested comes from the word bank.
    bank = set(WordBank.build(encoder).names)
    assert all(name in bank and name != "towel" for name in suggestions.get("t.s0", ()))


def test_spatial_priors_inherit_from_grounded_parents(encoder):
    prims, _ = kitchen_bathroom()
    hierarchy = dinner_and_bathroom()
    scene = scene_hierarchy_update(prims, hierarchy, encoder)
    grounded = apply_groundings(hierarchy, scene.groundings)
    bath = grounded.tasks[1]
    wipe = replace(bath.subtasks[1], items=(*bath.subtasks[1].items, Item("bath.s1.i9", "sponge")))
    extra = TaskHierarchy(
        tasks=(grounded.tasks[0], replace(bath, subtasks=(bath.subtasks[0], wipe)))
    )
    priors = item_spatial_priors(extra)
    # The new sponge has no grounding: it inherits the mirror-wiping subtask's place.
    np.testing.assert_allclose(
        priors["bath.s1.i9"][0], grounded.tasks[1].subtasks[1].grounding.center
    )


def test_ablation_switches_change_the_loop(encoder, llm):
    prims, _ = kitchen_bathroom()
    full = run_pipeline(prims, dinner_and_bathroom(), encoder, llm, PipelineConfig(iterations=2))
    no_refine = run_pipeline(
        prims, dinner_and_bathroom(), encoder, llm, PipelineConfig(iterations=2, refinement=False)
    )
    assert all(not e.added_items and not e.added_subtasks for e in no_refine.log)
    assert no_refine.hierarchy.structure() == dinner_and_bathroom().structure()
    assert full.config.refinement and not no_refine.config.refinement


def test_refinement_does_not_add_what_a_subtask_already_holds():
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "tidy up after dinner",
                (
                    Subtask("t.s0", "push the chairs back", (Item("t.s0.i0", "dining chair"),)),
                    Subtask("t.s1", "switch off the light", (Item("t.s1.i0", "ceiling lamp"),)),
                ),
            ),
        )
    )
    suggestions = {"t.s0": ("chair", "napkin"), "t.s1": ("lamp",)}

    def scores(fields):
        return json.dumps({"scores": {item: 0.95 for item in fields["items"]}})

    llm = ScriptedLLM({"score_items": scores})
    refined = refine_hierarchy(hierarchy, suggestions, llm, RefineConfig(new_subtasks=False))
    # "chair" and "lamp" name what the subtasks hold (a dining chair, a ceiling lamp): not added.
    assert refined.added_items == (("t.s0", "napkin"),)
    assert [q.fields["items"] for q in llm.asked] == [["napkin"]]
