"""The task-driven 3D scene graph: primitives -> items -> subtasks -> tasks."""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from ashita.data.io import as_vector3, atomic_write_json, read_json, require
from ashita.data.schema import check_document
from ashita.errors import FormatError

SCENE_GRAPH_FORMAT = "ashita.scene_graph/1"


class Layer(IntEnum):
    """Layers of the task-driven scene graph, bottom to top."""

    PRIMITIVES = 0
    ITEMS = 1
    SUBTASKS = 2
    TASKS = 3

    @property
    def label(self) -> str:
        return self.name.lower()

    @property
    def prefix(self) -> str:
        """The letter that starts the ids of this layer's nodes ("p12", "i3", "s7", "t9")."""
        return self.name[0].lower()


@dataclass(frozen=True)
class SceneNode:
    """One node; `entity` is the hierarchy id it stands for (None for primitives)."""

    id: str
    layer: Layer
    name: str
    center: tuple[float, ...]
    extent: tuple[float, ...]
    confidence: float = 1.0
    entity: str | None = None
    parent: str | None = None
    primitive_id: int | None = None

    @property
    def center_array(self) -> np.ndarray:
        return np.asarray(self.center, dtype=np.float64)


@dataclass(frozen=True)
class SceneGraph:
    """Nodes of all layers with child -> parent edges (a forest rooted at task nodes)."""

    nodes: tuple[SceneNode, ...]
    scene: str = "scene"
    encoder: str = ""

    def __post_init__(self) -> None:
        ids = [n.id for n in self.nodes]
        if len(set(ids)) != len(ids):
            raise FormatError("duplicate scene-graph node ids")
        known = set(ids)
        for node in self.nodes:
            if node.parent is not None and node.parent not in known:
                raise FormatError(f"node {node.id} has unknown parent {node.parent}")

    @functools.cached_property
    def _by_id(self) -> dict[str, SceneNode]:
        return {n.id: n for n in self.nodes}

    @functools.cached_property
    def _children(self) -> dict[str, list[SceneNode]]:
        children: dict[str, list[SceneNode]] = {}
        for n in self.nodes:
            if n.parent is not None:
                children.setdefault(n.parent, []).append(n)
        return children

    @functools.cached_property
    def _layers(self) -> dict[Layer, list[SceneNode]]:
        layers: dict[Layer, list[SceneNode]] = {layer: [] for layer in Layer}
        for n in self.nodes:
            layers[n.layer].append(n)
        return layers

    def layer(self, layer: Layer) -> list[SceneNode]:
        """The nodes of one layer, in node order."""
        return list(self._layers[layer])

    def node(self, node_id: str) -> SceneNode:
        """The node with this id (KeyError if none), in O(1)."""
        return self._by_id[node_id]

    def children(self, node_id: str) -> list[SceneNode]:
        """The nodes whose parent is `node_id`, in node order, in O(1)."""
        return list(self._children.get(node_id, ()))

    def nodes_of(self, entity_id: str) -> list[SceneNode]:
        """The nodes standing for one hierarchy entity."""
        return [n for n in self.nodes if n.entity == entity_id]

    def edges(self) -> list[tuple[str, str]]:
        return [(n.id, n.parent) for n in self.nodes if n.parent is not None]

    def counts(self) -> dict[str, int]:
        return {layer.label: len(self.layer(layer)) for layer in Layer}

    def to_json(self) -> dict[str, Any]:
        return {
            "format": SCENE_GRAPH_FORMAT,
            "scene": self.scene,
            "encoder": self.encoder,
            "layers": [layer.label for layer in Layer],
            "nodes": [
                {
                    "id": n.id,
                    "layer": n.layer.label,
                    "name": n.name,
                    "entity": n.entity,
                    "center": [float(v) for v in n.center],
                    "extent": [float(v) for v in n.extent],
                    "confidence": float(n.confidence),
                    **({"primitive_id": int(n.primitive_id)} if n.primitive_id is not None else {}),
                }
                for n in self.nodes
            ],
            "edges": [[child, parent] for child, parent in self.edges()],
        }

    @classmethod
    def from_json(cls, obj: Any, path: str | os.PathLike = "<scene graph>") -> SceneGraph:
        require(isinstance(obj, dict), path, "scene graph must be a JSON object")
        require(
            obj.get("format") == SCENE_GRAPH_FORMAT,
            path,
            f"format is '{obj.get('format')}', expected '{SCENE_GRAPH_FORMAT}'",
        )
        check_document(obj, "scene_graph", path)
        by_label = {layer.label: layer for layer in Layer}
        parents: dict[str, str] = {}
        for edge in obj.get("edges", []):
            require(
                isinstance(edge, list) and len(edge) == 2, path, "each edge must be [child, parent]"
            )
            parents[str(edge[0])] = str(edge[1])
        nodes = []
        for k, n in enumerate(obj.get("nodes", [])):
            require(
                n.get("layer") in by_label, path, f"nodes[{k}] has unknown layer {n.get('layer')!r}"
            )
            nodes.append(
                SceneNode(
                    id=str(n["id"]),
                    layer=by_label[n["layer"]],
                    name=str(n.get("name", "")),
                    center=tuple(as_vector3(n["center"], path, f"nodes[{k}].center").tolist()),
                    extent=tuple(as_vector3(n["extent"], path, f"nodes[{k}].extent").tolist()),
                    confidence=float(n.get("confidence", 1.0)),
                    entity=n.get("entity"),
                    parent=parents.get(str(n["id"])),
                    primitive_id=n.get("primitive_id"),
                )
            )
        try:
            return cls(
                nodes=tuple(nodes),
                scene=str(obj.get("scene", "scene")),
                encoder=str(obj.get("encoder", "")),
            )
        except FormatError as exc:
            raise FormatError(f"{path}: {exc}") from None


def load_scene_graph(path: str | os.PathLike) -> SceneGraph:
    return SceneGraph.from_json(read_json(path), path)


def save_scene_graph(graph: SceneGraph, path: str | os.PathLike) -> None:
    atomic_write_json(path, graph.to_json())
