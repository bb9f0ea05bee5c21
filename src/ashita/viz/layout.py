"""Where each scene-graph node is drawn: primitives in place, higher layers stacked above the scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ashita.data import Layer, PrimitiveSet, SceneGraph, TaskHierarchy, is_null_entity_id

#: Layers drawn above the scene, bottom to top; each sits one gap higher than the one below.
STACKED_LAYERS = (Layer.ITEMS, Layer.SUBTASKS, Layer.TASKS)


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

    def __post_init__(self) -> None:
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

    nodes: list[ViewNode] = []
    for n in kept:
        if n.layer == Layer.PRIMITIVES:
            position = tuple(float(v) for v in n.center)
        else:
            position = (float(n.center[0]), float(n.center[1]), heights[n.layer.label])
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
