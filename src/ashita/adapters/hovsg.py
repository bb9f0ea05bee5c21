"""Read a HOV-SG graph folder: `objects/<object_id>.ply` points + `objects/<object_id>.json` metadata.

Layout written by HOV-SG's `Graph.save_graph(<save_path>/graph)`: folders `floors/`, `rooms/`,
`objects/`; each object JSON holds `object_id` (e.g. "0_1_3": floor 0, room 1, object 3),
`room_id`, `name`, `vertices` and `embedding` (the CLIP feature as a list, "" when absent). The
point cloud (.ply, written by open3d: binary little-endian doubles, maybe ascii) gives the box.
HOV-SG keeps the dataset's axes: HM3D/Habitat maps are y-up (import them with --up-axis y).

The CLIP model is named in HOV-SG's create_graph config (`models.clip.type`, `.checkpoint`), which
is not saved with the graph; pass it with --source-config or give --encoder.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ashita.adapters import ImportedMap, aabb_of_points, default_scene_name
from ashita.data.io import MAX_JSON_BYTES, read_bytes_capped, read_json
from ashita.errors import BackendError, FormatError

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def read_ply_points(path: str | os.PathLike) -> np.ndarray:
    """The (M, 3) float64 x, y, z of a PLY file's vertex element (ascii or binary)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FormatError(f"{path}: not a PLY file")
    newline = data.find(b"\n", end)
    body_start = newline + 1 if newline >= 0 else len(data)
    header = data[:end].decode("ascii", errors="replace").splitlines()
    encoding = None
    elements: list[tuple[str, int, list[tuple[str, str, str | None]]]] = []
    for line in header[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            encoding = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list" and len(words) == 5:
                elements[-1][2].append(
                    (words[4], _ply_type(words[3], path), _ply_type(words[2], path))
                )
            elif len(words) == 3:
                elements[-1][2].append((words[2], _ply_type(words[1], path), None))
            else:
                raise FormatError(f"{path}: malformed PLY property line '{line}'")
    if encoding not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(f"{path}: unsupported PLY format '{encoding}'")
    body = data[body_start:]
    try:
        if encoding == "ascii":
            return _ascii_vertices(body.decode("ascii").split(), elements, path)
        return _binary_vertices(
            body, elements, "<" if encoding == "binary_little_endian" else ">", path
        )
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: truncated or malformed PLY data ({exc})") from None


def _ply_type(name: str, path: Path) -> str:
    if name not in _PLY_TYPES:
        raise FormatError(f"{path}: unknown PLY property type '{name}'")
    return _PLY_TYPES[name]


def _xyz(names: list[str], path: Path) -> list[int]:
    try:
        return [names.index(axis) for axis in ("x", "y", "z")]
    except ValueError:
        raise FormatError(f"{path}: PLY vertices lack x, y, z properties") from None


def _ascii_vertices(tokens: list[str], elements: list, path: Path) -> np.ndarray:
    cursor = 0
    for name, count, props in elements:
        scalar = all(list_type is None for _, _, list_type in props)
        if name == "vertex":
            if not scalar:
                raise FormatError(f"{path}: PLY vertices with list properties are not supported")
            width = len(props)
            values = np.asarray(tokens[cursor : cursor + count * width], dtype=np.float64)
            if values.size != count * width:
                raise ValueError(f"expected {count} vertices")
            return values.reshape(count, width)[:, _xyz([p[0] for p in props], path)]
        for _ in range(count):
            for _, _, list_type in props:
                cursor += 1 + (int(tokens[cursor]) if list_type is not None else 0)
    raise FormatError(f"{path}: PLY file has no vertex element")


def _binary_vertices(body: bytes, elements: list, order: str, path: Path) -> np.ndarray:
    offset = 0
    for name, count, props in elements:
        scalar = all(list_type is None for _, _, list_type in props)
        if scalar:
            dtype = np.dtype([(prop, order + kind) for prop, kind, _ in props])
            if name == "vertex":
                table = np.frombuffer(body, dtype=dtype, count=count, offset=offset)
                names = [p[0] for p in props]
                _xyz(names, path)
                return np.stack([table[a].astype(np.float64) for a in ("x", "y", "z")], axis=1)
            offset += dtype.itemsize * count
            continue
        if name == "vertex":
            raise FormatError(f"{path}: PLY vertices with list properties are not supported")
        for _ in range(count):  # elements before the vertices with lists: walk them
            for _, kind, list_type in props:
                if list_type is None:
                    offset += np.dtype(kind).itemsize
                else:
                    length = int(np.frombuffer(body, order + list_type, 1, offset)[0])
                    offset += np.dtype(list_type).itemsize + length * np.dtype(kind).itemsize
    raise FormatError(f"{path}: PLY file has no vertex element")


def find_objects_dir(source: Path) -> Path:
    """The folder of per-object files: SOURCE/objects, SOURCE/graph/objects, or SOURCE itself."""
    if not source.is_dir():
        raise FormatError(f"{source}: not a folder (expected a HOV-SG graph folder with objects/)")
    for candidate in (source / "objects", source / "graph" / "objects", source):
        if candidate.is_dir() and any(candidate.glob("*.json")):
            return candidate
    raise FormatError(
        f"{source}: not a HOV-SG graph folder (no objects/<id>.json files in it or in graph/objects)"
    )


def _natural_key(text: str) -> list[Any]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def hovsg_encoder_from_config(config: dict[str, Any]) -> str | None:
    """The open_clip spec HOV-SG's config names (models.clip.type / checkpoint), if it maps to one."""
    clip = (
        ((config.get("models") or {}).get("clip"))
        if isinstance(config.get("models"), dict)
        else None
    )
    if not isinstance(clip, dict) or not isinstance(clip.get("type"), str):
        return None
    model = {"ViT-H-14": "ViT-H-14", "ViT-L/14@336px": "ViT-L-14-336", "ViT-L-14": "ViT-L-14"}.get(
        clip["type"]
    )
    checkpoint = Path(str(clip.get("checkpoint", ""))).name
    tag = checkpoint.rsplit(".", 1)[0] if checkpoint else ""
    # Only open_clip's own pretrained tags are known models; fine-tuned checkpoints (e.g. OVSeg's)
    # are not, and need an explicit --encoder.
    if model is None or not re.fullmatch(
        r"(laion|openai|datacomp|commonpool|dfn|metaclip)\w*", tag
    ):
        return None
    return f"open_clip:{model}/{tag}"


def _read_config(path: Path) -> dict[str, Any]:
    if path.suffix == ".json":
        data = read_json(path)
    else:
        text = read_bytes_capped(path, MAX_JSON_BYTES, "config file").decode("utf-8", "replace")
        try:
            import yaml
        except ImportError as exc:
            raise BackendError("reading a YAML config needs PyYAML: pip install pyyaml") from exc
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise FormatError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict):
        raise FormatError(f"{path}: config must be a mapping")
    return data


