"""Read a ConceptGraphs object map (`*.pkl.gz`) without trusting the pickle.

Supported layouts (all gzipped pickles written by ConceptGraphs' own scripts):

- the mapping result `pcd_saves/full_pcd_*.pkl.gz` / `pcd_*.pkl.gz`: a dict with `objects`
  (`MapObjectList.to_serializable()`), optional `bg_objects`, `cfg`, `class_names`, `class_colors`
  and, in the 2024 streamlined pipeline, `edges`;
- the captioned map `sg_cache/map/scene_map_cfslam_pruned.pkl.gz`: a bare list of objects.

Each object is a dict with `clip_ft` (D,) numpy image feature, `pcd_np` (M, 3) points, `bbox_np`
(8, 3) oriented-box corners, `class_name` / `class_id` per detection, and, once captioned,
`caption_dict` with an `object_tag`.

Unpickling runs arbitrary code in general. `SafeUnpickler` only constructs numpy arrays, numpy
scalars and plain builtins; any other class named in the file (omegaconf configs, torch tensors,
open3d objects) becomes an inert `OpaqueObject` that records its arguments and runs nothing.
"""

from __future__ import annotations

import builtins
import gzip
import io
import os
import pickle
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ashita.adapters import ImportedMap, aabb_of_points, default_scene_name
from ashita.data.io import check_regular_file, read_bytes_capped
from ashita.errors import FormatError

CONCEPTGRAPHS_ENCODER_HINT = (
    "ConceptGraphs' own pipelines compute clip_ft with open_clip ViT-H-14 laion2b_s32b_b79k "
    "(1024-d): --encoder open_clip:ViT-H-14/laion2b_s32b_b79k"
)


class OpaqueObject:
    """Inert stand-in for a class the safe unpickler refuses to import."""

    qualified_name = "?"

    def __new__(cls, *args: Any, **kwargs: Any) -> OpaqueObject:
        obj = super().__new__(cls)
        obj.args = args
        obj.state = None
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"<opaque {self.qualified_name}>"


def _numpy_globals() -> dict[tuple[str, str], Any]:
    try:  # numpy >= 2
        from numpy._core import multiarray, numeric
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray, numeric  # type: ignore[no-redef]
    table: dict[tuple[str, str], Any] = {}
    for module in ("numpy.core", "numpy._core"):
        table[(f"{module}.multiarray", "_reconstruct")] = multiarray._reconstruct
        table[(f"{module}.multiarray", "scalar")] = multiarray.scalar
        if hasattr(numeric, "_frombuffer"):
            table[(f"{module}.numeric", "_frombuffer")] = numeric._frombuffer
    table[("numpy", "ndarray")] = np.ndarray
    table[("numpy", "dtype")] = np.dtype
    for name in (
        "Float64DType",
        "Float32DType",
        "Int64DType",
        "Int32DType",
        "BoolDType",
        "UInt8DType",
    ):
        dtype_class = getattr(np.dtypes, name, None)
        if dtype_class is not None:
            table[("numpy.dtypes", name)] = dtype_class
    return table


_SAFE_BUILTINS = {
    "bool", "bytearray", "bytes", "complex", "dict", "float", "frozenset", "int", "list", "range",
    "set", "slice", "str", "tuple",
}  # fmt: skip


class SafeUnpickler(pickle.Unpickler):
    """Builds numpy arrays and builtins only; every other global becomes an OpaqueObject type."""

    _numpy = _numpy_globals()

    def find_class(self, module: str, name: str) -> Any:
        if module == "builtins" and name in _SAFE_BUILTINS:
            return getattr(builtins, name)
        if module == "collections" and name == "OrderedDict":
            from collections import OrderedDict

            return OrderedDict
        if module == "_codecs" and name == "encode":
            # numpy arrays pickled with protocol 2 carry their bytes as latin-1 text.
            import codecs

            return codecs.encode
        allowed = self._numpy.get((module, name))
        if allowed is not None:
            return allowed
        return type(name, (OpaqueObject,), {"qualified_name": f"{module}.{name}"})

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError("persistent ids (torch.save files) are not supported")


#: Largest ConceptGraphs map read, compressed and decompressed (a gzip bomb stops here).
MAX_MAP_BYTES = 4 * 1024**3
_CHUNK = 1 << 20


def _gunzip_capped(path: Path, limit: int) -> bytes:
    """Decompress a gzip file in chunks, stopping with a FormatError past `limit` bytes."""
    out = io.BytesIO()
    try:
        with gzip.open(path, "rb") as stream:
            while chunk := stream.read(_CHUNK):
                if out.tell() == 0 and chunk[:1] != b"\x80":
                    raise FormatError(
                        f"{path}: not a ConceptGraphs map (the gzip data is not a pickle)"
                    )
                out.write(chunk)
                if out.tell() > limit:
                    raise FormatError(
                        f"{path}: decompresses to more than {limit} bytes (the limit for a map)"
                    )
    except (OSError, EOFError, zlib.error) as exc:
        raise FormatError(f"{path}: corrupt gzip data ({exc})") from None
    return out.getvalue()


