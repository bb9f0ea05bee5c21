"""Relational context grounding (issue 13): coreference chains, "the other", landmarks, superlatives."""

from __future__ import annotations

import numpy as np
import pytest

from ashita.data import Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.hierarchy.context import ContextConfig
from ashita.hierarchy.references import parse_reference
from ashita.hierarchy.relational import ItemSlot, build_chains, choose_with_relations
from ashita.hierarchy.scene_update import (
    GroundingStrategy,
    SceneUpdateConfig,
    scene_hierarchy_update,
)


def slot(step, name, text, positions, unary=None):
    pos = np.asarray(positions, float)
    return ItemSlot(
        step=step,
        name=name,
        unary=np.zeros(len(pos)) if unary is None else np.asarray(unary, float),
        positions=pos,
        mins=pos - 0.2,
        maxs=pos + 0.2,
        reference=parse_reference(text),
    )


def test_chains_tie_same_words_and_split_on_other():
    two = [[0, 0, 0], [5, 0, 0]]
    slots = [
        slot(0, "sink", "go to the sink", two),
        slot(1, "sink", "turn on the sink again", two),
        slot(2, "sink", "now check the other sink", two),
        slot(3, "sink", "go back to the sink", two),
    ]
    chains, must, _ = build_chains(slots, coreference=True, distinct_twins=True)
    assert chains == [[0, 1], [2, 3]]
    assert must[1] == {0}
    old, _, should = build_chains(slots, coreference=False, distinct_twins=True)
    assert old == [[0], [1], [2], [3]] and should[1] == {0}


def test_other_takes_the_other_instance_and_revisits_keep_theirs():
    two = [[0, 0, 0], [5, 0, 0]]
    slots = [
        slot(0, "sink", "go to the sink", two, unary=[0.0, -0.1]),
        slot(1, "sink", "now check the other sink", two),
        slot(2, "sink", "go back to the sink", two),
    ]
    picks, posteriors = choose_with_relations(slots, sigma=1.0, cap=4.5, refine_steps=5)
    assert picks[0] != picks[1] and picks[2] == picks[1]
    assert all(0 < p <= 1 for p in posteriors)


def test_nearest_is_measured_from_the_previous_step():
    slots = [
        slot(0, "desk", "go to the desk", [[10, 0, 0]]),
        slot(1, "trash can", "find the closest trash can", [[0, 0, 0], [9, 0, 0]]),
    ]
    picks, _ = choose_with_relations(slots, sigma=1.0, cap=4.5, refine_steps=5)
    assert picks[1] == 1
    slots[1] = slot(1, "trash can", "find the farthest trash can", [[0, 0, 0], [9, 0, 0]])
    picks, _ = choose_with_relations(slots, sigma=1.0, cap=4.5, refine_steps=5)
    assert picks[1] == 0


def lamp_scene(encoder) -> PrimitiveSet:
    """Two nightstands with a lamp each, and a desk; one lamp stands on the desk side."""
    labels = ["lamp", "lamp", "nightstand", "desk"]
    centers = [[0.0, 0.0, 0.75], [1.6, 0.0, 0.95], [0.0, 0.0, 0.3], [1.6, 0.0, 0.4]]
    extents = [[0.3, 0.3, 0.3], [0.3, 0.3, 0.3], [0.5, 0.4, 0.6], [1.2, 0.6, 0.8]]
    return PrimitiveSet(
        ids=np.arange(4),
        centers=np.asarray(centers),
        extents=np.asarray(extents),
        features=np.asarray(encoder.encode(labels), dtype=np.float32),
        encoder=encoder.spec,
        name="lamps",
        labels=tuple(labels),
    )


def lamp_task(text: str) -> TaskHierarchy:
    return TaskHierarchy(
        tasks=(Task("t", "tidy up", (Subtask("t.s0", text, (Item("t.s0.i0", "lamp"),)),)),)
    )


@pytest.mark.parametrize(
    "text,expected",
    [("switch off the lamp on the nightstand", 0), ("switch off the lamp on the desk", 1)],
)
def test_landmarks_pick_the_instance(encoder, text, expected):
    prims = lamp_scene(encoder)
    config = SceneUpdateConfig(grounding=GroundingStrategy.CONTEXT)
    result = scene_hierarchy_update(prims, lamp_task(text), encoder, config)
    assert result.groundings["t.s0.i0"].primitives == (expected,)
    off = SceneUpdateConfig(
        grounding=GroundingStrategy.CONTEXT, context=ContextConfig(relations=False)
    )
    # without relations both lamps tie; the choice no longer depends on the text
    a = scene_hierarchy_update(
        prims, lamp_task("switch off the lamp on the nightstand"), encoder, off
    )
    b = scene_hierarchy_update(prims, lamp_task("switch off the lamp on the desk"), encoder, off)
    assert a.groundings["t.s0.i0"].primitives == b.groundings["t.s0.i0"].primitives


class _Stop(Exception):
    pass


@pytest.mark.parametrize(
    "mode,in_analysis,expected",
    [("grounding", False, True), ("task-analysis", False, False), ("task-analysis", True, True)],
)
def test_relations_read_given_steps_only_unless_asked(monkeypatch, mode, in_analysis, expected):
    import ashita.pipeline as pipeline
    from ashita.hierarchy.absence import AbsenceConfig
    from ashita.pipeline import Mode, PipelineConfig, run_pipeline

    seen = {}

    def capture(prims, hierarchy, encoder, config, *args, **kwargs):
        seen["relations"] = config.context.relations
        seen["coreference"] = config.context.coreference
        raise _Stop

    monkeypatch.setattr(pipeline, "scene_hierarchy_update", capture)
    monkeypatch.setattr(pipeline, "complete_items", lambda h, llm: h)
    context = ContextConfig(text_in_analysis=in_analysis)
    config = PipelineConfig(
        scene=SceneUpdateConfig(grounding=GroundingStrategy.CONTEXT, context=context),
        refinement=False,
        absence=AbsenceConfig(enabled=False, calibrate=False),
    )
    with pytest.raises(_Stop):
        run_pipeline(None, lamp_task("go to the lamp"), None, None, config, mode=Mode(mode))
    assert seen["relations"] is expected and seen["coreference"] is expected