def read_hovsg_map(source: str | os.PathLike, source_config: str | None = None) -> ImportedMap:
    """The objects of a HOV-SG graph folder with boxes from their point clouds and CLIP embeddings."""
    root = Path(source)
    objects_dir = find_objects_dir(root)
    files = sorted(objects_dir.glob("*.json"), key=lambda p: _natural_key(p.stem))
    centers, extents, labels, names = [], [], [], []
    features: list[np.ndarray | None] = []
    for file in files:
        meta = read_json(file, allow_nan=True)  # HOV-SG's json.dump writes NaN as is
        if not isinstance(meta, dict) or "embedding" not in meta:
            raise FormatError(f"{file}: not a HOV-SG object (no 'embedding' field)")
        object_id = str(meta.get("object_id", file.stem))
        embedding = meta["embedding"]
        if embedding in ("", None, []):
            features.append(None)
        else:
            try:
                features.append(np.asarray(embedding, dtype=np.float64))
            except (TypeError, ValueError):
                raise FormatError(f"{file}: 'embedding' is not a list of numbers") from None
        ply = file.with_suffix(".ply")
        if ply.is_file():
            points = read_ply_points(ply)
        else:
            points = np.asarray(meta.get("vertices") or [], dtype=np.float64)
            if points.ndim != 2 or points.shape[1] != 3:
                raise FormatError(
                    f"{file}: no {ply.name} beside it, and 'vertices' is not an (M, 3) list "
                    f"(got shape {points.shape}) to take the box from"
                )
        try:
            center, extent = aabb_of_points(points)
        except ValueError:
            raise FormatError(
                f"{ply if ply.is_file() else file}: object has no finite points"
            ) from None
        centers.append(center)
        extents.append(extent)
        name = meta.get("name")
        labels.append(str(name) if isinstance(name, str) and name else None)
        names.append(f"object {object_id}")
    encoder = None
    hint = (
        "HOV-SG's default is open_clip ViT-H-14 laion2b_s32b_b79k (1024-d), or give --source-config"
    )
    if source_config is not None:
        config_path = Path(source_config)
        encoder = hovsg_encoder_from_config(_read_config(config_path))
        if encoder is None:
            hint = f"{config_path} names no open_clip pretrained model ashita knows"
    return ImportedMap(
        source=str(objects_dir),
        name=default_scene_name(root),
        ids=np.arange(len(files), dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64).reshape(-1, 3),
        extents=np.asarray(extents, dtype=np.float64).reshape(-1, 3),
        features=tuple(features),
        labels=tuple(labels),
        object_names=tuple(names),
        encoder=encoder,
        encoder_hint=hint,
    )
