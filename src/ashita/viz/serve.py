"""Interactive 3D view of a scene graph in the browser through viser (the `[viewer]` extra)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ashita.data import Layer, PrimitiveSet, SceneGraph, TaskHierarchy
from ashita.errors import BackendError
from ashita.viz.layout import (
    DEFAULT_LAYOUT,
    HOME_PITCH,
    HOME_YAW,
    STACKED_LAYERS,
    LayoutConfig,
    ViewLayout,
    layout_scene,
)
from ashita.viz.page import LAYER_COLORS, hierarchy_tree

#: Sphere radius of each stacked layer, as a share of the gap between layers.
SPHERE_RADIUS = {Layer.ITEMS: 0.07, Layer.SUBTASKS: 0.09, Layer.TASKS: 0.11}

# corner pairs of a box's 12 edges; corner k has bit 0 -> x, bit 1 -> y, bit 2 -> z at the max side
_BOX_EDGES = np.array(
    [[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)
_CORNER_SIGNS = (
    np.array([[(k >> b) & 1 for b in range(3)] for k in range(8)], dtype=np.float64) - 0.5
)


@dataclass
class ServedScene:
    """What was added to the viser scene: handles by node id and counts per kind."""

    handles: dict[str, Any] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def _rgb(hex_color: str) -> tuple[int, int, int]:
    value = int(hex_color.lstrip("#"), 16)
    return (value >> 16) & 255, (value >> 8) & 255, value & 255


def _import_viser() -> Any:
    try:
        import viser
    except ImportError:
        raise BackendError(
            "the interactive viewer needs viser: pip install 'ashita[viewer]'"
        ) from None
    return viser


def box_edges(centers: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Wireframe segments of axis-aligned boxes: (N, 3) centres and extents -> (12 N, 2, 3)."""
    corners = centers[:, None, :] + _CORNER_SIGNS[None, :, :] * extents[:, None, :]  # (N, 8, 3)
    return corners[:, _BOX_EDGES].reshape(-1, 2, 3)


def populate(
    server: Any, layout: ViewLayout, hierarchy: TaskHierarchy | None, title: str
) -> ServedScene:
    """Add the layout's boxes, spheres, edges and labels to a running viser server."""
    scene = server.scene
    served = ServedScene()
    scene.set_up_direction("+z")
    heights = layout.layer_heights
    gap = heights[Layer.ITEMS.label] - heights["top"]
    lo, hi = np.asarray(layout.scene_min), np.asarray(layout.scene_max)
    span = hi - lo
    scene.add_grid(
        "/floor",
        width=float(span[0] + 2),
        height=float(span[1] + 2),
        position=(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), float(heights["floor"])),
        cell_size=0.5,
        section_size=1.0,
    )
    green = _rgb(LAYER_COLORS[Layer.PRIMITIVES])
    prims = [n for n in layout.nodes if n.layer == Layer.PRIMITIVES]
    # primitives under an item as boxes; the others faint, like the page
    for n in prims:
        if n.parent is not None:
            served.handles[n.id] = scene.add_box(
                f"/primitives/{n.id}",
                color=green,
                dimensions=n.extent,
                position=n.center,
                wireframe=True,
                cast_shadow=False,
            )
    faint = [n for n in prims if n.parent is None]
    if faint:
        # one batched object: a real scene can have thousands of unused primitives
        segments = box_edges(
            np.array([n.center for n in faint]), np.array([n.extent for n in faint])
        )
        pale = tuple(int(c + (255 - c) * 0.65) for c in green)
        served.handles["primitives/other"] = scene.add_line_segments(
            "/primitives/other",
            points=segments.astype(np.float32),
            colors=pale,
            thickness=1.0,
            thickness_units="screen",
        )
    by_id = {n.id: n for n in layout.nodes}
    for layer in STACKED_LAYERS:
        color = _rgb(LAYER_COLORS[layer])
        for n in (n for n in layout.nodes if n.layer == layer):
            path = f"/{layer.label}/{n.id}"
            served.handles[n.id] = scene.add_icosphere(
                path,
                radius=SPHERE_RADIUS[layer] * gap,
                color=color,
                position=n.position,
                subdivisions=2,
                cast_shadow=False,
            )
            scene.add_label(
                f"{path}/label",
                f"{n.name} ({n.confidence:.2f})",
                position=(0.0, 0.0, 1.6 * SPHERE_RADIUS[layer] * gap),
            )
    edges = [(n, by_id[n.parent]) for n in layout.nodes if n.parent is not None]
    for layer in STACKED_LAYERS:
        segs = np.array(
            [[c.position, p.position] for c, p in edges if p.layer == layer], dtype=np.float32
        ).reshape(-1, 2, 3)
        if len(segs):
            served.handles[f"edges/{layer.label}"] = scene.add_line_segments(
                f"/edges/{layer.label}",
                points=segs,
                colors=_rgb(LAYER_COLORS[layer]),
                thickness=1.5,
                thickness_units="screen",
            )
    server.gui.add_markdown(_tree_markdown(title, layout, hierarchy))
    _frame_camera(server, layout)
    served.counts = {**layout.counts(), "edges": len(edges)}
    return served


