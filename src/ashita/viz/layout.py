"""Where each scene-graph node is drawn: primitives in place, higher layers stacked above the scene."""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from ashita.data import Layer, PrimitiveSet, SceneGraph, TaskHierarchy, is_null_entity_id

#: Layers drawn above the scene, bottom to top; each sits one gap higher than the one below.
STACKED_LAYERS = (Layer.ITEMS, Layer.SUBTASKS, Layer.TASKS)


#: How the viewer's home view looks at the scene (radians): azimuth of the camera around the
#: vertical axis and its elevation. The page's script starts there (`view_data` passes them on).
HOME_YAW = -2.2
HOME_PITCH = 0.42
ARRANGEMENTS = ("tree", "centres")


@dataclass(frozen=True)
class LayoutConfig:
    """How far apart the stacked layers are drawn."""

    layer_gap: float | None = None
    """Height in metres between the scene top and the item layer, and between successive layers;
    None picks `gap_fraction` of the scene's horizontal span (at least `min_gap`)."""
    gap_fraction: float = 0.3
    """Automatic gap as a share of the larger horizontal side of the scene's bounding box."""
    min_gap: float = 1.0
    """Smallest automatic gap, metres."""
    arrange: str = "tree"
    """Where item, subtask and task nodes sit in their layers: "tree" draws the hierarchy as a
    layered tree along the home view's horizontal, ordered by barycentres, so that its edges do not
    cross and labels have room (`tree_positions`); "centres" puts each node above the centre of its
    primitives (item -> subtask edges then cross wherever tasks interleave in the house). A node's
    true centre is in its tooltip either way."""

    def __post_init__(self) -> None:
        if self.arrange not in ARRANGEMENTS:
            raise ValueError(
                f"arrange must be one of {', '.join(ARRANGEMENTS)}, got {self.arrange!r}"
            )
        if self.layer_gap is not None and not self.layer_gap > 0:
            raise ValueError(f"layer_gap must be positive, got {self.layer_gap}")
        if not self.gap_fraction > 0 or not self.min_gap > 0:
            raise ValueError("gap_fraction and min_gap must be positive")


DEFAULT_LAYOUT = LayoutConfig()


@dataclass(frozen=True)
class ViewNode:
    """One drawable node: a scene-graph node, or a scene primitive that the graph does not use."""

    id: str
    layer: Layer
    name: str
    position: tuple[float, ...]
    """Where the node is drawn: its true centre for primitives, above the scene for other layers."""
    center: tuple[float, ...]
    extent: tuple[float, ...]
    confidence: float
    entity: str | None
    parent: str | None
    """The drawn parent (None when the graph has none or it was omitted)."""
    in_graph: bool
    """False for scene primitives that are not nodes of the scene graph (drawn faint)."""
    primitive_id: int | None = None


@dataclass(frozen=True)
class ViewLayout:
    """Every node to draw, the height of each stacked layer and the scene's bounding box."""

    nodes: tuple[ViewNode, ...]
    layer_heights: dict[str, float]
    """z of the scene floor ("floor"), scene top ("top") and each stacked layer ("items", ...)."""
    scene_min: tuple[float, ...]
    scene_max: tuple[float, ...]
    omitted_null: int
    """Scene-graph nodes left out because they belong to the null task (or hang under one)."""

    def counts(self) -> dict[str, int]:
        """Drawn nodes per layer, primitives counting faint ones too."""
        out = {layer.label: 0 for layer in Layer}
        for node in self.nodes:
            out[node.layer.label] += 1
        return out


def _is_null(entity: str | None, nulls: frozenset[str]) -> bool:
    return entity is not None and (entity in nulls or is_null_entity_id(entity))


