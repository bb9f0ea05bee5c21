"""Scene-graph nodes from the bottom-up H-IB result, and top-down pruning (docs/method.md, section 4)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from ashita.data import Grounding, Layer, PrimitiveSet, SceneGraph, SceneNode
from ashita.hierarchy.bottom_up import BottomUp
from ashita.hierarchy.entities import EntityIndex


@dataclass
class Node:
    """A scene-graph node during construction; `children` are primitive rows (level 1) or node keys.

    `level` k is H-IB level k and scene-graph layer `Layer(k)` (1 items, 2 subtasks, 3 tasks); the
    functions below work for any number of levels (`top_level`).
    """

    level: int
    label: int
    mass: float
    p_t: np.ndarray
    children: list[int]
    parent: int | None = None
    alive: bool = True
    primitives: list[int] = field(default_factory=list)  # scene rows of descendant primitives
    fixed_confidence: float | None = None  # set by context grounding instead of p(s | t)


@dataclass(frozen=True)
class SceneHierarchy:
    """The task-driven scene graph of one scene hierarchy update and what grounding needs of it."""

    graph: SceneGraph
    groundings: dict[str, Grounding]
    pruned_by_subtask: dict[str, tuple[int, ...]]
    """Per subtask id: primitive ids bottom-up assigned to it that top-down pruning removed."""
    bottom_up: BottomUp
    nodes: tuple[Node, ...]


def build_nodes(bu: BottomUp) -> list[Node]:
    """One node per used active cluster of each level; edges by argmax (docs/method.md, section 4, step 4)."""
    nodes: list[Node] = []
    members: list[int] = list(
        range(bu.kept_rows.shape[0])
    )  # level 0 members: kept primitive positions
    member_key: dict[int, int] = {
        m: m for m in members
    }  # active member index -> node key (level 0: row)
    for level_index, view in enumerate(bu.levels):
        level = level_index + 1
        assignment = view.assignment
        key_of_cluster: dict[int, int] = {}
        for member, node_key in member_key.items():
            cluster = int(assignment[member])
            if cluster not in key_of_cluster:
                key_of_cluster[cluster] = len(nodes)
                nodes.append(
                    Node(
                        level=level,
                        label=int(np.argmax(view.p_t_given_s[cluster])),
                        mass=float(view.p_s[cluster]),
                        p_t=view.p_t_given_s[cluster].copy(),
                        children=[],
                    )
                )
            key = key_of_cluster[cluster]
            nodes[key].children.append(node_key)
            if level > 1:
                nodes[node_key].parent = key
        member_key = {cluster: key for cluster, key in key_of_cluster.items()}
    _refresh_primitives(nodes, bu.kept_rows)
    return nodes


def top_level(nodes: Sequence[Node]) -> int:
    """The highest level among the nodes (3 for items, subtasks, tasks; 0 without nodes)."""
    return max((n.level for n in nodes), default=0)


def _refresh_primitives(nodes: list[Node], kept_rows: np.ndarray) -> None:
    for node in nodes:
        if node.level == 1:
            node.primitives = sorted(int(kept_rows[c]) for c in node.children)
    for level in range(2, top_level(nodes) + 1):
        for node in nodes:
            if node.level == level:
                node.primitives = sorted(p for c in node.children for p in nodes[c].primitives)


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


def copy_nodes(nodes: Sequence[Node]) -> list[Node]:
    """A new node table equal to `nodes` (no list or array shared with it)."""
    return [
        replace(n, p_t=n.p_t.copy(), children=list(n.children), primitives=list(n.primitives))
        for n in nodes
    ]


def merge_overlapping(
    nodes: Sequence[Node], prims: PrimitiveSet, kept_rows: np.ndarray
) -> list[Node]:
    """A new table: alive nodes of one level with the same label whose boxes overlap (transitively)
    merged into one. The input is left as it is."""
    out = copy_nodes(nodes)
    _merge_overlapping(out, prims, kept_rows)
    return out


def _merge_overlapping(nodes: list[Node], prims: PrimitiveSet, kept_rows: np.ndarray) -> None:
    top = top_level(nodes)
    for level in range(1, top + 1):
        keys = [k for k, n in enumerate(nodes) if n.alive and n.level == level and n.primitives]
        if len(keys) < 2:
            continue
        boxes = [node_box(nodes[k], prims) for k in keys]
        roots = _overlap_groups(
            np.asarray([nodes[k].label for k in keys]),
            np.stack([b[0] for b in boxes]),
            np.stack([b[1] for b in boxes]),
        )
        for position, k in enumerate(keys):
            root = keys[int(roots[position])]
            if root == k:
                continue
            keep, gone = nodes[root], nodes[k]
            total = keep.mass + gone.mass
            if total > 0:
                keep.p_t = (keep.p_t * keep.mass + gone.p_t * gone.mass) / total
            if gone.mass > keep.mass:
                keep.parent = gone.parent  # the heavier part decides where the merged node hangs
            keep.mass = total
            keep.children.extend(gone.children)
            gone.alive, gone.children = False, []
            if level > 1:
                for child in keep.children:
                    nodes[child].parent = root
        if level < top:
            # Parents' child lists follow the (possibly moved) parent pointers, in node order.
            children: dict[int, list[int]] = {}
            for k, n in enumerate(nodes):
                if n.level == level and n.alive and n.parent is not None:
                    children.setdefault(n.parent, []).append(k)
            for k, node in enumerate(nodes):
                if node.level == level + 1:
                    node.children = children.get(k, [])
        _refresh_primitives(nodes, kept_rows)


def prune(nodes: list[Node], key: int) -> None:
    """Prune a node and all its descendants."""
    stack = [key]
    while stack:
        k = stack.pop()
        nodes[k].alive = False
        if nodes[k].level > 1:
            stack.extend(nodes[k].children)


def top_down_prune(
    nodes: Sequence[Node],
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
    relevance: np.ndarray,
) -> list[Node]:
    """docs/method.md, section 4, top-down: merge, null pruning, most-confident per entity, primitive
    pruning. Returns a new node table; the input is left as it is.

    relevance: p(item | primitive) for all N scene primitives (primitive confidences).
    """
    out = copy_nodes(nodes)
    _merge_overlapping(out, prims, bu.kept_rows)
    _prune_null(out, index.null_rows())
    _keep_most_confident(out, [bu.p_x @ t for t in bu.p_t_given_x])
    _prune_primitives(out, bu.kept_rows, prims, relevance)
    return out


def prune_null(nodes: Sequence[Node], null_rows: dict[int, set[int]]) -> list[Node]:
    """A new table with every node (and its descendants) labelled with a null-task entity pruned."""
    out = copy_nodes(nodes)
    _prune_null(out, null_rows)
    return out


def _prune_null(nodes: list[Node], null_rows: dict[int, set[int]]) -> None:
    for k, node in enumerate(nodes):
        if node.alive and node.label in null_rows.get(node.level, set()):
            prune(nodes, k)


def keep_most_confident(nodes: Sequence[Node], marginals: list[np.ndarray]) -> list[Node]:
    """A new table keeping per entity only its most confident node, top level first.

    marginals[k - 1]: p(t_k) of level k (the confidence denominator).
    """
    out = copy_nodes(nodes)
    _keep_most_confident(out, marginals)
    return out


def _keep_most_confident(nodes: list[Node], marginals: list[np.ndarray]) -> None:
    for level in range(top_level(nodes), 0, -1):
        best: dict[int, tuple[float, int]] = {}
        for k, node in enumerate(nodes):
            if node.alive and node.level == level:
                conf = confidence(node, marginals[level - 1])
                if node.label not in best or conf > best[node.label][0]:
                    best[node.label] = (conf, k)
        keep = {k for _, k in best.values()}
        for k, node in enumerate(nodes):
            if node.alive and node.level == level and k not in keep:
                prune(nodes, k)


def prune_primitives(
    nodes: Sequence[Node], kept_rows: np.ndarray, prims: PrimitiveSet, relevance: np.ndarray
) -> list[Node]:
    """A new table in which each item node keeps its most confident primitive (p(x | t) ~ p(t | x))
    and those whose boxes intersect it; nodes left without primitives are pruned."""
    out = copy_nodes(nodes)
    _prune_primitives(out, kept_rows, prims, relevance)
    return out


def _prune_primitives(
    nodes: list[Node], kept_rows: np.ndarray, prims: PrimitiveSet, relevance: np.ndarray
) -> None:
    for node in nodes:
        if not (node.alive and node.level == 1):
            continue
        rows = np.asarray([int(kept_rows[c]) for c in node.children], dtype=np.int64)
        best_row = rows[np.argmax(relevance[rows, node.label])]
        anchor = (prims.mins[best_row], prims.maxs[best_row])
        node.children = [
            c
            for c, r in zip(node.children, rows, strict=True)
            if boxes_overlap(anchor, (prims.mins[r], prims.maxs[r]))
        ]
    _drop_dead_children(nodes)
    _refresh_primitives(nodes, kept_rows)
    # Nodes left without primitives carry no position: prune them.
    for level in range(2, top_level(nodes) + 1):
        for node in nodes:
            if node.alive and node.level == level and not node.primitives:
                node.alive = False


def _drop_dead_children(nodes: list[Node]) -> None:
    for node in nodes:
        if node.level > 1:
            node.children = [c for c in node.children if nodes[c].alive]
    for level in range(2, top_level(nodes) + 1):
        for node in nodes:
            if node.level == level and node.alive and not node.children:
                node.alive = False


def assemble(
    nodes: list[Node],
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
) -> SceneHierarchy:
    """The scene graph, one grounding per entity (its most confident node) and the pruned primitives."""
    marginals = [bu.p_x @ t for t in bu.p_t_given_x]
    alive = [k for k, n in enumerate(nodes) if n.alive and n.primitives]
    geometry = {k: _node_geometry(nodes[k], prims) for k in alive}
    null_entities = _null_entities(index)
    return SceneHierarchy(
        graph=scene_graph_of(nodes, alive, geometry, index, marginals, prims),
        groundings=groundings_of(nodes, alive, geometry, index, marginals, prims, null_entities),
        pruned_by_subtask=pruned_by_subtask(nodes, alive, index, bu, prims, null_entities),
        bottom_up=bu,
        nodes=tuple(nodes),
    )


def _node_geometry(node: Node, prims: PrimitiveSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid of the node's primitives, box min, box max)."""
    rows = np.asarray(node.primitives, dtype=np.int64)
    lo, hi = node_box(node, prims)
    return prims.centers[rows].mean(axis=0), lo, hi


