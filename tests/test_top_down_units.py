"""Top-down pruning's steps on tiny hand-made node tables (merge, null pruning, most confident per
entity, primitive pruning), apart from the pipeline. Each step returns a new table of frozen nodes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ashita.data import Layer, PrimitiveSet
from ashita.hierarchy.top_down import (
    Node,
    NodeTable,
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
        children=tuple(children),
        parent=parent,
        primitives=tuple(primitives),
    )


def two_levels() -> NodeTable:
    """Items 0, 1 (label 0, boxes overlap), item 2 (label 0, far away), item 3 (label 1); one
    subtask node over each item. Primitive rows = kept positions 0..4 (item 0 holds two)."""
    return NodeTable(
        enumerate(
            [
                node(1, 0, [0, 1], parent=4, mass=0.4, primitives=[0, 1]),
                node(1, 0, [2], parent=5, mass=0.2, p_t=[0.5, 0.5], primitives=[2]),
                node(1, 0, [3], parent=6, primitives=[3]),
                node(1, 1, [4], parent=7, p_t=[0.0, 1.0], primitives=[4]),
                node(2, 0, [0], primitives=[0, 1]),
                node(2, 0, [1], primitives=[2]),
                node(2, 0, [2], primitives=[3]),
                node(2, 1, [3], p_t=[0.0, 1.0], primitives=[4]),
            ]
        )
    )


PRIMS = prims_at([[0, 0, 0], [0.5, 0, 0], [1.2, 0, 0], [9, 0, 0], [20, 0, 0]])
KEPT = np.arange(5)


def test_nodes_and_tables_are_immutable():
    table = two_levels()
    with pytest.raises(dataclasses.FrozenInstanceError):
        table[0].mass = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        table[0].p_t[0] = 0.5  # read-only
    with pytest.raises(TypeError):
        table[0] = table[1]  # type: ignore[index]
    # a caller's array is copied, not frozen under them
    mine = np.array([1.0, 0.0])
    frozen = node(1, 0, [0], p_t=mine)
    mine[0] = 0.0
    assert frozen.p_t[0] == 1.0 and mine.flags.writeable


def test_top_level_counts_the_levels():
    assert two_levels().top_level() == 2 and top_level(NodeTable()) == 0
    assert list(two_levels().levels()) == [1, 2]
    assert Layer(2) is Layer.SUBTASKS and Layer(2).prefix == "s"


def test_merge_joins_same_label_overlapping_nodes_transitively():
    before = two_levels()
    nodes = merge_overlapping(before, PRIMS, KEPT)
    # a new table: the input is untouched
    assert len(before) == 8 and before[0].children == (0, 1) and before[0].mass == 0.4
    # item 1's box (1.2 +- 0.5) touches item 0's (0 .. 0.5 +- 0.5): merged into the first, 0
    assert list(nodes) == [0, 2, 3, 4, 5, 6, 7]
    assert nodes[0].children == (0, 1, 2) and nodes[0].primitives == (0, 1, 2)
    assert np.isclose(nodes[0].mass, 0.6)
    assert np.allclose(
        nodes[0].p_t, (np.array([1.0, 0.0]) * 0.4 + np.array([0.5, 0.5]) * 0.2) / 0.6
    )
    # the merged item hangs under the heavier part's subtask node; the other subtask node is left
    # without children or primitives (primitive pruning drops it later)
    assert nodes[0].parent == 4 and nodes[4].children == (0,) and nodes[4].primitives == (0, 1, 2)
    assert nodes[5].children == () and nodes[5].primitives == ()
    # the far item 2 and the other label are untouched (the very same node objects)
    assert nodes[2] is before[2] and nodes[3] is before[3]


def test_merge_follows_the_heavier_part_and_merges_the_level_above():
    # item 1 is heavier: the merged item moves under item 1's subtask node (3)
    table = NodeTable(
        enumerate(
            [
                node(1, 0, [0], parent=2, mass=0.1, primitives=[0]),
                node(1, 0, [1], parent=3, mass=0.3, primitives=[1]),
                node(2, 0, [0], mass=0.2, primitives=[0]),
                node(2, 0, [1], mass=0.5, primitives=[1]),
            ]
        )
    )
    prims = prims_at([[0, 0, 0], [0.5, 0, 0]])
    nodes = merge_overlapping(table, prims, np.arange(2))
    # level 1: item 1 folds into item 0, which moves to subtask 3 and leaves subtask 2 empty, so
    # subtask 2 has no box and does not merge
    assert list(nodes) == [0, 2, 3]
    assert nodes[0].parent == 3 and nodes[3].children == (0,) and nodes[2].children == ()
    assert np.isclose(nodes[0].mass, 0.4) and nodes[3].primitives == (0, 1)


def test_merge_at_a_higher_level_moves_the_children():
    # two subtask nodes of one label over distinct items whose boxes overlap: one subtask node
    # remains and both items hang under it
    table = NodeTable(
        enumerate(
            [
                node(1, 0, [0], parent=2, primitives=[0]),
                node(1, 1, [1], parent=3, p_t=[0.0, 1.0], primitives=[1]),
                node(2, 0, [0], parent=4, mass=0.3, primitives=[0]),
                node(2, 0, [1], parent=5, mass=0.2, primitives=[1]),
                node(3, 0, [2], primitives=[0]),
                node(3, 0, [3], primitives=[1]),
            ]
        )
    )
    prims = prims_at([[0, 0, 0], [0.5, 0, 0]])
    nodes = merge_overlapping(table, prims, np.arange(2))
    assert nodes[0].parent == 2 and nodes[1].parent == 2 and nodes[2].children == (0, 1)
    # the task node above the merged-away subtask is left empty (no box: it merges with nothing)
    assert 3 not in nodes and nodes[5].children == () and nodes[5].primitives == ()
    assert nodes[4].children == (2,) and nodes[4].primitives == (0, 1)


def test_null_pruning_removes_null_nodes_and_their_descendants():
    before = two_levels()
    nodes = prune_null(before, {2: {1}, 1: set()})  # subtask label 1 is the null subtask
    assert 7 not in nodes and 3 not in nodes  # the subtask node and its item
    assert list(nodes) == [0, 1, 2, 4, 5, 6]
    assert len(before) == 8  # the input is untouched
    # a null item alone: its subtask node stays, with no children left (and no primitives)
    nodes = prune_null(before, {1: {1}})
    assert 3 not in nodes and nodes[7].children == () and nodes[7].primitives == ()


def test_keep_most_confident_prunes_the_rest_top_level_first():
    table = dict(two_levels())
    table[5] = dataclasses.replace(table[5], mass=0.9)  # the most confident node of subtask 0
    marginals = [np.array([0.5, 0.5]), np.array([0.5, 0.5])]
    nodes = keep_most_confident(NodeTable(table), marginals)
    # subtask level first: 5 and 7 win their labels, 4 and 6 go with their items 0 and 2; then
    # among the items left, 1 (label 0) and 3 (label 1) are alone
    assert list(nodes) == [1, 3, 5, 7]


def test_keep_most_confident_prefers_a_node_with_primitives():
    # Node 0 is more confident but was emptied (no children, no primitives): node 1 stands.
    table = NodeTable(
        enumerate([node(1, 0, [], mass=0.9), node(1, 0, [1], mass=0.1, primitives=[1])])
    )
    assert list(keep_most_confident(table, [np.array([0.5, 0.5])])) == [1]


def test_keep_most_confident_breaks_ties_by_key():
    table = NodeTable(enumerate([node(1, 0, [0]), node(1, 0, [1])]))
    assert list(keep_most_confident(table, [np.array([0.5, 0.5])])) == [0]


def test_primitive_pruning_keeps_the_best_primitive_and_those_touching_it():
    prims = prims_at([[0, 0, 0], [0.8, 0, 0], [3, 0, 0]], size=1.0)
    table = NodeTable(enumerate([node(1, 0, [0, 1, 2], parent=1), node(2, 0, [0])]))
    relevance = np.array([[0.2, 0.8], [0.9, 0.1], [0.95, 0.05]])  # row 2 is the best for label 0
    nodes = prune_primitives(table, np.arange(3), prims, relevance)
    assert nodes[0].children == (2,) and nodes[0].primitives == (2,)
    assert table[0].children == (0, 1, 2)  # the input is untouched
    relevance[2, 0] = 0.1  # now row 1 is the best: row 0 touches it, row 2 does not
    nodes = prune_primitives(table, np.arange(3), prims, relevance)
    assert nodes[0].children == (0, 1) and nodes[1].primitives == (0, 1)


def test_primitive_pruning_maps_kept_positions_to_scene_rows():
    # kept position c is scene row kept_rows[c]: the boxes and relevance are the scene rows'
    prims = prims_at([[50, 0, 0], [0, 0, 0], [9, 0, 0]])
    kept_rows = np.array([1, 2])
    table = NodeTable(enumerate([node(1, 0, [0, 1], parent=1), node(2, 0, [0])]))
    relevance = np.array([[1.0, 0.0], [0.2, 0.8], [0.9, 0.1]])  # scene row 2 is the best
    nodes = prune_primitives(table, kept_rows, prims, relevance)
    assert nodes[0].children == (1,) and nodes[0].primitives == (2,) == nodes[1].primitives


def test_nodes_left_without_children_are_pruned_up_the_levels():
    prims = prims_at([[0, 0, 0], [5, 0, 0]])
    table = NodeTable(
        enumerate(
            [
                node(1, 0, [0], parent=2),
                node(1, 1, [1], parent=3, p_t=[0.0, 1.0]),
                node(2, 0, [0], parent=4),
                node(2, 1, [1], parent=5),
                node(3, 0, [2]),
                node(3, 1, [3]),
            ]
        )
    )
    # item 1 is gone (say, null-pruned on its own): its subtask 3 and task 5 go with it
    without_item = NodeTable((k, n) for k, n in table.items() if k != 1)
    relevance = np.array([[1.0, 0.0], [0.0, 1.0]])
    nodes = prune_primitives(without_item, np.arange(2), prims, relevance)
    assert list(nodes) == [0, 2, 4]
    assert nodes[4].primitives == (0,) and nodes[2].children == (0,)


def test_four_levels_work_the_same():
    # nothing assumes three levels: a fourth level of two nodes, one over each task node
    table = NodeTable(
        enumerate(
            [
                node(1, 0, [0], parent=2, primitives=[0]),
                node(1, 0, [1], parent=3, mass=0.1, primitives=[1]),
                node(2, 0, [0], parent=4, primitives=[0]),
                node(2, 1, [1], parent=5, p_t=[0.0, 1.0], primitives=[1]),
                node(3, 0, [2], parent=6, primitives=[0]),
                node(3, 1, [3], parent=7, p_t=[0.0, 1.0], primitives=[1]),
                node(4, 0, [4], primitives=[0]),
                node(4, 1, [5], p_t=[0.0, 1.0], primitives=[1]),
            ]
        )
    )
    assert table.top_level() == 4
    nodes = prune_null(table, {4: {1}})  # level-4 label 1 is null: its whole branch goes
    assert list(nodes) == [0, 2, 4, 6]
    marginals = [np.array([0.5, 0.5])] * 4
    # levels 4, 3 and 2 hold one node per label; at level 1 item 1 (mass 0.1) loses to item 0,
    # and its subtask node 3 stays, empty, until primitive pruning
    assert list(keep_most_confident(table, marginals)) == [0, 2, 3, 4, 5, 6, 7]
    pruned = prune_primitives(
        NodeTable((k, n) for k, n in table.items() if k != 1),
        np.arange(2),
        prims_at([[0, 0, 0], [4, 0, 0]]),
        np.array([[1.0, 0.0], [1.0, 0.0]]),
    )
    assert list(pruned) == [0, 2, 4, 6]  # subtask 3 lost its item; task 5 and node 7 follow
