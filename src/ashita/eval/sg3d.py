"""SG3D loader: real SG3D task annotations joined with per-scene object boxes into benchmark cases.

SG3D (Zhang et al., "Task-oriented Sequential Grounding in 3D Scenes", github.com/sg-3d/sg3d) ships
its tasks as one JSON list (the repository's loader reads `release_data/train.json` / `test.json`;
the Hugging Face release names them `sg3d_tasks_training.json` / `sg3d_tasks_evaluation.json`):

    [{"scan_id": "HM3D_00006-HkseAnWCgqk", "task_description": str,
      "action_steps": [{"action": str, "target_id": int | str, "label": str}, ...]}, ...]

`scan_id` is the SceneVerse dataset name, an underscore, then the scan's own id (SG3D's loader strips
the prefix the same way); `target_id` is a SceneVerse instance id: a key of SceneVerse's
`scan_data/instance_id_to_label/<scan>.pth`. For HM3D those ids map to HM3DSem object ids through
SceneVerse's `assets/HM3D_tgtID2objID` files, one JSON per scan `{sceneverse_id: [hm3dsem_id, label]}`
(the layout of this repository's data/hm3d_inventories).

SG3D has no boxes of its own; they come from the scans. This loader reads them in a simple layout
that a user exports once from SceneVerse or HM3DSem (axis-aligned, metres, z up):

    {"<scan id>": [{"id": int, "label": str, "center": [x, y, z], "extent": [dx, dy, dz],
                    "room": str (optional)}, ...], ...}

keyed by the scan id with or without the dataset prefix. Ids are SceneVerse instance ids, or, when
`id_map_dir` is given, the ids that map's files translate SG3D's target ids into (HM3DSem ids).

Each scan becomes one case in the GT setting: one primitive per object with its box, feature = text
embedding of its label (the paper's "GT Pos + Txt Emb"). `has_twin` is whether another object of the
scan has the same label (rooms are unknown unless the objects give them).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Collection
from pathlib import Path
from typing import Any, cast

import numpy as np

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
from ashita.data.io import as_vector3, read_json, require
from ashita.errors import FormatError
from ashita.eval.cases import BenchmarkCase
from ashita.eval.world import (
    ReferenceStep,
    SceneObject,
    Setting,
    TaskCase,
    gt_primitives,
    has_twin_in_other_room,
)
from ashita.text.vocab import normalise_name as normalise_label

SCENEVERSE_DATASETS = ("ScanNet", "3RScan", "MultiScan", "ARKitScenes", "HM3D")


def scan_key(scan_id: str) -> str:
    """The scan's own id: 'HM3D_00006-HkseAnWCgqk' -> '00006-HkseAnWCgqk' (other ids unchanged)."""
    prefix, sep, rest = scan_id.partition("_")
    return rest if sep and prefix in SCENEVERSE_DATASETS and rest else scan_id


def read_sg3d_tasks(path: str | os.PathLike) -> list[dict[str, Any]]:
    """SG3D task annotations, validated (each entry keeps scan_id, task_description, action_steps)."""
    obj = read_json(path)
    require(isinstance(obj, list), path, "SG3D tasks must be a JSON list of tasks")
    for k, task in enumerate(obj):
        require(isinstance(task, dict), path, f"task {k} must be an object")
        for key in ("scan_id", "task_description", "action_steps"):
            require(key in task, path, f"task {k} lacks '{key}'")
        require(
            isinstance(task["action_steps"], list), path, f"task {k}: action_steps must be a list"
        )
        for j, step in enumerate(task["action_steps"]):
            require(isinstance(step, dict), path, f"task {k} step {j} must be an object")
            for key in ("action", "target_id"):
                require(key in step, path, f"task {k} step {j} lacks '{key}'")
            require(
                _as_int(step["target_id"]) is not None,
                path,
                f"task {k} step {j}: target_id is not an integer",
            )
    return obj


def read_scene_objects(path: str | os.PathLike) -> dict[str, list[SceneObject]]:
    """Per-scan object boxes in the layout of the module docstring, keyed by `scan_key`."""
    obj = read_json(path)
    require(isinstance(obj, dict), path, "scene objects must be a JSON object {scan_id: [objects]}")
    scenes: dict[str, list[SceneObject]] = {}
    for scan, objects in obj.items():
        require(isinstance(objects, list), path, f"scan '{scan}' must map to a list of objects")
        parsed = []
        for k, o in enumerate(objects):
            where = f"scan '{scan}' object {k}"
            require(isinstance(o, dict), path, f"{where} must be an object")
            for key in ("id", "label", "center", "extent"):
                require(key in o, path, f"{where} lacks '{key}'")
            oid = _as_int(o["id"])
            require(oid is not None, path, f"{where}: id is not an integer")
            extent = as_vector3(o["extent"], path, f"{where} extent")
            require(bool(np.all(extent >= 0)), path, f"{where}: extent must be non-negative")
            parsed.append(
                SceneObject(
                    id=cast(int, oid),
                    label=str(o["label"]),
                    center=tuple(
                        float(v) for v in as_vector3(o["center"], path, f"{where} center")
                    ),
                    extent=tuple(float(v) for v in extent),
                    room=None if o.get("room") is None else str(o["room"]),
                )
            )
        ids = [o.id for o in parsed]
        require(len(set(ids)) == len(ids), path, f"scan '{scan}' has duplicate object ids")
        key = scan_key(str(scan))
        require(key not in scenes, path, f"scan '{key}' is listed twice")
        scenes[key] = parsed
    return scenes