def scene_graph_of(
    nodes: list[Node],
    alive: list[int],
    geometry: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
    index: EntityIndex,
    marginals: list[np.ndarray],
    prims: PrimitiveSet,
) -> SceneGraph:
    """Every primitive plus the alive nodes, each hanging under its alive parent."""
    names = _entity_names(index)
    node_id = {k: f"{Layer(nodes[k].level).prefix}{k}" for k in alive}
    primitive_parent: dict[int, str] = {}
    for k in alive:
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
    for k in alive:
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
                parent=node_id.get(node.parent)
                if node.parent is not None and nodes[node.parent].alive
                else None,
            )
        )
    return SceneGraph(nodes=tuple(graph_nodes), scene=prims.name, encoder=prims.encoder)


def groundings_of(
    nodes: list[Node],
    alive: list[int],
    geometry: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
    index: EntityIndex,
    marginals: list[np.ndarray],
    prims: PrimitiveSet,
    null_entities: frozenset[str],
) -> dict[str, Grounding]:
    """Per entity (null task excluded) the grounding of its most confident alive node.

    Radius (docs/method.md, section 5): an item's is the norm of its box; a subtask's or task's the
    distance to the nearest other node of its level (the box norm when it has none).
    """
    best: dict[str, tuple[float, int]] = {}
    for k in alive:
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
            others = [geometry[j][0] for j in alive if j != k and nodes[j].level == node.level]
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
    nodes: list[Node],
    alive: list[int],
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
    null_entities: frozenset[str],
) -> dict[str, tuple[int, ...]]:
    """Per subtask: primitive ids that the bottom-up chain primitive -> item -> subtask gave it and
    that are not kept at the end (the word generator's input, docs/method.md, section 5)."""
    kept_final = {r for k in alive if nodes[k].level == 1 for r in nodes[k].primitives}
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
