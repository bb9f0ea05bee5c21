"""Spark-DSG bridge: export the task-driven scene graph as a DSG, import Hydra / Clio layers.

Requires the `sparkdsg` extra (spark_dsg >= 1.1), imported only inside these functions.

Layer conventions (spark_dsg `DsgLayers`, the same in the 1.0 and 1.1 series): SEGMENTS = layer 1
(Clio's object primitives), OBJECTS = layer 2 (Hydra's objects; Clio's task-relevant clusters),
PLACES = 3, ROOMS = 4, BUILDINGS = 5. Semantic features are `attrs.semantic_feature`, a D x k float
matrix (Clio stores one column per view or a single column); ashita uses the mean column.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ashita.adapters import ImportedMap, default_scene_name
from ashita.data.io import set_output_mode
from ashita.data.primitives import PrimitiveSet
from ashita.data.scene_graph import Layer, SceneGraph
from ashita.errors import BackendError, FormatError

if TYPE_CHECKING:
    import spark_dsg

# ashita layer -> (spark_dsg layer id, node-symbol category); ids start at 1 because a DSG's
# layer 0 is conventionally the mesh.
DSG_LAYERS: dict[Layer, tuple[int, str]] = {
    layer: (int(layer) + 1, layer.prefix) for layer in Layer
}
DSG_EXTENSIONS = (".sparkdsg", ".json", ".bson")
METADATA_KEY = "ashita"


def require_spark_dsg() -> Any:
    try:
        import spark_dsg
    except ImportError as exc:
        raise BackendError(
            "spark_dsg is not installed: pip install 'ashita[sparkdsg]' (or pip install spark-dsg)"
        ) from exc
    return spark_dsg


# --------------------------------------------------------------------------------------- export


def scene_graph_to_dsg(
    graph: SceneGraph, primitives: PrimitiveSet | None = None
) -> spark_dsg.DynamicSceneGraph:
    """The task-driven scene graph as a Spark-DSG graph: one named layer per level, child->parent edges.

    Primitive nodes carry their feature as `semantic_feature` (a D x 1 column) when `primitives`
    holds their primitive id. Every node's metadata holds its ashita id, entity, confidence, layer.
    """
    dsg = require_spark_dsg()
    keys = {layer: dsg.LayerKey(layer_id) for layer, (layer_id, _) in DSG_LAYERS.items()}
    out = dsg.DynamicSceneGraph(list(keys.values()), {layer.label: keys[layer] for layer in Layer})
    rows = primitives.index_of() if primitives is not None else {}
    symbols: dict[str, int] = {}
    for layer, (_, category) in DSG_LAYERS.items():
        for index, node in enumerate(graph.layer(layer)):
            attrs = dsg.SemanticNodeAttributes()
            attrs.name = node.name
            attrs.position = np.asarray(node.center, dtype=np.float64)
            attrs.bounding_box = dsg.BoundingBox(
                np.asarray(node.extent, dtype=np.float32), np.asarray(node.center, dtype=np.float32)
            )
            metadata: dict[str, Any] = {
                "node_id": node.id,
                "layer": layer.label,
                "entity": node.entity,
                "confidence": float(node.confidence),
            }
            if node.primitive_id is not None:
                metadata["primitive_id"] = int(node.primitive_id)
                row = rows.get(int(node.primitive_id))
                if row is not None:
                    feature = np.asarray(primitives.features[row], dtype=np.float32)  # type: ignore[union-attr]
                    attrs.semantic_feature = feature.reshape(-1, 1)
            attrs.metadata.set(metadata)
            symbol = dsg.NodeSymbol(category, index).value
            if not out.add_node(keys[layer], symbol, attrs):
                raise FormatError(f"spark_dsg refused node {node.id} on layer {layer.label}")
            symbols[node.id] = symbol
    for child, parent in graph.edges():
        if not out.insert_edge(symbols[child], symbols[parent]):
            raise FormatError(f"spark_dsg refused edge {child} -> {parent}")
    out.metadata.set(
        {
            METADATA_KEY: {
                "format": "ashita.scene_graph/1",
                "scene": graph.scene,
                "encoder": graph.encoder or (primitives.encoder if primitives is not None else ""),
                "layers": [layer.label for layer in Layer],
            }
        }
    )
    return out


def save_dsg(graph: SceneGraph, primitives: PrimitiveSet | None, path: str | os.PathLike) -> None:
    """Write the scene graph as a Spark-DSG file (.sparkdsg binary, or .json / .bson), atomically."""
    path = Path(path)
    if path.suffix not in DSG_EXTENSIONS:
        raise FormatError(
            f"{path}: spark_dsg files must end in {', '.join(DSG_EXTENSIONS)} (got '{path.suffix}')"
        )
    dsg_graph = scene_graph_to_dsg(graph, primitives)
    path.parent.mkdir(parents=True, exist_ok=True)
    # spark_dsg picks the encoding from the extension, so the temporary file keeps it.
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    try:
        dsg_graph.save(tmp, include_mesh=False)
        if os.path.getsize(tmp) == 0:
            raise FormatError(f"{path}: spark_dsg wrote an empty file")
        set_output_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --------------------------------------------------------------------------------------- import

# Layers tried, in order, when --layer is not given: ashita's own export, Clio's segments
# (its object primitives), then objects (Hydra's objects, Clio's clusters).
_AUTO_LAYERS: tuple[tuple[str, int], ...] = (("primitives", -1), ("SEGMENTS", 1), ("OBJECTS", 2))


def load_dsg(path: str | os.PathLike) -> spark_dsg.DynamicSceneGraph:
    """Load a DSG file (any encoding spark_dsg reads); errors name the file."""
    dsg = require_spark_dsg()
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    try:
        return dsg.DynamicSceneGraph.load(str(path))
    except Exception as exc:  # spark_dsg raises RuntimeError with its own (often multi-line) text
        reason = " ".join(str(exc).split())[:200]
        raise FormatError(f"{path}: not a readable spark_dsg scene graph ({reason})") from None


def _layer_key_from_text(graph: Any, text: str, path: Path) -> Any:
    dsg = require_spark_dsg()
    match = re.fullmatch(r"\s*(\d+)\s*(?:[\[:]\s*(\d+)\s*\]?)?\s*", text)
    if match:
        layer, partition = int(match.group(1)), int(match.group(2) or 0)
        if not graph.has_layer(layer, partition):
            raise FormatError(f"{path}: has no layer {text} (layers: {_describe_layers(graph)})")
        return dsg.LayerKey(layer, partition)
    names = {name.lower(): key for name, key in graph.layer_names.items()}
    key = names.get(text.strip().lower())
    if key is None:
        standard = dsg.DsgLayers.name_to_layer_id(text.strip().upper())
        if standard is not None and graph.has_layer(standard.layer, standard.partition):
            key = standard
    if key is None:
        raise FormatError(f"{path}: has no layer '{text}' (layers: {_describe_layers(graph)})")
    return key


def _describe_layers(graph: Any) -> str:
    names = {(k.layer, k.partition): n for n, k in graph.layer_names.items()}
    parts = []
    for key in graph.layer_keys:
        label = f"{key.layer}" + (f"[{key.partition}]" if key.partition else "")
        name = names.get((key.layer, key.partition))
        count = graph.get_layer(key.layer, key.partition).num_nodes()
        parts.append(f"{label}{' ' + name if name else ''}: {count} nodes")
    return ", ".join(parts) or "none"


def _has_features(layer: Any) -> bool:
    return any(_feature_of(node.attributes) is not None for node in layer.nodes)


def _choose_layer(graph: Any, path: Path) -> Any:
    dsg = require_spark_dsg()
    candidates = []
    for name, layer_id in _AUTO_LAYERS:
        key = graph.get_layer_key(name) if layer_id < 0 else dsg.LayerKey(layer_id)
        if key is None or not graph.has_layer(key.layer, key.partition):
            continue
        layer = graph.get_layer(key.layer, key.partition)
        if layer.num_nodes() > 0:
            candidates.append((key, layer))
    for key, layer in candidates:
        if _has_features(layer):
            return key
    if candidates:
        return candidates[0][0]
    raise FormatError(
        f"{path}: no segments or objects layer with nodes (layers: {_describe_layers(graph)}); "
        "choose one with --layer"
    )


def _feature_of(attrs: Any) -> np.ndarray | None:
    feature = getattr(attrs, "semantic_feature", None)
    if feature is None:
        return None
    feature = np.asarray(feature, dtype=np.float64)
    if feature.size == 0:
        return None
    # A D x k matrix holds k feature columns (Clio: one per view); their mean is the object's.
    return feature.mean(axis=1) if feature.ndim == 2 else feature.reshape(-1)


def _box_of(attrs: Any, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    box = getattr(attrs, "bounding_box", None)
    if box is None or not box.is_valid():
        return position, np.zeros(3)
    # Corners cover rotated (OBB) boxes too; their axis-aligned hull is what a scene stores.
    corners = np.asarray(box.corners(), dtype=np.float64).reshape(-1, 3)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return (lo + hi) / 2, hi - lo


def _label_of(node: Any, labelspace: Any) -> str | None:
    attrs = node.attributes
    name = str(getattr(attrs, "name", "") or "").strip()
    if name and name not in (node.id.str(), node.id.str(False), str(node.id)):
        return name
    label = getattr(attrs, "semantic_label", None)
    if labelspace and label is not None:
        category = labelspace.get_category(int(label))
        if category:
            return str(category)
    return None


def _recorded_primitive_id(node: Any) -> int | None:
    try:
        value = node.attributes.metadata.get().get("primitive_id")
    except Exception:  # metadata that is not JSON-decodable is no record at all
        return None
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _recorded_encoder(graph: Any) -> str | None:
    try:
        metadata = dict(graph.metadata.get())
    except Exception:  # metadata that is not JSON-decodable is no record at all
        return None
    record = metadata.get(METADATA_KEY)
    if (
        isinstance(record, dict)
        and isinstance(record.get("encoder"), str)
        and ":" in record["encoder"]
    ):
        return str(record["encoder"])
    return None


def read_dsg_map(source: str | os.PathLike, layer: str | None = None) -> ImportedMap:
    """The nodes of one layer of a DSG file, with positions, boxes, features and labels."""
    path = Path(source)
    graph = load_dsg(path)
    key = _layer_key_from_text(graph, layer, path) if layer else _choose_layer(graph, path)
    view = graph.get_layer(key.layer, key.partition)
    nodes = list(view.nodes)
    try:
        labelspace = graph.get_labelspace(key.layer, key.partition)
    except Exception:  # older graphs have no labelspace record
        labelspace = None
    category_ids = [int(node.id.category_id) for node in nodes]
    # ashita's own export records primitive ids; otherwise short per-layer indices when they are
    # unique (they are for Hydra and Clio), else full node symbols.
    recorded = [_recorded_primitive_id(node) for node in nodes]
    if nodes and all(r is not None for r in recorded) and len(set(recorded)) == len(recorded):
        category_ids = [int(r) for r in recorded]  # type: ignore[arg-type]
    use_index = len(set(category_ids)) == len(category_ids)
    ids, centers, extents, features, labels, names = [], [], [], [], [], []
    for node, index in zip(nodes, category_ids, strict=True):
        attrs = node.attributes
        position = np.asarray(attrs.position, dtype=np.float64).reshape(3)
        center, extent = _box_of(attrs, position)
        ids.append(index if use_index else int(node.id.value))
        centers.append(center)
        extents.append(extent)
        features.append(_feature_of(attrs))
        labels.append(_label_of(node, labelspace))
        names.append(f"node {node.id.str()}")
    layer_label = f"{key.layer}" + (f"[{key.partition}]" if key.partition else "")
    return ImportedMap(
        source=f"{path} (layer {layer_label})",
        name=default_scene_name(path),
        ids=np.asarray(ids, dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64).reshape(-1, 3),
        extents=np.asarray(extents, dtype=np.float64).reshape(-1, 3),
        features=tuple(features),
        labels=tuple(labels),
        object_names=tuple(names),
        encoder=_recorded_encoder(graph),
        encoder_hint=(
            "Clio's default is OpenAI CLIP ViT-L/14 (768-d, e.g. open_clip:ViT-L-14/openai); "
            "its ViT-H-14 option is open_clip:ViT-H-14/laion2b_s32b_b79k (1024-d)"
        ),
    )
