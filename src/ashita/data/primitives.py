"""The primitives layer (boxes with open-vocabulary features) and the `ashita.scene/1` directory."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ashita.data.io import (
    atomic_save_npy,
    atomic_write_json,
    describe_unusable,
    read_json,
    require,
)
from ashita.data.schema import check_document
from ashita.errors import FormatError

SCENE_FORMAT = "ashita.scene/1"
SCENE_FILE = "scene.json"
FEATURES_FILE = "features.npy"


@dataclass(frozen=True, eq=False)
class PrimitiveSet:
    """N axis-aligned boxes (metres, z up) with one feature vector each.

    ids: (N,) int64, unique.  centers, extents: (N, 3) float64.  features: (N, D) float32.
    labels: optional debugging/evaluation labels, never used by the method.
    encoder: the spec of the model that made the features (e.g. "wordllama:l2_supercat_256").
    """

    ids: np.ndarray
    centers: np.ndarray
    extents: np.ndarray
    features: np.ndarray
    encoder: str
    name: str = "scene"
    labels: tuple[str | None, ...] | None = None

    def __post_init__(self) -> None:
        validate_primitives(self, "<primitives>")

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @property
    def dim(self) -> int:
        return int(self.features.shape[1])

    @property
    def mins(self) -> np.ndarray:
        return self.centers - self.extents / 2

    @property
    def maxs(self) -> np.ndarray:
        return self.centers + self.extents / 2

    def unit_features(self) -> np.ndarray:
        """Features scaled to unit length, float64, (N, D)."""
        feats = self.features.astype(np.float64)
        return feats / np.linalg.norm(feats, axis=1, keepdims=True)

    def index_of(self) -> dict[int, int]:
        return {int(pid): k for k, pid in enumerate(self.ids)}

    def subset(self, rows: np.ndarray) -> PrimitiveSet:
        rows = np.asarray(rows, dtype=np.int64)
        return PrimitiveSet(
            ids=self.ids[rows],
            centers=self.centers[rows],
            extents=self.extents[rows],
            features=self.features[rows],
            encoder=self.encoder,
            name=self.name,
            labels=None if self.labels is None else tuple(self.labels[r] for r in rows),
        )


def validate_primitives(prims: PrimitiveSet, path: str | os.PathLike) -> None:
    n = prims.ids.shape[0] if prims.ids.ndim == 1 else -1
    require(prims.ids.ndim == 1, path, "ids must be one-dimensional")
    require(
        prims.centers.shape == (n, 3), path, f"centers must be ({n}, 3), got {prims.centers.shape}"
    )
    require(
        prims.extents.shape == (n, 3), path, f"extents must be ({n}, 3), got {prims.extents.shape}"
    )
    require(
        prims.features.ndim == 2, path, f"features must be 2-D, got shape {prims.features.shape}"
    )
    require(
        prims.features.shape[0] == n,
        path,
        f"features has {prims.features.shape[0]} rows but there are {n} primitives",
    )
    require(
        prims.features.dtype == np.float32,
        path,
        f"features must be float32, got {prims.features.dtype}",
    )
    require(
        len(np.unique(prims.ids)) == n, path, f"duplicate primitive ids: {_duplicates(prims.ids)}"
    )
    require(bool(np.all(np.isfinite(prims.centers))), path, "a primitive center is not finite")
    require(
        bool(np.all(np.isfinite(prims.extents))) and bool(np.all(prims.extents >= 0)),
        path,
        "extents must be finite and non-negative",
    )
    bad = ~np.all(np.isfinite(prims.features), axis=1)
    require(
        not bad.any(), path, f"NaN or infinite feature in rows {np.flatnonzero(bad)[:5].tolist()}"
    )
    zero = np.linalg.norm(prims.features.astype(np.float64), axis=1) == 0
    require(not zero.any(), path, f"all-zero feature in rows {np.flatnonzero(zero)[:5].tolist()}")
    require(
        isinstance(prims.encoder, str) and prims.encoder != "",
        path,
        "encoder must be a non-empty string",
    )
    if prims.labels is not None:
        require(len(prims.labels) == n, path, "labels must have one entry per primitive")


def _duplicates(ids: np.ndarray) -> list[int]:
    values, counts = np.unique(ids, return_counts=True)
    return values[counts > 1][:5].tolist()


#: Largest features file read (10 million primitives x 256 float32 dimensions).
MAX_FEATURES_BYTES = 16 * 1024**3
#: Environment variable that lets a scene's `features` name a file outside the scene folder.
ALLOW_OUTSIDE_ENV = "ASHITA_ALLOW_OUTSIDE_SCENE"


def scene_file_path(scene_dir: Path, name: Any, path: Path, allow_outside: bool = False) -> Path:
    """The file a scene names, confined to the scene folder: no absolute paths, no `..`, no
    symlink that resolves outside it (unless `allow_outside`)."""
    require(isinstance(name, str) and name.strip() != "", path, "'features' must be a file name")
    relative = Path(name)
    if not allow_outside:
        require(
            not relative.is_absolute() and not name.startswith(("/", "\\")),
            path,
            f"'features' is an absolute path ({name!r}); it must be relative to the scene folder",
        )
        require(
            ".." not in relative.parts and "\x00" not in name,
            path,
            f"'features' ({name!r}) may not leave the scene folder",
        )
    target = scene_dir / relative
    problem = describe_unusable(target, "features file")
    if problem is not None:
        raise FormatError(problem)
    if not allow_outside:
        root = scene_dir.resolve()
        resolved = target.resolve()
        require(
            resolved == root or root in resolved.parents,
            path,
            f"'features' ({name!r}) resolves to {resolved}, outside the scene folder (a symlink "
            f"leaving it); set {ALLOW_OUTSIDE_ENV}=1 to allow",
        )
    return target


def read_features(features_path: Path, n: int) -> np.ndarray:
    """The (n, D) float32 array of a .npy file, checked before it is read into memory."""
    size = features_path.stat().st_size
    require(size > 0, features_path, "features file is empty (0 bytes)")
    require(
        size <= MAX_FEATURES_BYTES,
        features_path,
        f"{size} bytes, more than the {MAX_FEATURES_BYTES} a features file may have",
    )
    shape, dtype = _npy_header(features_path, size)
    require(len(shape) == 2, features_path, f"features must be 2-D (N x D), got shape {shape}")
    require(dtype == np.float32, features_path, f"dtype is {dtype}, expected float32")
    try:
        # a memory map: nothing is read into memory before shape and size agree
        mapped = np.load(features_path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError, TypeError, OverflowError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise FormatError(f"{features_path}: not a readable .npy array ({reason})") from None
    require(
        isinstance(mapped, np.ndarray) and mapped.ndim == 2,
        features_path,
        f"features must be 2-D (N x D), got shape {getattr(mapped, 'shape', '?')}",
    )
    require(
        mapped.shape[0] == n,
        features_path,
        f"has {mapped.shape[0]} rows but scene.json lists {n} primitives",
    )
    require(mapped.dtype == np.float32, features_path, f"dtype is {mapped.dtype}, expected float32")
    require(
        1 <= mapped.shape[1] <= 100_000,
        features_path,
        f"feature dimension {mapped.shape[1]} is outside 1..100000",
    )
    return np.array(mapped, dtype=np.float32)


def _npy_header(path: Path, size: int) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a .npy header, checked against the file size (a header may claim
    any shape: 10^12 rows must not reach a memory map or an allocation)."""
    from numpy.lib import format as npy

    try:
        with open(path, "rb") as handle:
            version = npy.read_magic(handle)
            if version == (1, 0):
                shape, fortran, dtype = npy.read_array_header_1_0(handle)
            else:
                shape, fortran, dtype = npy.read_array_header_2_0(handle)
            offset = handle.tell()
    except (ValueError, OSError, EOFError, TypeError, SyntaxError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise FormatError(f"{path}: not a readable .npy array ({reason})") from None
    require(all(isinstance(d, int) and 0 <= d < 2**40 for d in shape), path, f"bad shape {shape}")
    expected = int(np.prod(shape, dtype=object)) * dtype.itemsize + offset
    require(
        expected == size,
        path,
        f"the header says shape {shape} ({expected} bytes) but the file has {size} bytes",
    )
    return tuple(shape), dtype


def load_scene(scene_dir: str | os.PathLike, allow_outside: bool | None = None) -> PrimitiveSet:
    """Load and validate an `ashita.scene/1` directory.

    The features file must lie inside the scene folder unless `allow_outside` (default: the
    environment variable ASHITA_ALLOW_OUTSIDE_SCENE=1).
    """
    if allow_outside is None:
        allow_outside = os.environ.get(ALLOW_OUTSIDE_ENV, "") == "1"
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        problem = describe_unusable(scene_dir, "scene directory")
        raise FormatError(problem or f"{scene_dir}: is a file, expected a scene directory")
    path = scene_dir / SCENE_FILE
    obj = read_json(path)
    require(isinstance(obj, dict), path, "scene must be a JSON object")
    require("format" in obj, path, f"missing 'format' (expected '{SCENE_FORMAT}')")
    require(
        obj["format"] == SCENE_FORMAT,
        path,
        f"format is '{obj['format']}', expected '{SCENE_FORMAT}'",
    )
    check_document(obj, "scene", path)
    ids, centers, extents, labels = [], [], [], []
    for k, p in enumerate(obj["primitives"]):
        ids.append(p["id"])
        centers.append(_vec3(p["center"], path, f"primitives[{k}].center"))
        extents.append(_vec3(p["extent"], path, f"primitives[{k}].extent"))
        labels.append(p.get("label"))
    n = len(ids)
    require(len(set(ids)) == n, path, f"duplicate primitive ids: {_duplicates(np.asarray(ids))}")
    features_path = scene_file_path(scene_dir, obj["features"], path, allow_outside)
    features = read_features(features_path, n)
    prims = object.__new__(PrimitiveSet)
    fields: dict[str, Any] = {
        "ids": np.asarray(ids, dtype=np.int64),
        "centers": np.asarray(centers, dtype=np.float64).reshape(n, 3),
        "extents": np.asarray(extents, dtype=np.float64).reshape(n, 3),
        "features": features,
        "encoder": str(obj["encoder"]),
        "name": str(obj["name"]),
        "labels": tuple(labels) if any(lab is not None for lab in labels) else None,
    }
    for key, value in fields.items():
        object.__setattr__(prims, key, value)
    # what remains to check (finite, non-zero features) is about the features file's contents
    validate_primitives(prims, features_path)
    return prims


def _vec3(value: Any, path: Path, what: str) -> list[float]:
    from ashita.data.io import as_vector3

    return as_vector3(value, path, what).tolist()


def save_scene(prims: PrimitiveSet, scene_dir: str | os.PathLike) -> None:
    """Write an `ashita.scene/1` directory; each file goes through a temporary file and a rename."""
    scene_dir = Path(scene_dir)
    scene_dir.mkdir(parents=True, exist_ok=True)
    primitives = []
    for k in range(len(prims)):
        entry: dict[str, Any] = {
            "id": int(prims.ids[k]),
            "center": [float(v) for v in prims.centers[k]],
            "extent": [float(v) for v in prims.extents[k]],
        }
        if prims.labels is not None and prims.labels[k] is not None:
            entry["label"] = str(prims.labels[k])
        primitives.append(entry)
    atomic_save_npy(
        scene_dir / FEATURES_FILE, np.ascontiguousarray(prims.features, dtype=np.float32)
    )
    atomic_write_json(
        scene_dir / SCENE_FILE,
        {
            "format": SCENE_FORMAT,
            "name": prims.name,
            "encoder": prims.encoder,
            "primitives": primitives,
            "features": FEATURES_FILE,
        },
    )
