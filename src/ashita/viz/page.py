"""The standalone viewer page: one HTML file with its data, script and style inline (works offline)."""

from __future__ import annotations

import html
import json
import os
from importlib import resources
from typing import Any

from ashita.data import Layer, PrimitiveSet, SceneGraph, TaskHierarchy, is_null_entity_id
from ashita.data.io import atomic_write_text
from ashita.viz.layout import (
    DEFAULT_LAYOUT,
    HOME_PITCH,
    HOME_YAW,
    LayoutConfig,
    ViewLayout,
    layout_scene,
)

VIEWER_FORMAT = "ashita.viewer/1"

#: Layer colours of the page and of the viser server (tasks blue, subtasks magenta, items red, primitives green).
LAYER_COLORS = {
    Layer.TASKS: "#2f6fdf",
    Layer.SUBTASKS: "#c026d3",
    Layer.ITEMS: "#e03131",
    Layer.PRIMITIVES: "#2f9e44",
}


def _round(values: Any, digits: int = 4) -> list[float]:
    return [round(float(v), digits) for v in values]


def view_data(
    graph: SceneGraph,
    hierarchy: TaskHierarchy | None,
    primitives: PrimitiveSet | None,
    title: str,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> dict[str, Any]:
    """The JSON object embedded in the page (`<script id="ashita-data">`)."""
    layout = layout_scene(graph, primitives, hierarchy, config)
    return {
        "format": VIEWER_FORMAT,
        "title": title,
        "scene": graph.scene,
        "encoder": graph.encoder,
        "colors": {layer.label: color for layer, color in LAYER_COLORS.items()},
        "layerHeights": {k: round(v, 4) for k, v in layout.layer_heights.items()},
        "sceneMin": _round(layout.scene_min),
        "sceneMax": _round(layout.scene_max),
        "counts": layout.counts(),
        "omittedNull": layout.omitted_null,
        "hasHierarchy": hierarchy is not None,
        "home": {"yaw": HOME_YAW, "pitch": HOME_PITCH},
        "nodes": [
            {
                "id": n.id,
                "layer": n.layer.label,
                "name": n.name,
                "entity": n.entity,
                "pos": _round(n.position),
                "center": _round(n.center),
                "extent": _round(n.extent),
                "confidence": round(n.confidence, 4),
                "parent": n.parent,
                "inGraph": n.in_graph,
                "primitiveId": n.primitive_id,
            }
            for n in layout.nodes
        ],
        "tree": hierarchy_tree(hierarchy, layout) if hierarchy is not None else graph_tree(layout),
    }


def _nodes_by_entity(layout: ViewLayout) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for n in layout.nodes:
        if n.entity is not None and n.layer != Layer.PRIMITIVES:
            found.setdefault(n.entity, []).append(n.id)
    return found


def _item_entry(entry: Any, item: Any) -> dict[str, Any]:
    out = entry("item", item.id, item.name, item.grounding, [])
    out["absent"] = None if item.absent is None else item.absent.to_json()
    return out


def hierarchy_tree(hierarchy: TaskHierarchy, layout: ViewLayout) -> list[dict[str, Any]]:
    """Task -> subtasks -> items of the hierarchy (null task left out), each with its drawn nodes."""
    nodes = _nodes_by_entity(layout)

    def entry(kind: str, entity_id: str, text: str, grounding: Any, kids: list) -> dict[str, Any]:
        return {
            "kind": kind,
            "entity": entity_id,
            "text": text,
            "grounded": grounding is not None,
            "confidence": None if grounding is None else round(float(grounding.confidence), 4),
            "kind_confidence": None
            if grounding is None or grounding.kind_confidence is None
            else round(float(grounding.kind_confidence), 4),
            "nodes": nodes.get(entity_id, []),
            "children": kids,
        }

    return [
        entry(
            "task",
            task.id,
            task.description,
            task.grounding,
            [
                entry(
                    "subtask",
                    sub.id,
                    sub.description,
                    sub.grounding,
                    [_item_entry(entry, item) for item in sub.items],
                )
                for sub in task.subtasks
            ],
        )
        for task in hierarchy.tasks
        if not is_null_entity_id(task.id)
    ]


def graph_tree(layout: ViewLayout) -> list[dict[str, Any]]:
    """The tree panel without a hierarchy file: task nodes -> subtask nodes -> item nodes."""
    children: dict[str | None, list] = {}
    for n in layout.nodes:
        if n.layer != Layer.PRIMITIVES:
            children.setdefault(n.parent, []).append(n)

    def entry(node: Any) -> dict[str, Any]:
        kids = [entry(c) for c in children.get(node.id, [])] if node.layer != Layer.ITEMS else []
        return {
            "kind": node.layer.label[:-1],
            "entity": node.entity or node.id,
            "text": node.name,
            "grounded": True,
            "confidence": round(node.confidence, 4),
            "nodes": [node.id],
            "children": kids,
        }

    roots = [n for n in layout.nodes if n.layer == Layer.TASKS]
    return [entry(n) for n in roots]


def _script_json(obj: Any) -> str:
    """JSON safe inside a <script> element: no '<', '>' or '&' can end it early."""
    text = json.dumps(obj, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def render_page(
    graph: SceneGraph,
    hierarchy: TaskHierarchy | None,
    primitives: PrimitiveSet | None,
    title: str,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> str:
    """One standalone HTML page drawing the scene graph in 3D, with the hierarchy in a side panel."""
    package = resources.files("ashita.viz")
    template = (package / "viewer.html").read_text(encoding="utf-8")
    script = (package / "viewer.js").read_text(encoding="utf-8")
    if "</script" in script.lower():
        raise RuntimeError(
            "viewer.js must not contain a closing script tag: it is inlined verbatim"
        )
    page = template.replace("{{TITLE}}", html.escape(title))
    for layer, color in LAYER_COLORS.items():
        page = page.replace("{{COLOR_" + layer.label[:-1].upper() + "}}", color)
    # data and script go in last, so that text inside them is never taken for a placeholder
    head, _, rest = page.partition("{{DATA}}")
    middle, _, tail = rest.partition("{{SCRIPT}}")
    data = _script_json(view_data(graph, hierarchy, primitives, title, config))
    return head + data + middle + script + tail


def write_page(
    path: str | os.PathLike,
    graph: SceneGraph,
    hierarchy: TaskHierarchy | None,
    primitives: PrimitiveSet | None,
    title: str,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> None:
    """Write `render_page(...)` to `path` atomically (temporary file, then rename)."""
    atomic_write_text(path, render_page(graph, hierarchy, primitives, title, config))
