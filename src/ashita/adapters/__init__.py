"""Bridges to other scene-graph ecosystems: Spark-DSG (Hydra, Clio), ConceptGraphs, HOV-SG.

Each source system has one sibling module that only reads its files; the shared steps (turning
per-object features into a validated float32 matrix, axis conventions, the encoder a scene records)
live here. Optional libraries (spark_dsg, yaml) are imported inside the functions that need them, so
`import ashita.adapters` stays light.
"""

from __future__ import annotations

import enum
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ashita.data.primitives import PrimitiveSet
from ashita.errors import AshitaError, FormatError


class SourceFormat(enum.Enum):
    """Map formats that `ashita import` reads."""

    SPARK_DSG = "spark-dsg"
    CONCEPTGRAPHS = "conceptgraphs"
    HOVSG = "hovsg"


class UpAxis(enum.Enum):
    """Which axis points up in the source map; ashita scenes are z-up."""

    Z = "z"
    Y = "y"


@dataclass(frozen=True)
class ImportedMap:
    """Objects read from another system's map, before validation into a PrimitiveSet.

    ids: (N,) int64.  centers, extents: (N, 3) float64, in the source's axes.
    features: one raw vector per object, None where the object has none.
    """

    source: str
    name: str
    ids: np.ndarray
    centers: np.ndarray
    extents: np.ndarray
    features: tuple[np.ndarray | None, ...]
    labels: tuple[str | None, ...]
    object_names: tuple[str, ...]
    """How the source names each object (node symbol, object id), for error messages."""
    encoder: str | None = None
    """The encoder spec the source records for its features, if it records one."""
    encoder_hint: str = ""
    """Advice shown when the encoder is unknown and --encoder was not given."""


@dataclass(frozen=True)
class ImportConfig:
    """How to turn another system's map into an `ashita.scene/1` directory."""

    source_format: SourceFormat
    """Which system wrote the map."""
    source: str
    """The map: a DSG file, a ConceptGraphs .pkl.gz, or a HOV-SG graph folder."""
    encoder: str | None = None
    """Spec of the model that made the features; overrides what the source records."""
    layer: str | None = None
    """spark-dsg only: layer name or key ("SEGMENTS", "2", "3[1]"); default: segments, then objects."""
    up_axis: UpAxis = UpAxis.Z
    """The source's up axis; y-up maps (HOV-SG on HM3D/Habitat) are rotated to z-up."""
    embed_labels: bool = False
    """Replace (or supply) features by text embeddings of the object labels, made by --encoder."""
    include_background: bool = False
    """conceptgraphs only: also import the wall/floor/ceiling background objects."""
    source_config: str | None = None
    """hovsg only: the create_graph config (YAML/JSON) naming the CLIP model that made the embeddings."""
    name: str | None = None
    """Scene name; default: the source file or folder name."""


def read_map(config: ImportConfig) -> ImportedMap:
    """Read the source map named by `config` (no validation of features yet)."""
    if config.source_format is SourceFormat.SPARK_DSG:
        from ashita.adapters.spark_dsg import read_dsg_map

        return read_dsg_map(config.source, layer=config.layer)
    if config.source_format is SourceFormat.CONCEPTGRAPHS:
        from ashita.adapters.conceptgraphs import read_conceptgraphs_map

        return read_conceptgraphs_map(config.source, include_background=config.include_background)
    from ashita.adapters.hovsg import read_hovsg_map

    return read_hovsg_map(config.source, source_config=config.source_config)


def import_map(config: ImportConfig) -> PrimitiveSet:
    """Read a map from another system and turn it into validated primitives."""
    imported = read_map(config)
    return to_primitives(imported, config)


def to_primitives(imported: ImportedMap, config: ImportConfig) -> PrimitiveSet:
    """Validate features and boxes, settle the encoder, convert axes."""
    if len(imported.ids) == 0:
        raise FormatError(f"{imported.source}: the map holds no objects")
    if config.embed_labels:
        encoder = config.encoder
        if encoder is None:
            from ashita.backends.embedding import DEFAULT_ENCODER

            encoder = DEFAULT_ENCODER
        features = embed_labels(imported, encoder)
    else:
        features = stack_features(imported.features, imported.object_names, imported.source)
        encoder = resolve_encoder(imported, config.encoder, features.shape[1])
    centers, extents = imported.centers, imported.extents
    if config.up_axis is UpAxis.Y:
        centers, extents = y_up_to_z_up(centers, extents)
    if not np.all(np.isfinite(centers)) or not np.all(np.isfinite(extents)):
        bad = ~(np.isfinite(centers).all(axis=1) & np.isfinite(extents).all(axis=1))
        raise FormatError(
            f"{imported.source}: object {imported.object_names[int(np.flatnonzero(bad)[0])]} "
            "has a non-finite position or box"
        )
    labels = imported.labels if any(lab is not None for lab in imported.labels) else None
    return PrimitiveSet(
        ids=np.asarray(imported.ids, dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64),
        extents=np.asarray(extents, dtype=np.float64),
        features=features,
        encoder=encoder,
        name=config.name or imported.name,
        labels=labels,
    )