def layout_scene(
    graph: SceneGraph,
    primitives: PrimitiveSet | None = None,
    hierarchy: TaskHierarchy | None = None,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> ViewLayout:
    """Place the nodes of `graph` (and the unused primitives of `primitives`) for drawing."""
    nulls = hierarchy.null_entity_ids() if hierarchy is not None else frozenset()
    omitted = {n.id for n in graph.nodes if _is_null(n.entity, nulls)}
    # primitives hanging under an omitted item leave the graph with it
    omitted |= {n.id for n in graph.nodes if n.layer == Layer.PRIMITIVES and n.parent in omitted}
    kept = [n for n in graph.nodes if n.id not in omitted]
    used_primitive_ids = {
        n.primitive_id for n in kept if n.layer == Layer.PRIMITIVES and n.primitive_id is not None
    }

    taken_ids = {n.id for n in graph.nodes}
    extra: list[ViewNode] = []
    if primitives is not None:
        labels = primitives.labels or (None,) * len(primitives)
        for k in range(len(primitives)):
            pid = int(primitives.ids[k])
            if pid in used_primitive_ids:
                continue
            node_id = f"scene:{pid}"
            while node_id in taken_ids:
                node_id += "'"
            taken_ids.add(node_id)
            center = tuple(float(v) for v in primitives.centers[k])
            extra.append(
                ViewNode(
                    id=node_id,
                    layer=Layer.PRIMITIVES,
                    name=labels[k] or f"primitive {pid}",
                    position=center,
                    center=center,
                    extent=tuple(float(v) for v in primitives.extents[k]),
                    confidence=1.0,
                    entity=None,
                    parent=None,
                    in_graph=False,
                    primitive_id=pid,
                )
            )

    mins, maxs = _scene_box(kept, primitives)
    span = float(max(maxs[0] - mins[0], maxs[1] - mins[1], 0.0))
    gap = (
        config.layer_gap
        if config.layer_gap is not None
        else max(config.min_gap, config.gap_fraction * span)
    )
    top = float(maxs[2])
    heights = {"floor": float(mins[2]), "top": top}
    heights.update({layer.label: top + gap * (k + 1) for k, layer in enumerate(STACKED_LAYERS)})

    plane = tree_positions(kept) if config.arrange == "tree" else {}
    nodes: list[ViewNode] = []
    for n in kept:
        if n.layer == Layer.PRIMITIVES:
            position = tuple(float(v) for v in n.center)
        else:
            x, y = plane.get(n.id, (float(n.center[0]), float(n.center[1])))
            position = (x, y, heights[n.layer.label])
        nodes.append(
            ViewNode(
                id=n.id,
                layer=n.layer,
                name=n.name,
                position=position,
                center=tuple(float(v) for v in n.center),
                extent=tuple(float(v) for v in n.extent),
                confidence=float(n.confidence),
                entity=n.entity,
                parent=None if n.parent in omitted else n.parent,
                in_graph=True,
                primitive_id=n.primitive_id,
            )
        )
    return ViewLayout(
        nodes=tuple(nodes + extra),
        layer_heights=heights,
        scene_min=tuple(float(v) for v in mins),
        scene_max=tuple(float(v) for v in maxs),
        omitted_null=len(omitted),
    )


def _scene_box(kept: list, primitives: PrimitiveSet | None) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of the scene: all primitive boxes, else the boxes of the graph's nodes."""
    boxes_min, boxes_max = [], []
    if primitives is not None and len(primitives):
        boxes_min.append(primitives.mins)
        boxes_max.append(primitives.maxs)
    prim_nodes = [n for n in kept if n.layer == Layer.PRIMITIVES]
    fallback = prim_nodes or ([] if boxes_min else kept)
    if fallback:
        centers = np.array([n.center for n in fallback], dtype=np.float64)
        extents = np.array([n.extent for n in fallback], dtype=np.float64)
        boxes_min.append(centers - extents / 2)
        boxes_max.append(centers + extents / 2)
    if not boxes_min:
        return np.zeros(3), np.zeros(3)
    return np.concatenate(boxes_min).min(axis=0), np.concatenate(boxes_max).max(axis=0)


def home_axes(yaw: float = HOME_YAW) -> tuple[np.ndarray, np.ndarray]:
    """Unit horizontal vectors of the home view: screen right, and away from the camera."""
    return np.array([-np.sin(yaw), np.cos(yaw)]), np.array([-np.cos(yaw), -np.sin(yaw)])


def tree_positions(kept: list) -> dict[str, tuple[float, float]]:
    """Plane positions (x, y) of the item, subtask and task nodes: the "tree" arrangement.

    The layered-graph barycentre heuristic with the primitives as the fixed bottom layer, along the
    home view's horizontal axis `a`: a node's barycentre is the mean `a` of the primitives under
    it; tasks are ordered by theirs, each task's subtasks by theirs next to one another, each
    subtask's items likewise. With every node's children kept together, item -> subtask and
    subtask -> task edges cannot cross (the crossings left are between item -> primitive edges).
    Each layer then takes the positions closest to the barycentres (items) or to the mean of their
    children (above) that keep its nodes a scene-width / count apart, all at the items' mean depth.
    """
    right, away = home_axes()
    by_id = {n.id: n for n in kept}
    stacked = [n for n in kept if n.layer in STACKED_LAYERS]
    if not stacked:
        return {}
    children: dict[str, list[str]] = {}
    for n in kept:
        if n.parent in by_id:
            children.setdefault(n.parent, []).append(n.id)
    own = {n.id: float(np.asarray(n.center[:2], dtype=np.float64) @ right) for n in kept}
    bary: dict[str, float] = {}

    def barycentre(i: str) -> float:
        if i not in bary:
            under = [c for c in children.get(i, []) if c in by_id]
            if by_id[i].layer == Layer.PRIMITIVES or not under:
                bary[i] = own[i]
            else:
                bary[i] = float(np.mean([barycentre(c) for c in under]))
        return bary[i]

    def by_barycentre(ids: list[str]) -> list[str]:
        return sorted(ids, key=lambda i: (barycentre(i), i))

    # the tree's child lists in drawing order; roots: tasks (and any node without a stacked parent)
    kids = {
        i: by_barycentre([c for c in cs if by_id[c].layer in STACKED_LAYERS])
        for i, cs in children.items()
        if by_id[i].layer in STACKED_LAYERS[1:]
    }
    kids[""] = by_barycentre(
        [
            n.id
            for n in stacked
            if n.parent not in by_id or by_id[n.parent].layer not in STACKED_LAYERS
        ]
    )
    _fewer_crossings(kids, children, own, by_id)
    order = _tree_order(kids, by_id)
    span = max(own.values()) - min(own.values())
    span = max(span, 1.0)
    along: dict[str, float] = {}
    for layer in STACKED_LAYERS:
        ids = order[layer]
        if not ids:
            continue
        wanted = []
        for i in ids:
            below = [along[c] for c in children.get(i, []) if c in along]
            wanted.append(float(np.mean(below)) if below else barycentre(i))
        along.update(zip(ids, _spread(wanted, span / len(ids)), strict=True))
    depth = float(
        np.mean(
            [np.asarray(by_id[i].center[:2], dtype=np.float64) @ away for i in order[Layer.ITEMS]]
        )
        if order[Layer.ITEMS]
        else np.mean([np.asarray(n.center[:2], dtype=np.float64) @ away for n in stacked])
    )
    out: dict[str, tuple[float, float]] = {}
    for i, a in along.items():
        xy = a * right + depth * away
        out[i] = (float(xy[0]), float(xy[1]))
    return out


def _tree_order(kids: dict[str, list[str]], by_id: dict) -> dict[Layer, list[str]]:
    """The stacked nodes of each layer in tree order: depth first from the roots (`kids[""]`),
    each node's children in their list's order."""
    order: dict[Layer, list[str]] = {layer: [] for layer in STACKED_LAYERS}

    def visit(i: str) -> None:
        order[by_id[i].layer].append(i)
        for c in kids.get(i, []):
            visit(c)

    for root in kids[""]:
        visit(root)
    return order


def _leaf_crossings(
    kids: dict[str, list[str]], children: dict[str, list[str]], own: dict[str, float], by_id: dict
) -> int:
    """Item -> primitive edges that cross in the 1-D picture: the items in tree order along the
    row, the primitives at their own positions (pairs from one item do not count)."""
    items = _tree_order(kids, by_id)[Layer.ITEMS]
    seen: list[float] = []  # primitive positions of the items so far, sorted
    total = 0
    for i in items:
        mine = [own[c] for c in children.get(i, []) if by_id[c].layer == Layer.PRIMITIVES]
        total += sum(len(seen) - bisect.bisect_right(seen, a) for a in mine)
        for a in mine:
            bisect.insort(seen, a)
    return total


def _fewer_crossings(
    kids: dict[str, list[str]],
    children: dict[str, list[str]],
    own: dict[str, float],
    by_id: dict,
    passes: int = 4,
) -> None:
    """Greedy switching (the usual refinement of the barycentre order): swap neighbouring siblings
    while that lowers the item -> primitive crossings; at most `passes` rounds over all lists, and
    none on graphs so big that a round would take long (the barycentre order stays)."""
    edges = sum(len(children.get(i, [])) for i in by_id if by_id[i].layer == Layer.ITEMS)
    if sum(len(v) for v in kids.values()) * max(edges, 1) > 2_000_000:
        return
    best = _leaf_crossings(kids, children, own, by_id)
    for _ in range(passes):
        improved = False
        for siblings in kids.values():
            for k in range(len(siblings) - 1):
                siblings[k], siblings[k + 1] = siblings[k + 1], siblings[k]
                count = _leaf_crossings(kids, children, own, by_id)
                if count < best:
                    best, improved = count, True
                else:
                    siblings[k], siblings[k + 1] = siblings[k + 1], siblings[k]
        if not improved:
            return


def _spread(wanted: list[float], gap: float) -> list[float]:
    """Positions closest (least squares) to `wanted`, in the same order, at least `gap` apart.

    With z_k = x_k - k * gap the constraint is z non-decreasing: isotonic regression of
    wanted_k - k * gap by pooling adjacent violators."""
    targets = [w - k * gap for k, w in enumerate(wanted)]
    blocks: list[list[float]] = []  # [sum, count]
    for t in targets:
        blocks.append([t, 1.0])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] > blocks[-1][0] / blocks[-1][1]:
            total, count = blocks.pop()
            blocks[-1][0] += total
            blocks[-1][1] += count
    z = [blk[0] / blk[1] for blk in blocks for _ in range(int(blk[1]))]
    return [v + k * gap for k, v in enumerate(z)]
