"""Data-model helpers: mapping over a hierarchy, entity lookup, null-task entities, indexed scene graph."""

from __future__ import annotations

import pickle
from dataclasses import replace

import pytest

from ashita.data import Grounding, Item, Layer, SceneGraph, SceneNode, Subtask, Task, TaskHierarchy
from ashita.hierarchy.entities import EntityIndex
from ashita.hierarchy.spatial import apply_groundings


def tiny() -> TaskHierarchy:
    return TaskHierarchy(
        tasks=(
            Task(
                "t0",
                "make tea",
                (
                    Subtask("t0.s0", "boil water", (Item("t0.s0.i0", "kettle"),)),
                    Subtask("t0.s1", "pour", (Item("t0.s1.i0", "cup"), Item("t0.s1.i1", "teapot"))),
                ),
            ),
        )
    )


def grounding(x: float) -> Grounding:
    return Grounding(
        center=(x, 0.0, 0.0), extent=(1.0, 1.0, 1.0), radius=1.0, confidence=0.5, primitives=(1,)
    )


def test_entity_by_id_and_names():
    h = tiny()
    assert h.entity("t0.s1").description == "pour"
    assert h.entity("t0.s1.i1").name == "teapot"
    assert h.task("t0").description == "make tea"
    with pytest.raises(KeyError):
        h.entity("nope")
    with pytest.raises(KeyError):
        h.task("t0.s0")  # a subtask is not a task
    assert h.entity_names() == {
        "t0": "make tea",
        "t0.s0": "boil water",
        "t0.s0.i0": "kettle",
        "t0.s1": "pour",
        "t0.s1.i0": "cup",
        "t0.s1.i1": "teapot",
    }


def test_map_entities_is_bottom_up_and_leaves_the_input_alone():
    h = tiny()
    seen = []

    def on_subtask(sub: Subtask) -> Subtask:
        seen.append(tuple(i.name for i in sub.items))  # items already mapped
        return replace(sub, description=sub.description.upper())

    mapped = h.map_entities(item=lambda i: replace(i, name=i.name + "!"), subtask=on_subtask)
    assert seen == [("kettle!",), ("cup!", "teapot!")]
    assert [s.description for _, s in mapped.subtasks()] == ["BOIL WATER", "POUR"]
    assert h.entity("t0.s0.i0").name == "kettle"  # the input is unchanged
    assert mapped.structure() != h.structure()


def test_with_groundings_sets_and_clears_every_level():
    h = tiny()
    g = {"t0": grounding(0), "t0.s1": grounding(1), "t0.s1.i1": grounding(2)}
    grounded = h.with_groundings(g)
    assert grounded.entity("t0").grounding == g["t0"]
    assert grounded.entity("t0.s0").grounding is None
    assert grounded.entity("t0.s1.i1").grounding == g["t0.s1.i1"]
    assert apply_groundings(h, g) == grounded
    assert grounded.ungrounded() == h
    assert grounded.structure() == h.structure()


def test_null_entities_once_for_hierarchy_and_index():
    h = tiny()
    assert h.null_entity_ids() == frozenset()
    with_null = h.with_null_task()
    assert with_null.null_entity_ids() == {"null", "null.s0", "null.s0.i0", "null.s0.i1"}
    index = EntityIndex.build(h)
    rows = index.null_rows()
    assert {index.task_ids[r] for r in rows[3]} == {"null"}
    assert {index.subtask_ids[r] for r in rows[2]} == {"null.s0"}
    assert {index.item_ids[r] for r in rows[1]} == {"null.s0.i0", "null.s0.i1"}


def test_scene_graph_index_lookups():
    def node(nid, layer, parent=None):
        return SceneNode(
            nid, layer, nid, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), parent=parent, entity=nid
        )

    graph = SceneGraph(
        nodes=(
            node("t", Layer.TASKS),
            node("s", Layer.SUBTASKS, "t"),
            node("i1", Layer.ITEMS, "s"),
            node("i2", Layer.ITEMS, "s"),
            node("p", Layer.PRIMITIVES, "i2"),
        )
    )
    assert graph.node("i2").parent == "s"
    assert [n.id for n in graph.children("s")] == ["i1", "i2"]
    assert graph.children("p") == []
    assert [n.id for n in graph.layer(Layer.ITEMS)] == ["i1", "i2"]
    assert graph.nodes_of("s")[0].id == "s"
    with pytest.raises(KeyError):
        graph.node("x")
    # the index is a cache: equality, copies and pickling are unaffected by it
    again = pickle.loads(pickle.dumps(graph))
    assert again == graph and [n.id for n in again.children("s")] == ["i1", "i2"]
    graph.layer(Layer.ITEMS).clear()  # callers get copies, not the index
    assert len(graph.layer(Layer.ITEMS)) == 2


def test_word_bank_labels_a_scene_once_and_context_grounding_uses_the_pipelines_bank(
    encoder, monkeypatch
):
    from ashita.backends.llm import make_llm
    from ashita.demo import DEMO_TASKS, demo_scene
    from ashita.hierarchy.refine import initial_hierarchy
    from ashita.hierarchy.wordbank import WordBank
    from ashita.pipeline import run_pipeline

    prims = demo_scene()
    bank = WordBank.build(encoder)
    calls = []
    original = WordBank.nearest

    def counted(self, features, k):
        calls.append((id(self), k, len(features)))
        return original(self, features, k)

    monkeypatch.setattr(WordBank, "nearest", counted)
    labels = bank.nearest_labels(prims.features)
    assert labels == bank.nearest_labels(prims.features) and len(labels) == len(prims)
    assert len(calls) == 1  # the second call is served from the cache
    built = []
    monkeypatch.setattr(
        WordBank, "build", classmethod(lambda cls, *a, **k: built.append(1) or bank)
    )
    llm = make_llm("offline")
    run_pipeline(prims, initial_hierarchy(list(DEMO_TASKS), llm), encoder, llm, wordbank=bank)
    assert not built  # nothing rebuilt a bank: context grounding used the pipeline's
    whole_scene = [c for c in calls if c[1] == 1 and c[2] == len(prims)]
    assert len(whole_scene) == 1  # the scene was labelled once for all rounds


def test_null_entity_ids_by_id_alone():
    from ashita.data import is_null_entity_id

    ids = tiny().with_null_task().null_entity_ids()
    assert ids and all(is_null_entity_id(e) for e in ids)
    assert not any(is_null_entity_id(e) for e in tiny().entity_names())
    assert not is_null_entity_id(None) and not is_null_entity_id("nullify")
