"""Scene hierarchy update (docs/method.md, section 4) on small scenes built here, in the paper-faithful mode."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ashita.data import Item, Layer, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.hierarchy.bottom_up import (
    BottomUpConfig,
    FilterNormalisation,
    Solver,
    embedding_relevance,
    similarity_filter,
)
from ashita.hierarchy.entities import EntityIndex
from ashita.hierarchy.scene_update import (
    GroundingStrategy,
    SceneUpdateConfig,
    scene_hierarchy_update,
)
from ashita.hierarchy.spatial import spatial_likelihood, spatial_relevance
from ashita.hierarchy.top_down import build_nodes, merge_overlapping
from scene_fixtures import dinner_and_bathroom, kitchen_bathroom

PAPER = SceneUpdateConfig(grounding=GroundingStrategy.PAPER)


def object_of(prims: PrimitiveSet, owners: np.ndarray, primitive_ids) -> set[int]:
    row = prims.index_of()
    return {int(owners[row[p]]) for p in primitive_ids}


def test_each_item_grounds_to_its_object(encoder):
    prims, owners = kitchen_bathroom()
    result = scene_hierarchy_update(prims, dinner_and_bathroom(), encoder, PAPER)
    expected = {
        "dinner.s0.i0": 3,
        "dinner.s0.i1": 4,
        "dinner.s1.i0": 2,
        "bath.s0.i0": 11,
        "bath.s1.i0": 10,
    }
    for item_id, obj in expected.items():
        assert object_of(prims, owners, result.groundings[item_id].primitives) == {obj}, item_id


def test_clutter_is_never_grounded_and_filtered_before_hib(encoder):
    prims, owners = kitchen_bathroom()
    result = scene_hierarchy_update(prims, dinner_and_bathroom(), encoder, PAPER)
    kept_labels = {prims.labels[r] for r in result.bottom_up.kept_rows}
    assert "wall" not in kept_labels and "floor" not in kept_labels
    grounded = {p for g in result.groundings.values() for p in g.primitives}
    assert not object_of(prims, owners, grounded) & {100, 101}
    # Without the filter the clutter enters H-IB but is still pruned from every grounding.
    config = SceneUpdateConfig(
        bottom_up=BottomUpConfig(similarity_threshold=None), grounding=GroundingStrategy.PAPER
    )
    unfiltered = scene_hierarchy_update(prims, dinner_and_bathroom(), encoder, config)
    assert unfiltered.bottom_up.kept_rows.shape[0] == len(prims)
    grounded = {p for g in unfiltered.groundings.values() for p in g.primitives}
    assert not object_of(prims, owners, grounded) & {100, 101}


def test_generic_detections_end_in_the_null_task_and_are_pruned(encoder):
    prims, _ = kitchen_bathroom()
    rng = np.random.default_rng(1)
    generic = encoder.encode(["thing", "item", "thing"]) + 0.01 * rng.normal(
        size=(3, encoder.dim)
    ).astype(np.float32)
    prims = PrimitiveSet(
        ids=np.concatenate([prims.ids, [900, 901, 902]]),
        centers=np.vstack([prims.centers, [[5, 2, 1], [5.5, 2, 1], [4.5, 1, 1]]]),
        extents=np.vstack([prims.extents, np.full((3, 3), 0.2)]),
        features=np.vstack([prims.features, generic.astype(np.float32)]),
        encoder=prims.encoder,
        labels=(*prims.labels, "thing", "item", "thing"),
    )
    config = SceneUpdateConfig(
        bottom_up=BottomUpConfig(similarity_threshold=None), grounding=GroundingStrategy.PAPER
    )
    result = scene_hierarchy_update(prims, dinner_and_bathroom(), encoder, config)
    # They reach the null items bottom-up ...
    index = EntityIndex.build(dinner_and_bathroom())
    built = build_nodes(result.bottom_up)
    null_keys = [k for k, n in built.items() if n.level == 1 and index.is_null_item()[n.label]]
    assert null_keys, "generic primitives should form null-item nodes"
    # ... and no null node survives top-down pruning.
    assert not set(null_keys) & set(result.nodes)
    entities = {n.entity for n in result.graph.nodes if n.layer != Layer.PRIMITIVES}
    assert not {e for e in entities if e and e.startswith("null")}
    graph_prims = {
        n.primitive_id for n in result.graph.layer(Layer.PRIMITIVES) if n.parent is not None
    }
    assert not graph_prims & {900, 901, 902}


def test_two_parts_of_one_object_merge_into_one_item_with_union_box(encoder):
    prims, owners = kitchen_bathroom()
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "wash the dishes",
                (Subtask("t.s0", "rinse the plates", (Item("t.s0.i0", "sink"),)),),
            ),
        )
    )
    # Only the kitchen sink's two parts and unrelated objects: the bathroom sink removed.
    keep = np.flatnonzero(owners != 7)
    prims = prims.subset(keep)
    result = scene_hierarchy_update(prims, hierarchy, encoder, PAPER)
    grounding = result.groundings["t.s0.i0"]
    assert set(grounding.primitives) == {10, 11}  # basin and faucet
    rows = [prims.index_of()[p] for p in (10, 11)]
    lo = prims.mins[rows].min(axis=0)
    hi = prims.maxs[rows].max(axis=0)
    np.testing.assert_allclose(grounding.extent, hi - lo)
    np.testing.assert_allclose(grounding.center, prims.centers[rows].mean(axis=0))
    assert len(result.graph.layer(Layer.ITEMS)) == 1


def test_top_down_keeps_the_most_confident_node_per_entity(encoder):
    prims, owners = kitchen_bathroom()
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "dry your hands",
                (Subtask("t.s0", "use a towel", (Item("t.s0.i0", "towel"),)),),
            ),
        )
    )
    result = scene_hierarchy_update(prims, hierarchy, encoder, PAPER)
    # the towel's item nodes as they compete (after the merge of overlapping parts)
    merged = merge_overlapping(build_nodes(result.bottom_up), prims, result.bottom_up.kept_rows)
    item_keys = [k for k, n in merged.items() if n.level == 1 and n.label == 0]
    kept = [k for k in item_keys if k in result.nodes]
    assert len(kept) == 1
    marg = result.bottom_up.p_x @ result.bottom_up.p_t_given_x[0]
    conf = [merged[k].p_t[0] * merged[k].mass / marg[0] for k in item_keys]
    assert kept[0] == item_keys[int(np.argmax(conf))]
    assert result.groundings["t.s0.i0"].confidence == pytest.approx(max(conf))
    # The twin towel that lost is reported as pruned for the subtask (refinement input).
    assert result.pruned_by_subtask["t.s0"]


def twins_hierarchy() -> TaskHierarchy:
    return TaskHierarchy(
        tasks=(
            Task(
                "t",
                "freshen up",
                (
                    Subtask(
                        "t.s0",
                        "wash your hands",
                        (Item("t.s0.i0", "sink"), Item("t.s0.i1", "towel")),
                    ),
                ),
            ),
        )
    )


def test_recursive_ib_and_no_pruning_change_the_output(encoder):
    prims, owners = kitchen_bathroom()
    base = scene_hierarchy_update(prims, twins_hierarchy(), encoder, PAPER)
    no_prune = scene_hierarchy_update(
        prims,
        twins_hierarchy(),
        encoder,
        SceneUpdateConfig(top_down=False, grounding=GroundingStrategy.PAPER),
    )
    # H-IB clusters by p(t|x) alone, so both sinks share one cluster; top-down primitive pruning
    # keeps one sink (most confident plus what intersects it), without pruning the box spans rooms.
    assert object_of(prims, owners, base.groundings["t.s0.i0"].primitives) in ({1}, {7})
    assert object_of(prims, owners, no_prune.groundings["t.s0.i0"].primitives) == {1, 7}
    assert no_prune.groundings["t.s0.i0"].extent[0] > 5.0
    assert len(base.graph.layer(Layer.ITEMS)) == 2
    recursive = scene_hierarchy_update(
        prims,
        twins_hierarchy(),
        encoder,
        SceneUpdateConfig(
            bottom_up=BottomUpConfig(solver=Solver.RECURSIVE_IB), grounding=GroundingStrategy.PAPER
        ),
    )
    # Recursive IB solves each level alone (three plain IBs, no higher-level divergence terms): a
    # different computation. Finding: with a tree-shaped hierarchy (0/1 chain) its groundings agree
    # with H-IB's on every small scene we built; the benchmark measures it on whole houses.
    assert recursive.bottom_up.iterations != base.bottom_up.iterations
    assert len(recursive.bottom_up.levels) == 3
    assert object_of(prims, owners, recursive.groundings["t.s0.i0"].primitives) in ({1}, {7})


def test_similarity_filter_is_scale_free():
    sims = np.array([[0.1, 0.9], [0.2, 0.3], [0.85, 0.0], [0.3, 0.6]])
    relevant = np.array([True, True])
    # Scene-wide: min 0, max 0.9 -> normalised best per row 1.0, 0.33, 0.94, 0.67.
    scene = similarity_filter(sims, relevant, 0.8, FilterNormalisation.SCENE)
    np.testing.assert_array_equal(scene, [True, False, True, False])
    np.testing.assert_array_equal(
        similarity_filter(sims * 0.1 + 3, relevant, 0.8, FilterNormalisation.SCENE), scene
    )
    # Per item: column 0 spans [0.1, 0.85], column 1 [0, 0.9]; row 3 has (0.27, 0.67): dropped.
    per_item = similarity_filter(sims, relevant, 0.8)
    np.testing.assert_array_equal(per_item, [True, False, True, False])
    # A weakly matched item keeps its best primitive per item, not scene-wide.
    weak = np.array([[0.95, 0.1], [0.9, 0.4], [0.0, 0.5]])
    np.testing.assert_array_equal(similarity_filter(weak, relevant, 0.8), [True, True, True])
    np.testing.assert_array_equal(
        similarity_filter(weak, relevant, 0.8, FilterNormalisation.SCENE), [True, True, False]
    )


def test_embedding_relevance_is_a_softmax():
    p = embedding_relevance(np.array([[0.0, np.log(3) * 0.1]]), 0.1)
    np.testing.assert_allclose(p, [[0.25, 0.75]])


def test_spatial_likelihood_and_relevance_follow_spec():
    centers = np.array([[0.0, 0, 0], [0.5, 0, 0], [3.0, 0, 0]])
    weights = spatial_likelihood(centers, np.zeros(3), 1.0)
    raw = np.array([1.0, 1.0, np.exp(-4.0)])
    np.testing.assert_allclose(weights, raw / raw.sum())
    # A tiny radius far from every primitive must not underflow to 0 / 0.
    far = spatial_likelihood(centers + 100.0, np.zeros(3), 0.01)
    assert np.all(np.isfinite(far)) and far.sum() == pytest.approx(1.0)
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "task",
                (Subtask("t.s0", "step", (Item("t.s0.i0", "a"), Item("t.s0.i1", "b"))),),
            ),
        )
    )
    index = EntityIndex.build(hierarchy)
    p_e = np.full((3, len(index.item_ids)), 1.0 / len(index.item_ids))
    p = spatial_relevance(p_e, centers, index, {"t.s0.i0": (np.zeros(3), 1.0)})
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    # The grounded item gains near its place and loses far away; ungrounded items stay equal.
    assert p[0, 0] > p[0, 1] and p[2, 0] < p[2, 1]
    np.testing.assert_allclose(p[:, 1], p[:, 2])


def test_hierarchy_without_items_is_refused(encoder):
    prims, _ = kitchen_bathroom()
    empty = TaskHierarchy(tasks=(Task("t", "task", (Subtask("t.s0", "step"),)),))
    with pytest.raises(Exception, match="no items"):
        scene_hierarchy_update(prims, empty, encoder)


def test_subtask_without_items_is_left_ungrounded(encoder):
    prims, _ = kitchen_bathroom()
    h = dinner_and_bathroom()
    tasks = list(h.tasks)
    tasks[1] = replace(
        tasks[1], subtasks=(*tasks[1].subtasks, Subtask("bath.s2", "open the window"))
    )
    result = scene_hierarchy_update(prims, TaskHierarchy(tasks=tuple(tasks)), encoder, PAPER)
    assert "bath.s2" not in result.groundings
