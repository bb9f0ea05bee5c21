"""Top-down pruning's steps on tiny hand-made node tables (merge, null pruning, most confident per
entity, primitive pruning), apart from the pipeline."""

from __future__ import annotations

import numpy as np

from ashita.data import Layer, PrimitiveSet
from ashita.hierarchy.top_down import (
    Node,
    keep_most_confident,
    merge_overlapping,
    prune_null,
    prune_primitives,
    top_level,
)


def prims_at(centers, size: float = 1.0) -> PrimitiveSet:
    n = len(centers)
    return PrimitiveSet(
        ids=np.arange(100, 100 + n, dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64),
        extents=np.full((n, 3), size),
        features=np.eye(n, 4, dtype=np.float32) + 0.1,
        encoder="wordllama:l2_supercat_256",
    )


def node(level, label, children, parent=None, mass=0.25, p_t=None, primitives=()):
    return Node(
        level=level,
        label=label,
        mass=mass,
        p_t=np.asarray(p_t if p_t is not None else [1.0, 0.0]),
        children=list(children),
        parent=parent,
        primitives=list(primitives),
    )


def two_levels() -> list[Node]:
    """Items 0, 1 (label 0, boxes overlap), item 2 (label 0, far away), item 3 (label 1); one
    subtask node over each item. Primitive rows = kept positions 0..4 (item 0 holds two)."""
    return [
        node(1, 0, [0, 1], parent=4, mass=0.4, primitives=[0, 1]),
        node(1, 0, [2], parent=5, mass=0.2, p_t=[0.5, 0.5], primitives=[2]),
        node(1, 0, [3], parent=6, primitives=[3]),
        node(1, 1, [4], parent=7, p_t=[0.0, 1.0], primitives=[4]),
        node(2, 0, [0], primitives=[0, 1]),
        node(2, 0, [1], primitives=[2]),
        node(2, 0, [2], primitives=[3]),
        node(2, 1, [3], p_t=[0.0, 1.0], primitives=[4]),
    ]


PRIMS = prims_at([[0, 0, 0], [0.5, 0, 0], [1.2, 0, 0], [9, 0, 0], [20, 0, 0]])
KEPT = np.arange(5)


def test_top_level_counts_the_levels():
    assert top_level(two_levels()) == 2 and top_level([]) == 0
    assert Layer(2) is Layer.SUBTASKS and Layer(2).prefix == "s"


def test_merge_joins_same_label_overlapping_nodes_transitively():
    before = two_levels()
    nodes = merge_overlapping(before, PRIMS, KEPT)
    # a new table: the input is untouched
    assert all(n.alive for n in before) and before[0].children == [0, 1] and before[0].mass == 0.4
    # item 1's box (1.2 +- 0.5) touches item 0's (0 .. 0.5 +- 0.5): merged into the heavier root 0
    assert nodes[0].alive and not nodes[1].alive and nodes[2].alive and nodes[3].alive
    assert nodes[0].children == [0, 1, 2] and nodes[0].primitives == [0, 1, 2]
    assert np.isclose(nodes[0].mass, 0.6)
    assert np.allclose(
        nodes[0].p_t, (np.array([1.0, 0.0]) * 0.4 + np.array([0.5, 0.5]) * 0.2) / 0.6
    )
    # the merged item hangs under the heavier part's subtask node; the other subtask node is left
    # without children or primitives (primitive pruning drops it later)
    assert nodes[0].parent == 4 and nodes[4].children == [0] and nodes[4].primitives == [0, 1, 2]
    assert nodes[5].children == [] and nodes[5].primitives == []


def test_null_pruning_removes_null_nodes_and_their_descendants():
    nodes = prune_null(two_levels(), {2: {1}, 1: set()})  # subtask label 1 is the null subtask
    assert not nodes[7].alive and not nodes[3].alive  # the subtask node and its item
    assert all(nodes[k].alive for k in (0, 1, 2, 4, 5, 6))


def test_keep_most_confident_prunes_the_rest_top_level_first():
    nodes = two_levels()
    nodes[5].mass = 0.9  # the most confident node of subtask 0
    marginals = [np.array([0.5, 0.5]), np.array([0.5, 0.5])]
    nodes = keep_most_confident(nodes, marginals)
    assert [k for k, n in enumerate(nodes) if n.alive] == [1, 3, 5, 7]


def test_primitive_pruning_keeps_the_best_primitive_and_those_touching_it():
    prims = prims_at([[0, 0, 0], [0.8, 0, 0], [3, 0, 0]], size=1.0)
    nodes = [node(1, 0, [0, 1, 2], parent=1), node(2, 0, [0])]
    relevance = np.array([[0.2, 0.8], [0.9, 0.1], [0.95, 0.05]])  # row 2 is the best for label 0
    nodes = prune_primitives(nodes, np.arange(3), prims, relevance)
    assert nodes[0].children == [2] and nodes[0].primitives == [2]
    relevance[2, 0] = 0.1  # now row 1 is the best: row 0 touches it, row 2 does not
    nodes = prune_primitives(
        [node(1, 0, [0, 1, 2], parent=1), node(2, 0, [0])], np.arange(3), prims, relevance
    )
    assert nodes[0].children == [0, 1] and nodes[1].primitives == [0, 1]


def test_nodes_left_without_children_are_pruned():
    prims = prims_at([[0, 0, 0]])
    nodes = [node(1, 0, [0], parent=1), node(2, 0, [0])]
    nodes[0].alive = False  # its only item is gone
    nodes = prune_primitives(nodes, np.arange(1), prims, np.array([[1.0, 0.0]]))
    assert not nodes[1].alive and nodes[1].children == []