def _frame_camera(server: Any, layout: ViewLayout) -> None:
    """Start clients looking at the whole stack from above one corner, as the page does."""
    lo = np.minimum(
        layout.scene_min, [layout.scene_min[0], layout.scene_min[1], layout.layer_heights["floor"]]
    )
    hi = np.maximum(
        layout.scene_max,
        [layout.scene_max[0], layout.scene_max[1], layout.layer_heights[Layer.TASKS.label]],
    )
    center = (lo + hi) / 2
    radius = max(0.5, float(np.linalg.norm(hi - lo)) / 2)
    yaw, pitch, fov = HOME_YAW, HOME_PITCH, np.deg2rad(50.0)  # the page's home view
    back = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    camera = server.initial_camera
    camera.up = (0.0, 0.0, 1.0)
    camera.look_at = tuple(float(v) for v in center)
    camera.position = tuple(float(v) for v in center + back * radius / np.sin(fov / 2))


def _tree_markdown(title: str, layout: ViewLayout, hierarchy: TaskHierarchy | None) -> str:
    lines = [f"**{title}**", ""]
    if hierarchy is None:
        return "\n".join([*lines, "(no hierarchy file)"])
    for task in hierarchy_tree(hierarchy, layout):
        lines.append(f"- {'●' if task['grounded'] else '○'} **{task['text']}**")
        for sub in task["children"]:
            lines.append(f"    - {'●' if sub['grounded'] else '○'} {sub['text']}")
            for item in sub["children"]:
                lines.append(f"        - {'●' if item['grounded'] else '○'} {item['text']}")
    return "\n".join([*lines, "", "● grounded · ○ ungrounded"])


def start_server(
    graph: SceneGraph,
    hierarchy: TaskHierarchy | None,
    primitives: PrimitiveSet | None,
    title: str = "ashita",
    host: str = "0.0.0.0",
    port: int = 8080,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> tuple[Any, ServedScene]:
    """Start a viser server showing the scene graph; the caller stops it (`server.stop()`)."""
    viser = _import_viser()
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        served = populate(
            server, layout_scene(graph, primitives, hierarchy, config), hierarchy, title
        )
    except BaseException:
        server.stop()
        raise
    return server, served


def serve(
    graph: SceneGraph,
    hierarchy: TaskHierarchy | None,
    primitives: PrimitiveSet | None,
    title: str = "ashita",
    host: str = "0.0.0.0",
    port: int = 8080,
    config: LayoutConfig = DEFAULT_LAYOUT,
) -> None:
    """Serve the scene graph until Ctrl-C."""
    server, _ = start_server(graph, hierarchy, primitives, title, host, port, config)
    shown = "localhost" if host in ("0.0.0.0", "::") else host
    print(f"viser viewer at http://{shown}:{server.get_port()} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