def stack_features(
    vectors: Sequence[np.ndarray | None], names: Sequence[str], source: str | os.PathLike
) -> np.ndarray:
    """One float32 row per object; missing, ragged, NaN or zero features are a FormatError."""
    missing = [names[k] for k, vec in enumerate(vectors) if vec is None or np.size(vec) == 0]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise FormatError(
            f"{source}: {len(missing)} of {len(vectors)} objects have no semantic feature "
            f"({', '.join(missing[:3])}{more}); use --embed-labels to embed their labels instead"
        )
    for k, vec in enumerate(vectors):
        kind = np.asarray(vec).dtype.kind
        if kind not in "biuf":  # a string ("0.1 0.2 ..."), bytes, objects, complex numbers
            raise FormatError(
                f"{source}: the feature of {names[k]} is not numeric (dtype {np.asarray(vec).dtype}); "
                "features must be arrays of numbers"
            )
    flat = [np.asarray(vec, dtype=np.float64).reshape(-1) for vec in vectors]
    dims = np.array([vec.shape[0] for vec in flat])
    if np.any(dims != dims[0]):
        odd = int(np.flatnonzero(dims != dims[0])[0])
        raise FormatError(
            f"{source}: features of inconsistent dimension: {names[0]} has {dims[0]}, "
            f"{names[odd]} has {dims[odd]}"
        )
    features = np.stack(flat)
    bad = ~np.all(np.isfinite(features), axis=1)
    if bad.any():
        raise FormatError(
            f"{source}: NaN or infinite feature for {names[int(np.flatnonzero(bad)[0])]} "
            f"({int(bad.sum())} objects in all)"
        )
    if np.abs(features).max() > np.finfo(np.float32).max:
        raise FormatError(f"{source}: feature values overflow float32")
    zero = np.linalg.norm(features, axis=1) == 0
    if zero.any():
        raise FormatError(f"{source}: all-zero feature for {names[int(np.flatnonzero(zero)[0])]}")
    return features.astype(np.float32)


def embed_labels(imported: ImportedMap, encoder_spec: str) -> np.ndarray:
    """Text embeddings of the object labels (for closed-set maps, or label-only ablations)."""
    unlabelled = [imported.object_names[k] for k, lab in enumerate(imported.labels) if not lab]
    if unlabelled:
        raise FormatError(
            f"{imported.source}: --embed-labels needs a label on every object, but "
            f"{len(unlabelled)} have none (e.g. {unlabelled[0]})"
        )
    from ashita.backends.embedding import make_encoder

    encoder = make_encoder(encoder_spec)
    return np.ascontiguousarray(encoder.encode([str(lab) for lab in imported.labels]), np.float32)


# Output widths of text encoders whose spec names them, to catch a --encoder that cannot be right.
_OPEN_CLIP_DIMS = {
    "RN50": 1024,
    "RN101": 512,
    "ViT-B-32": 512,
    "ViT-B-16": 512,
    "ViT-L-14": 768,
    "ViT-L-14-336": 768,
    "ViT-H-14": 1024,
    "ViT-g-14": 1024,
    "ViT-bigG-14": 1280,
}


def known_encoder_dim(spec: str) -> int | None:
    """The feature width a spec implies, when the spec itself says it (else None)."""
    kind, _, name = spec.partition(":")
    if kind == "wordllama":
        dim = name.rpartition("_")[2]
        return int(dim) if dim.isdigit() else None
    if kind == "open_clip":
        return _OPEN_CLIP_DIMS.get(name.partition("/")[0])
    return None


def resolve_encoder(imported: ImportedMap, override: str | None, dim: int) -> str:
    """The encoder the scene will record: --encoder, else what the source records, else an error."""
    spec = override or imported.encoder
    if spec is None:
        hint = f" ({imported.encoder_hint})" if imported.encoder_hint else ""
        raise AshitaError(
            f"{imported.source}: the map does not record which model made its {dim}-d features; "
            f"pass --encoder SPEC{hint}"
        )
    if ":" not in spec:
        raise AshitaError(
            f"encoder spec '{spec}' must look like KIND:NAME, e.g. open_clip:ViT-H-14/laion2b_s32b_b79k"
        )
    expected = known_encoder_dim(spec)
    if expected is not None and expected != dim:
        raise FormatError(
            f"{imported.source}: features are {dim}-d but encoder '{spec}' makes {expected}-d vectors"
        )
    return spec


def y_up_to_z_up(centers: np.ndarray, extents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate +90 degrees about x: (x, y, z) -> (x, -z, y), so that the source's +y becomes +z."""
    centers = np.asarray(centers, dtype=np.float64)
    extents = np.asarray(extents, dtype=np.float64)
    return (
        np.stack([centers[:, 0], -centers[:, 2], centers[:, 1]], axis=1),
        extents[:, [0, 2, 1]],
    )


def aabb_of_points(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(center, extent) of the axis-aligned box of (M, 3) points, ignoring non-finite rows."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.shape[0] == 0:
        raise ValueError("no finite points")
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2, hi - lo


def default_scene_name(source: str | os.PathLike) -> str:
    path = Path(source).resolve()
    while path.name in ("graph", "objects") and path.parent != path:
        path = path.parent
    name = path.name
    for suffix in (".gz", ".pkl", ".json", ".sparkdsg", ".bson"):
        name = name.removesuffix(suffix)
    return name or "scene"


__all__ = [
    "ImportConfig",
    "ImportedMap",
    "SourceFormat",
    "UpAxis",
    "aabb_of_points",
    "import_map",
    "read_map",
    "stack_features",
    "to_primitives",
    "y_up_to_z_up",
]