def read_id_map(path: str | os.PathLike) -> dict[int, int]:
    """A SceneVerse `HM3D_tgtID2objID` file `{sceneverse_id: [hm3dsem_id, label]}` -> {sv id: hm3d id}."""
    obj = read_json(path)
    require(
        isinstance(obj, dict),
        path,
        "id map must be a JSON object {sceneverse_id: [object_id, label]}",
    )
    mapping: dict[int, int] = {}
    for key, value in obj.items():
        src = _as_int(key)
        dst = _as_int(value[0]) if isinstance(value, list) and value else _as_int(value)
        require(
            src is not None and dst is not None, path, f"entry '{key}' is not [object_id, label]"
        )
        mapping[cast(int, src)] = cast(int, dst)
    return mapping


def load_sg3d(
    tasks_path: str | os.PathLike,
    objects_path: str | os.PathLike,
    encoder_spec: str = DEFAULT_ENCODER,
    scan_ids: Collection[str] | None = None,
    id_map_dir: str | os.PathLike | None = None,
    strict: bool = True,
) -> list[BenchmarkCase]:
    """Join SG3D tasks with scene objects into GT-setting cases, one per scan, in first-seen order.

    `scan_ids`: keep only these scans (with or without dataset prefix). `id_map_dir`: folder of
    `<scan>.json` SceneVerse-to-object id maps applied to target ids. With `strict`, a task whose scan
    has no objects or whose step names an unknown object is an error; otherwise such tasks are left
    out with a warning that counts them.
    """
    raw_tasks = read_sg3d_tasks(tasks_path)
    scenes = read_scene_objects(objects_path)
    wanted = None if scan_ids is None else {scan_key(s) for s in scan_ids}
    grouped: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for k, task in enumerate(raw_tasks):
        key = scan_key(str(task["scan_id"]))
        if wanted is None or key in wanted:
            grouped.setdefault(key, []).append((k, task))
    encoder = make_encoder(encoder_spec)
    cases: list[BenchmarkCase] = []
    dropped = 0
    for key, entries in grouped.items():
        if key not in scenes:
            if strict:
                raise FormatError(
                    f"{objects_path}: no objects for scan '{key}' (needed by task {entries[0][0]} of {tasks_path})"
                )
            dropped += len(entries)
            continue
        objects = scenes[key]
        by_id = {o.id: o for o in objects}
        id_map = _id_map_for(id_map_dir, key)
        tasks: list[TaskCase] = []
        for k, task in entries:
            steps: list[ReferenceStep] | None = []
            tid = f"t{len(tasks):03d}"
            for j, step in enumerate(task["action_steps"]):
                target = cast(int, _as_int(step["target_id"]))  # validated by read_sg3d_tasks
                if id_map is not None:
                    target = id_map.get(target, -1)
                obj = by_id.get(target)
                if obj is None:
                    if strict:
                        raise FormatError(
                            f"{tasks_path}: task {k} step {j} targets object {step['target_id']}, which scan '{key}' lacks in {objects_path}"
                        )
                    steps = None
                    break
                assert steps is not None
                steps.append(
                    ReferenceStep(
                        id=f"{tid}.s{j}",
                        text=str(step["action"]),
                        target_object_id=obj.id,
                        target_label=obj.label,
                        has_twin=_has_twin(objects, obj),
                    )
                )
            if not steps:
                if strict and steps is not None:
                    raise FormatError(f"{tasks_path}: task {k} has no action steps")
                dropped += 1
                continue
            tasks.append(TaskCase(id=tid, text=str(task["task_description"]), steps=tuple(steps)))
        if not tasks:
            continue
        prims = gt_primitives(objects, encoder, key)
        cases.append(
            BenchmarkCase(
                name=key,
                setting=Setting.GT,
                primitives=prims,
                primitive_to_object=prims.ids.copy(),
                objects=tuple(objects),
                tasks=tuple(tasks),
                house=key,
                source="sg3d",
            )
        )
    if dropped:
        warnings.warn(
            f"{tasks_path}: left out {dropped} SG3D tasks with unknown scans or objects",
            stacklevel=2,
        )
    return cases


def _has_twin(objects: list[SceneObject], target: SceneObject) -> bool:
    if target.room is not None:
        return has_twin_in_other_room(objects, target)
    label = normalise_label(target.label)
    return any(o.id != target.id and normalise_label(o.label) == label for o in objects)


def _id_map_for(id_map_dir: str | os.PathLike | None, key: str) -> dict[int, int] | None:
    if id_map_dir is None:
        return None
    path = Path(id_map_dir) / f"{key}.json"
    if not path.is_file():
        raise FormatError(f"{path}: id map for scan '{key}' not found")
    return read_id_map(path)


def _as_int(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, str) and value.strip().lstrip("-").isdigit():
        return int(value.strip())
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return None