def load_pickle_safely(path: str | os.PathLike, limit: int = MAX_MAP_BYTES) -> Any:
    """Unpickle a (gzipped) pickle with `SafeUnpickler`; errors name the file."""
    path = Path(path)
    check_regular_file(path, "map file")
    with open(path, "rb") as handle:
        magic = handle.read(2)
    if magic == b"\x1f\x8b":
        raw = _gunzip_capped(path, limit)
    else:
        raw = read_bytes_capped(path, limit, "map file")
    if not raw[:1] == b"\x80":
        raise FormatError(f"{path}: not a ConceptGraphs map (expected a gzipped pickle)")
    try:
        return SafeUnpickler(io.BytesIO(raw)).load()
    except RecursionError:
        raise FormatError(f"{path}: cannot unpickle (nested too deeply)") from None
    except Exception as exc:  # any failure inside pickle is a malformed file to the user
        reason = " ".join(str(exc).split())[:200]
        raise FormatError(f"{path}: cannot unpickle ({type(exc).__name__}: {reason})") from None


def _as_array(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, OpaqueObject):
        raise TypeError(value.qualified_name)
    array = np.asarray(value)
    if array.dtype == object:
        raise TypeError("object array")
    return array


def _label_of(obj: dict[str, Any], class_names: Any) -> str | None:
    caption = obj.get("caption_dict")
    if isinstance(caption, dict):
        for holder in (caption, caption.get("response")):
            if isinstance(holder, dict) and isinstance(holder.get("object_tag"), str):
                tag = holder["object_tag"].strip()
                if tag and tag.lower() not in ("invalid", "fail"):
                    return tag
    names = obj.get("class_name")
    if isinstance(names, str):
        return names
    if isinstance(names, (list, tuple)):
        names = [n for n in names if isinstance(n, str) and n]
        if names:
            return Counter(names).most_common(1)[0][0]
    ids = obj.get("class_id")
    if (
        isinstance(ids, (list, tuple, np.ndarray))
        and len(ids)
        and isinstance(class_names, (list, tuple))
    ):
        try:
            most = int(Counter(int(i) for i in ids).most_common(1)[0][0])
        except (TypeError, ValueError):
            return None
        if 0 <= most < len(class_names) and isinstance(class_names[most], str):
            return class_names[most]
    return None


def _object_box(obj: dict[str, Any], where: str) -> tuple[np.ndarray, np.ndarray]:
    for key in ("pcd_np", "bbox_np"):
        try:
            points = _as_array(obj.get(key))
        except TypeError as exc:
            raise FormatError(f"{where}: '{key}' is a {exc}, not a numpy array") from None
        if points is None or points.size == 0:
            continue
        if points.ndim != 2 or points.shape[1] != 3:
            raise FormatError(f"{where}: '{key}' must be (M, 3), got shape {points.shape}")
        try:
            # The points' own hull is tighter than the hull of the oriented box's corners.
            return aabb_of_points(points)
        except ValueError:
            continue
    raise FormatError(f"{where}: has neither points ('pcd_np') nor box corners ('bbox_np')")


def read_conceptgraphs_map(
    source: str | os.PathLike, include_background: bool = False
) -> ImportedMap:
    """The objects of a ConceptGraphs map with boxes from their points and their CLIP features."""
    path = Path(source)
    data = load_pickle_safely(path)
    class_names: Any = None
    if isinstance(data, dict):
        if "objects" not in data:
            raise FormatError(f"{path}: not a ConceptGraphs map (a dict without 'objects')")
        objects = data["objects"]
        class_names = data.get("class_names")
        background = data.get("bg_objects") if include_background else None
        if isinstance(background, list):
            objects = list(objects) + background
    elif isinstance(data, list):
        objects = data
    else:
        raise FormatError(
            f"{path}: not a ConceptGraphs map (expected a dict with 'objects' or a list of objects, "
            f"got {type(data).__name__})"
        )
    if not isinstance(objects, list):
        raise FormatError(f"{path}: 'objects' must be a list, got {type(objects).__name__}")
    centers, extents, features, labels, names = [], [], [], [], []
    for k, obj in enumerate(objects):
        where = f"{path}: objects[{k}]"
        if not isinstance(obj, dict):
            raise FormatError(f"{where} is a {type(obj).__name__}, expected a dict of arrays")
        center, extent = _object_box(obj, where)
        try:
            feature = _as_array(obj.get("clip_ft"))
        except TypeError as exc:
            raise FormatError(
                f"{where}: 'clip_ft' is a {exc}, not a numpy array (save the map with "
                "MapObjectList.to_serializable())"
            ) from None
        centers.append(center)
        extents.append(extent)
        features.append(feature)
        labels.append(_label_of(obj, class_names))
        names.append(f"objects[{k}]")
    return ImportedMap(
        source=str(path),
        name=default_scene_name(path),
        ids=np.arange(len(objects), dtype=np.int64),
        centers=np.asarray(centers, dtype=np.float64).reshape(-1, 3),
        extents=np.asarray(extents, dtype=np.float64).reshape(-1, 3),
        features=tuple(features),
        labels=tuple(labels),
        object_names=tuple(names),
        encoder=None,
        encoder_hint=CONCEPTGRAPHS_ENCODER_HINT,
    )
