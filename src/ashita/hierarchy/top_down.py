"""Scene-graph nodes from the bottom-up H-IB result, and top-down pruning (docs/method.md, section 4).

Every step is a pure function from one `NodeTable` to a new one: frozen `Node`s, pruned nodes simply
absent. A node's `level` k is H-IB level k and scene-graph layer `Layer(k)`; the steps loop over
`table.levels()`, so they work for any number of levels.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from ashita.data import Grounding, Layer, PrimitiveSet, SceneGraph, SceneNode
from ashita.hierarchy.bottom_up import BottomUp
from ashita.hierarchy.entities import EntityIndex


@dataclass(frozen=True, eq=False)
class Node:
    """One scene-graph node before it becomes a `SceneNode` (immutable; `p_t` is read-only).

    `children` are kept-primitive positions (level 1: rows of `BottomUp.kept_rows`) or node keys of
    the level below; `primitives` are the scene rows of the node's descendant primitives.
    """

    level: int
    label: int
    mass: float
    p_t: np.ndarray
    children: tuple[int, ...]
    parent: int | None = None
    primitives: tuple[int, ...] = ()
    fixed_confidence: float | None = None
    """Set by context grounding instead of p(s | t)."""

    def __post_init__(self) -> None:
        p_t = np.asarray(self.p_t)
        if p_t.flags.writeable:
            p_t = p_t.copy()
            p_t.flags.writeable = False
        object.__setattr__(self, "p_t", p_t)
        object.__setattr__(self, "children", tuple(self.children))
        object.__setattr__(self, "primitives", tuple(self.primitives))


class NodeTable(Mapping[int, Node]):
    """An immutable table of nodes by key (ascending); a pruned node is absent, the others keep the
    keys they were built with (the scene graph's node ids derive from them)."""

    __slots__ = ("_nodes",)

    def __init__(self, nodes: Mapping[int, Node] | Iterable[tuple[int, Node]] = ()) -> None:
        items = nodes.items() if isinstance(nodes, Mapping) else nodes
        self._nodes: dict[int, Node] = dict(sorted(items, key=lambda kv: kv[0]))

    def __getitem__(self, key: int) -> Node:
        return self._nodes[key]

    def __iter__(self) -> Iterator[int]:
        return iter(self._nodes)

    def __len__(self) -> int:
        return len(self._nodes)

    def __repr__(self) -> str:
        return f"NodeTable({len(self)} nodes, levels {list(self.levels())})"

    def top_level(self) -> int:
        """The highest level among the nodes (3 for items, subtasks, tasks; 0 without nodes)."""
        return top_level(self._nodes)

    def levels(self) -> range:
        """1, 2, ..., top_level()."""
        return range(1, self.top_level() + 1)

    def at_level(self, level: int) -> list[int]:
        """Keys of the nodes of one level, ascending."""
        return [k for k, n in self._nodes.items() if n.level == level]

    def descendants(self, keys: Iterable[int]) -> set[int]:
        """`keys` and every node below them (level-1 children are primitives, not nodes)."""
        found: set[int] = set()
        stack = [k for k in keys if k in self._nodes]
        while stack:
            k = stack.pop()
            if k in found:
                continue
            found.add(k)
            node = self._nodes[k]
            if node.level > 1:
                stack.extend(c for c in node.children if c in self._nodes)
        return found

    def without(self, keys: Iterable[int]) -> NodeTable:
        """A new table without `keys` and their descendants; the others' child lists and the
        primitives of higher levels follow. Nodes left without children stay: `prune_primitives`
        removes them at the end, as the paper's order does."""
        gone = self.descendants(keys)
        if not gone:
            return self
        work = {k: n for k, n in self._nodes.items() if k not in gone}
        for k, n in work.items():
            if n.level > 1 and any(c not in work for c in n.children):
                work[k] = replace(n, children=tuple(c for c in n.children if c in work))
        return NodeTable(_with_primitives(work, None))


def top_level(nodes: Mapping[int, Node]) -> int:
    """The highest level among the nodes (3 for items, subtasks, tasks; 0 without nodes)."""
    return max((n.level for n in nodes.values()), default=0)


def _with_primitives(work: dict[int, Node], kept_rows: np.ndarray | None) -> dict[int, Node]:
    """`work` with every node's `primitives` recomputed from its children, level by level (level 1
    from `kept_rows`; None leaves level 1 as it is)."""
    for level in range(1, top_level(work) + 1):
        if level == 1 and kept_rows is None:
            continue
        for k, node in work.items():
            if node.level != level:
                continue
            if level == 1:
                assert kept_rows is not None
                prims = tuple(sorted(int(kept_rows[c]) for c in node.children))
            else:
                prims = tuple(sorted(p for c in node.children for p in work[c].primitives))
            if prims != node.primitives:
                work[k] = replace(node, primitives=prims)
    return work


@dataclass(frozen=True)
class SceneHierarchy:
    """The task-driven scene graph of one scene hierarchy update and what grounding needs of it."""

    graph: SceneGraph
    groundings: dict[str, Grounding]
    pruned_by_subtask: dict[str, tuple[int, ...]]
    """Per subtask id: primitive ids bottom-up assigned to it that top-down pruning removed."""
    bottom_up: BottomUp
    nodes: NodeTable
    """The nodes the graph was made of (after top-down pruning; `build_nodes(bottom_up)` gives
    the table before it)."""


def build_nodes(bu: BottomUp) -> NodeTable:
    """One node per used active cluster of each level; edges by argmax (docs/method.md, section 4, step 4)."""
    fields: list[dict] = []  # the nodes' fields, keyed by position, frozen at the end
    member_key: dict[int, int] = {
        m: m for m in range(bu.kept_rows.shape[0])
    }  # active member index -> node key (level 0: kept primitive position)
    for level_index, view in enumerate(bu.levels):
        level = level_index + 1
        key_of_cluster: dict[int, int] = {}
        for member, node_key in member_key.items():
            cluster = int(view.assignment[member])
            if cluster not in key_of_cluster:
                key_of_cluster[cluster] = len(fields)
                fields.append(
                    {
                        "level": level,
                        "label": int(np.argmax(view.p_t_given_s[cluster])),
                        "mass": float(view.p_s[cluster]),
                        "p_t": view.p_t_given_s[cluster],  # Node keeps a read-only copy
                        "children": [],
                        "parent": None,
                    }
                )
            key = key_of_cluster[cluster]
            fields[key]["children"].append(node_key)
            if level > 1:
                fields[node_key]["parent"] = key
        member_key = dict(key_of_cluster)
    work = {k: Node(**f) for k, f in enumerate(fields)}
    return NodeTable(_with_primitives(work, bu.kept_rows))


def node_box(node: Node, prims: PrimitiveSet) -> tuple[np.ndarray, np.ndarray]:
    rows = np.asarray(node.primitives, dtype=np.int64)
    return prims.mins[rows].min(axis=0), prims.maxs[rows].max(axis=0)


def boxes_overlap(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    return bool(np.all(a[0] <= b[1]) and np.all(b[0] <= a[1]))


def confidence(node: Node, p_t_marginal: np.ndarray) -> float:
    """p(s | t) = p(t | s) p(s) / p(t) for the node's own label t (or the context choice's)."""
    if node.fixed_confidence is not None:
        return node.fixed_confidence
    return float(node.p_t[node.label] * node.mass / max(p_t_marginal[node.label], 1e-300))


def _overlap_groups(labels: np.ndarray, mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """Root position per node: connected components of "same label and boxes overlap"."""
    overlap = np.all(mins[:, None, :] <= maxs[None, :, :], axis=2) & np.all(
        mins[None, :, :] <= maxs[:, None, :], axis=2
    )
    linked = overlap & (labels[:, None] == labels[None, :])
    _, component = connected_components(sparse.csr_matrix(linked), directed=False)
    first: dict[int, int] = {}
    for position, comp in enumerate(component.tolist()):
        first.setdefault(comp, position)
    return np.asarray([first[c] for c in component.tolist()], dtype=np.int64)


def merge_overlapping(nodes: NodeTable, prims: PrimitiveSet, kept_rows: np.ndarray) -> NodeTable:
    """A new table in which the nodes of one level with the same label whose boxes overlap
    (transitively) are merged into the first of them, level by level from the items up.

    The merged node's p(t | s) is the mass-weighted mean, its mass the sum; it hangs where the
    heavier part hung. Nodes without primitives take no part."""
    for level in nodes.levels():
        nodes = _merge_level(nodes, level, prims, kept_rows)
    return nodes


def _merge_level(
    nodes: NodeTable, level: int, prims: PrimitiveSet, kept_rows: np.ndarray
) -> NodeTable:
    keys = [k for k in nodes.at_level(level) if nodes[k].primitives]
    if len(keys) < 2:
        return nodes
    boxes = [node_box(nodes[k], prims) for k in keys]
    roots = _overlap_groups(
        np.asarray([nodes[k].label for k in keys]),
        np.stack([b[0] for b in boxes]),
        np.stack([b[1] for b in boxes]),
    )
    work = dict(nodes)
    merged = False
    for position, k in enumerate(keys):
        root = keys[int(roots[position])]
        if root == k:
            continue
        merged = True
        keep, gone = work[root], work.pop(k)
        total = keep.mass + gone.mass
        work[root] = replace(
            keep,
            p_t=(keep.p_t * keep.mass + gone.p_t * gone.mass) / total if total > 0 else keep.p_t,
            # the heavier part decides where the merged node hangs
            parent=gone.parent if gone.mass > keep.mass else keep.parent,
            mass=total,
            children=keep.children + gone.children,
        )
        if level > 1:
            for child in gone.children:
                work[child] = replace(work[child], parent=root)
    if not merged:
        return nodes
    if level < nodes.top_level():
        # The parents' child lists follow the (possibly moved) parent pointers, in key order.
        children: dict[int, list[int]] = {}
        for k, n in work.items():
            if n.level == level and n.parent is not None:
                children.setdefault(n.parent, []).append(k)
        for k, n in work.items():
            if n.level == level + 1:
                work[k] = replace(n, children=tuple(children.get(k, ())))
    return NodeTable(_with_primitives(work, kept_rows))


def prune_null(nodes: NodeTable, null_rows: Mapping[int, set[int]]) -> NodeTable:
    """A new table without the nodes labelled with a null-task entity, nor their descendants.

    null_rows[level]: the labels of that level under the null task (`EntityIndex.null_rows`)."""
    return nodes.without(k for k, n in nodes.items() if n.label in null_rows.get(n.level, set()))


def keep_most_confident(nodes: NodeTable, marginals: list[np.ndarray]) -> NodeTable:
    """A new table keeping per entity only its most confident node (and what hangs under it), top
    level first; ties go to the lower key. A node that holds primitives wins over one left without
    any by the merge or null pruning, however confident: that one has no position, and keeping it
    would leave its entity ungrounded once primitive pruning removes it.

    marginals[k - 1]: p(t_k) of level k (the confidence denominator).
    """
    for level in reversed(nodes.levels()):
        best: dict[int, tuple[tuple[bool, float], int]] = {}
        for k in nodes.at_level(level):
            node = nodes[k]
            conf = (bool(node.primitives), confidence(node, marginals[level - 1]))
            if node.label not in best or conf > best[node.label][0]:
                best[node.label] = (conf, k)
        keep = {k for _, k in best.values()}
        nodes = nodes.without(k for k in nodes.at_level(level) if k not in keep)
    return nodes


def prune_primitives(
    nodes: NodeTable, kept_rows: np.ndarray, prims: PrimitiveSet, relevance: np.ndarray
) -> NodeTable:
    """A new table in which each item node keeps its most confident primitive (p(x | t) ~ p(t | x))
    and those whose boxes intersect it; higher nodes left without any primitive are removed."""
    work = dict(nodes)
    for k in nodes.at_level(1):
        node = work[k]
        rows = np.asarray([int(kept_rows[c]) for c in node.children], dtype=np.int64)
        best_row = rows[np.argmax(relevance[rows, node.label])]
        anchor = (prims.mins[best_row], prims.maxs[best_row])
        children = tuple(
            c
            for c, r in zip(node.children, rows, strict=True)
            if boxes_overlap(anchor, (prims.mins[r], prims.maxs[r]))
        )
        work[k] = replace(
            node, children=children, primitives=tuple(sorted(int(kept_rows[c]) for c in children))
        )
    # Level by level upwards: a node keeps the children still present and their primitives; one
    # left without primitives carries no position and goes.
    for level in nodes.levels()[1:]:
        for k in nodes.at_level(level):
            node = work[k]
            children = tuple(c for c in node.children if c in work)
            primitives = tuple(sorted(p for c in children for p in work[c].primitives))
            if primitives:
                work[k] = replace(node, children=children, primitives=primitives)
            else:
                del work[k]
    return NodeTable(work)


def top_down_prune(
    nodes: NodeTable,
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
    relevance: np.ndarray,
) -> NodeTable:
    """docs/method.md, section 4, top-down: merge, null pruning, most-confident per entity, primitive
    pruning, each a new table.

    relevance: p(item | primitive) for all N scene primitives (primitive confidences).
    """
    nodes = merge_overlapping(nodes, prims, bu.kept_rows)
    nodes = prune_null(nodes, index.null_rows())
    nodes = keep_most_confident(nodes, [bu.p_x @ t for t in bu.p_t_given_x])
    return prune_primitives(nodes, bu.kept_rows, prims, relevance)


def assemble(
    nodes: NodeTable,
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
) -> SceneHierarchy:
    """The scene graph, one grounding per entity (its most confident node) and the pruned primitives."""
    marginals = [bu.p_x @ t for t in bu.p_t_given_x]
    placed = [k for k, n in nodes.items() if n.primitives]
    geometry = {k: _node_geometry(nodes[k], prims) for k in placed}
    null_entities = _null_entities(index)
    return SceneHierarchy(
        graph=scene_graph_of(nodes, placed, geometry, index, marginals, prims),
        groundings=groundings_of(nodes, placed, geometry, index, marginals, prims, null_entities),
        pruned_by_subtask=pruned_by_subtask(nodes, placed, index, bu, prims, null_entities),
        bottom_up=bu,
        nodes=nodes,
    )


def _node_geometry(node: Node, prims: PrimitiveSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid of the node's primitives, box min, box max)."""
    rows = np.asarray(node.primitives, dtype=np.int64)
    lo, hi = node_box(node, prims)
    return prims.centers[rows].mean(axis=0), lo, hi


def scene_graph_of(
    nodes: NodeTable,
    placed: list[int],
    geometry: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
    index: EntityIndex,
    marginals: list[np.ndarray],
    prims: PrimitiveSet,
) -> SceneGraph:
    """Every primitive plus the `placed` nodes (those with primitives), each under its parent if that
    is one of them."""
    names = _entity_names(index)
    node_id = {k: f"{Layer(nodes[k].level).prefix}{k}" for k in placed}
    primitive_parent: dict[int, str] = {}
    for k in placed:
        if nodes[k].level == 1:
            for row in nodes[k].primitives:
                primitive_parent[row] = node_id[k]
    graph_nodes = []
    for row in range(len(prims)):
        graph_nodes.append(
            SceneNode(
                id=f"{Layer.PRIMITIVES.prefix}{int(prims.ids[row])}",
                layer=Layer.PRIMITIVES,
                name=(prims.labels[row] if prims.labels else None)
                or f"primitive {int(prims.ids[row])}",
                center=tuple(prims.centers[row].tolist()),
                extent=tuple(prims.extents[row].tolist()),
                confidence=1.0,
                parent=primitive_parent.get(row),
                primitive_id=int(prims.ids[row]),
            )
        )
    for k in placed:
        node = nodes[k]
        entity = index.level_ids(node.level)[node.label]
        center, lo, hi = geometry[k]
        graph_nodes.append(
            SceneNode(
                id=node_id[k],
                layer=Layer(node.level),
                name=names[entity],
                center=tuple(center.tolist()),
                extent=tuple((hi - lo).tolist()),
                confidence=confidence(node, marginals[node.level - 1]),
                entity=entity,
                parent=None if node.parent is None else node_id.get(node.parent),
            )
        )
    return SceneGraph(nodes=tuple(graph_nodes), scene=prims.name, encoder=prims.encoder)


def groundings_of(
    nodes: NodeTable,
    placed: list[int],
    geometry: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
    index: EntityIndex,
    marginals: list[np.ndarray],
    prims: PrimitiveSet,
    null_entities: frozenset[str],
) -> dict[str, Grounding]:
    """Per entity (null task excluded) the grounding of its most confident placed node.

    Radius (docs/method.md, section 5): an item's is the norm of its box; a subtask's or task's the
    distance to the nearest other node of its level (the box norm when it has none).
    """
    best: dict[str, tuple[float, int]] = {}
    for k in placed:
        node = nodes[k]
        entity = index.level_ids(node.level)[node.label]
        if entity in null_entities:
            continue
        conf = confidence(node, marginals[node.level - 1])
        if entity not in best or conf > best[entity][0]:
            best[entity] = (conf, k)
    groundings: dict[str, Grounding] = {}
    for entity, (conf, k) in best.items():
        node = nodes[k]
        center, lo, hi = geometry[k]
        extent = hi - lo
        if node.level == 1:
            radius = float(np.linalg.norm(extent))
        else:
            others = [geometry[j][0] for j in placed if j != k and nodes[j].level == node.level]
            radius = (
                float(min(np.linalg.norm(center - o) for o in others))
                if others
                else float(np.linalg.norm(extent))
            )
        groundings[entity] = Grounding(
            center=tuple(float(v) for v in center),
            extent=tuple(float(v) for v in extent),
            radius=max(radius, 1e-3),
            confidence=conf,
            primitives=tuple(int(prims.ids[r]) for r in node.primitives),
        )
    return groundings


def pruned_by_subtask(
    nodes: NodeTable,
    placed: list[int],
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
    null_entities: frozenset[str],
) -> dict[str, tuple[int, ...]]:
    """Per subtask: primitive ids that the bottom-up chain primitive -> item -> subtask gave it and
    that are not kept at the end (the word generator's input, docs/method.md, section 5)."""
    kept_final = {r for k in placed if nodes[k].level == 1 for r in nodes[k].primitives}
    item_cluster = bu.levels[0].assignment
    subtask_cluster = bu.levels[1].assignment[item_cluster]
    subtask_label = np.argmax(bu.levels[1].p_t_given_s[subtask_cluster], axis=1)
    pruned_by: dict[str, list[int]] = {}
    for position, row in enumerate(bu.kept_rows.tolist()):
        subtask_entity = index.subtask_ids[int(subtask_label[position])]
        if row not in kept_final and subtask_entity not in null_entities:
            pruned_by.setdefault(subtask_entity, []).append(int(prims.ids[row]))
    return {s: tuple(v) for s, v in sorted(pruned_by.items())}


def _null_entities(index: EntityIndex) -> frozenset[str]:
    return index.hierarchy.null_entity_ids()


def _entity_names(index: EntityIndex) -> dict[str, str]:
    return index.hierarchy.entity_names()
