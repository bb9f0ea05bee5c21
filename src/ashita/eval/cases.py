"""Benchmark cases: a scene's primitives, its ground-truth objects and reference tasks, and their files.

A case directory holds an `ashita.scene/1` scene (`scene.json` + `features.npy`, see
`ashita.data.save_scene`) and, beside it, `tasks.json`:

    {"format": "ashita.bench_tasks/1",
     "name": str, "house": str, "setting": "gt" | "realistic" | "rgbd", "source": "procedural" | "sg3d",
     "twin_heavy": bool, "encoder": str (same as scene.json),
     "rooms": [{"id", "kind", "name", "min": [3], "max": [3]}]      (may be empty),
     "objects": [{"id": int, "label": str, "room": str | null, "center": [3], "extent": [3],
                  "support": int | null, "relation": str}],
     "primitive_to_object": [[primitive_id, object_id], ...]      (object_id -1: spurious primitive),
     "missing_object_ids": [int, ...]                              (objects with no primitive: missed),
     "tasks": [{"id": str, "text": str, "activity": str, "room": str | null,
                "steps": [{"id": str, "text": str, "target_object_id": int, "target_label": str,
                           "has_twin": bool}]}]}

Object ids are the ground truth that metrics score against; the primitive-to-object map stays out of
the features and of `scene.json` so that no method can read it. Task ids are "t00", "t01", ...; step
ids "t00.s0", ...: `grounding_query` uses the step ids as the subtask ids of the given hierarchy.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
from ashita.data.hierarchy import Subtask, Task, TaskHierarchy
from ashita.data.io import as_vector3, atomic_write_json, read_json, require
from ashita.data.primitives import PrimitiveSet, load_scene, save_scene
from ashita.data.schema import check_document
from ashita.errors import FormatError
from ashita.eval.world import (
    NO_OBJECT,
    House,
    HouseConfig,
    PerceptionConfig,
    ReferenceStep,
    Room,
    SceneObject,
    Setting,
    TaskCase,
    generate_house,
    make_tasks,
    perceive,
)

TASKS_FORMAT = "ashita.bench_tasks/1"
TASKS_FILE = "tasks.json"
SUITE_FORMAT = "ashita.bench_suite/1"
SUITE_FILE = "suite.json"


@dataclass(frozen=True, eq=False)
class BenchmarkCase:
    """One scene in one perception setting with its objects and reference tasks."""

    name: str
    setting: Setting
    primitives: PrimitiveSet
    primitive_to_object: np.ndarray
    """(N,) int64, aligned with the primitives' rows: source object id, -1 for spurious primitives."""
    objects: tuple[SceneObject, ...]
    tasks: tuple[TaskCase, ...]
    rooms: tuple[Room, ...] = ()
    house: str = ""
    twin_heavy: bool = False
    source: str = "procedural"

    def __post_init__(self) -> None:
        where = f"<case {self.name}>"
        require(
            self.primitive_to_object.shape == (len(self.primitives),),
            where,
            f"primitive_to_object has shape {self.primitive_to_object.shape}, expected ({len(self.primitives)},)",
        )
        ids = {o.id for o in self.objects}
        require(len(ids) == len(self.objects), where, "duplicate object ids")
        stray = set(self.primitive_to_object.tolist()) - ids - {NO_OBJECT}
        require(not stray, where, f"primitive_to_object names unknown objects {sorted(stray)[:5]}")
        step_ids = [s.id for t in self.tasks for s in t.steps]
        require(len(set(step_ids)) == len(step_ids), where, "duplicate step ids")
        for task in self.tasks:
            for step in task.steps:
                require(
                    step.target_object_id in ids,
                    where,
                    f"step {step.id} targets unknown object {step.target_object_id}",
                )

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    @property
    def missing_object_ids(self) -> tuple[int, ...]:
        """Objects that no primitive came from (missed by perception)."""
        seen = set(self.primitive_to_object.tolist())
        return tuple(o.id for o in self.objects if o.id not in seen)

    def steps(self) -> list[tuple[TaskCase, ReferenceStep]]:
        return [(t, s) for t in self.tasks for s in t.steps]

    def twin_share(self) -> float:
        """Share of reference steps whose target has a twin in another room."""
        steps = self.steps()
        return sum(s.has_twin for _, s in steps) / len(steps) if steps else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "format": TASKS_FORMAT,
            "name": self.name,
            "house": self.house,
            "setting": self.setting.value,
            "source": self.source,
            "twin_heavy": self.twin_heavy,
            "encoder": self.primitives.encoder,
            "rooms": [r.to_json() for r in self.rooms],
            "objects": [o.to_json() for o in self.objects],
            "primitive_to_object": [
                [int(p), int(o)]
                for p, o in zip(self.primitives.ids, self.primitive_to_object, strict=True)
            ],
            "missing_object_ids": list(self.missing_object_ids),
            "tasks": [t.to_json() for t in self.tasks],
        }


@dataclass(frozen=True)
class SuiteConfig:
    """Size and make-up of the procedural benchmark suite."""

    quick_houses: int = 3
    """Houses in the quick suite (`ashita bench --quick`)."""
    full_houses: int = 26
    """Houses in the full suite: 26 x 8 tasks = 208 tasks per setting, the size of the paper's
    SG3D evaluation (205 tasks), at which the benchmark's rates and calibration errors per setting
    are resolved to a few points (12 houses until this round; `ashita bench --houses 12`)."""
    twin_heavy_every: int = 3
    """Every n-th house (indices n-1, 2n-1, ...) is twin-heavy; 0 for none."""
    tasks_per_house: int = 8
    """Tasks drawn per house (fewer when the house does not allow that many)."""
    settings: tuple[Setting, ...] = (Setting.GT, Setting.REALISTIC)
    """Perception settings; every house appears once per setting, with the same tasks."""
    house: HouseConfig = field(default_factory=HouseConfig)
    """How houses are drawn (`twin_heavy` is set per house by `twin_heavy_every`)."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """Noise model of the realistic setting."""


def _house_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def build_suite(
    quick: bool = False,
    encoder_spec: str = DEFAULT_ENCODER,
    seed: int = 0,
    config: SuiteConfig = SuiteConfig(),
) -> list[BenchmarkCase]:
    """The procedural suite: houses x settings, in house order then setting order.

    Quick: 3 houses (the third twin-heavy) x 2 settings = 6 cases; full: 26 houses (8 twin-heavy)
    x 2 settings = 52 cases. Same arguments, same cases (byte-identical once written).
    """
    encoder = make_encoder(encoder_spec)
    cases: list[BenchmarkCase] = []
    for name, house_seed, house_config in suite_houses(quick, seed, config):
        cases.extend(
            build_house_cases(
                house_seed,
                house_config,
                encoder,
                name=name,
                n_tasks=config.tasks_per_house,
                settings=config.settings,
                perception=config.perception,
            )
        )
    return cases


def suite_houses(
    quick: bool = False, seed: int = 0, config: SuiteConfig = SuiteConfig()
) -> list[tuple[str, int, HouseConfig]]:
    """(name, seed, config) of every house of the suite, in suite order."""
    n_houses = config.quick_houses if quick else config.full_houses
    houses = []
    for index in range(n_houses):
        every = config.twin_heavy_every
        twin_heavy = every > 0 and index % every == every - 1
        houses.append(
            (
                f"house{index:02d}",
                _house_seed(seed, index),
                replace(config.house, twin_heavy=twin_heavy),
            )
        )
    return houses


def build_house_cases(
    house_seed: int,
    house_config: HouseConfig,
    encoder: Any,
    name: str,
    n_tasks: int = 8,
    settings: Sequence[Setting] = (Setting.GT, Setting.REALISTIC),
    perception: PerceptionConfig | None = None,
) -> list[BenchmarkCase]:
    """One house, its tasks, and one case per perception setting (named `NAME-SETTING`)."""
    perception = PerceptionConfig() if perception is None else perception
    house = generate_house(house_seed, house_config, name=name)
    tasks = make_tasks(house, np.random.default_rng([house_seed, 1]), n_tasks)
    return perceived_cases(
        house, tasks, settings, encoder, house_seed, perception, house_config.twin_heavy
    )


def perceived_cases(
    house: House,
    tasks: tuple[TaskCase, ...],
    settings: Sequence[Setting],
    encoder: Any,
    house_seed: int,
    perception: PerceptionConfig,
    twin_heavy: bool,
) -> list[BenchmarkCase]:
    """One case per perception setting of one house and its tasks (named `HOUSE-SETTING`)."""
    cases = []
    for setting in settings:
        setting = Setting(setting)
        if setting is Setting.RGBD:
            raise FormatError("the rgbd setting is built by ashita.eval.rgbd.build_rgbd_cases")
        salt = list(Setting).index(setting)
        prims, prim_to_obj = perceive(
            house, setting, encoder, np.random.default_rng([house_seed, 2, salt]), perception
        )
        cases.append(
            BenchmarkCase(
                name=f"{house.name}-{setting.value}",
                setting=setting,
                primitives=prims,
                primitive_to_object=prim_to_obj,
                objects=house.objects,
                tasks=tasks,
                rooms=house.rooms,
                house=house.name,
                twin_heavy=twin_heavy,
            )
        )
    return cases


# --------------------------------------------------------------------------------------------------
# Files


def write_case(case: BenchmarkCase, directory: str | os.PathLike) -> Path:
    """Write `directory/scene.json`, `features.npy` and `tasks.json` (each atomically)."""
    directory = Path(directory)
    save_scene(case.primitives, directory)
    atomic_write_json(directory / TASKS_FILE, case.to_json())
    return directory


def load_case(directory: str | os.PathLike) -> BenchmarkCase:
    """Read a case directory written by `write_case` (or by the SG3D converter), validated."""
    directory = Path(directory)
    prims = load_scene(directory)
    path = directory / TASKS_FILE
    obj = read_json(path)
    require(isinstance(obj, dict), path, "must be a JSON object")
    require(
        obj.get("format") == TASKS_FORMAT,
        path,
        f"format is '{obj.get('format')}', expected '{TASKS_FORMAT}'",
    )
    for key in ("name", "setting", "objects", "tasks", "primitive_to_object"):
        require(key in obj, path, f"missing '{key}'")
    check_document(obj, "bench_tasks", path)
    require(
        obj.get("encoder", prims.encoder) == prims.encoder,
        path,
        f"encoder '{obj.get('encoder')}' differs from scene.json's '{prims.encoder}'",
    )
    try:
        setting = Setting(obj["setting"])
    except ValueError:
        raise FormatError(
            f"{path}: unknown setting '{obj['setting']}' (expected gt, realistic or rgbd)"
        ) from None
    objects = tuple(
        _object_from_json(o, path, k) for k, o in enumerate(_list(obj, "objects", path))
    )
    rooms = tuple(_room_from_json(r, path, k) for k, r in enumerate(obj.get("rooms", [])))
    pairs = _list(obj, "primitive_to_object", path)
    mapping: dict[int, int] = {}
    for k, pair in enumerate(pairs):
        ok = isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, int) for v in pair)
        require(ok, path, f"primitive_to_object[{k}] must be [primitive_id, object_id]")
        mapping[pair[0]] = pair[1]
    unmapped = [int(p) for p in prims.ids if int(p) not in mapping]
    require(not unmapped, path, f"primitive_to_object lacks primitives {unmapped[:5]}")
    prim_to_obj = np.array([mapping[int(p)] for p in prims.ids], dtype=np.int64)
    tasks = tuple(_task_from_json(t, path, k) for k, t in enumerate(_list(obj, "tasks", path)))
    try:
        return BenchmarkCase(
            name=str(obj["name"]),
            setting=setting,
            primitives=prims,
            primitive_to_object=prim_to_obj,
            objects=objects,
            tasks=tasks,
            rooms=rooms,
            house=str(obj.get("house", "")),
            twin_heavy=bool(obj.get("twin_heavy", False)),
            source=str(obj.get("source", "procedural")),
        )
    except FormatError as exc:
        raise FormatError(f"{path}: {str(exc).split(': ', 1)[-1]}") from None


def write_suite(cases: Sequence[BenchmarkCase], root: str | os.PathLike) -> Path:
    """Write every case to `root/<case name>/` and an index `root/suite.json`."""
    root = Path(root)
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        raise FormatError(f"{root}: duplicate case names in suite")
    for case in cases:
        write_case(case, root / case.name)
    atomic_write_json(root / SUITE_FILE, {"format": SUITE_FORMAT, "cases": names})
    return root


def load_suite(root: str | os.PathLike) -> list[BenchmarkCase]:
    """Read a suite written by `write_suite`."""
    root = Path(root)
    path = root / SUITE_FILE
    obj = read_json(path)
    require(
        isinstance(obj, dict) and obj.get("format") == SUITE_FORMAT,
        path,
        f"format must be '{SUITE_FORMAT}'",
    )
    require(isinstance(obj.get("cases"), list), path, "'cases' must be a list of case names")
    return [load_case(root / str(name)) for name in obj["cases"]]


def _list(obj: dict, key: str, path: Path) -> list:
    require(isinstance(obj[key], list), path, f"'{key}' must be a list")
    return obj[key]


def _object_from_json(o: Any, path: Path, k: int) -> SceneObject:
    where = f"objects[{k}]"
    require(isinstance(o, dict), path, f"{where} must be an object")
    for key in ("id", "label", "center", "extent"):
        require(key in o, path, f"{where} lacks '{key}'")
    require(
        isinstance(o["id"], int) and not isinstance(o["id"], bool),
        path,
        f"{where}.id must be an integer",
    )
    extent = as_vector3(o["extent"], path, f"{where}.extent")
    require(bool(np.all(extent >= 0)), path, f"{where}.extent must be non-negative")
    support = o.get("support")
    require(
        support is None or isinstance(support, int),
        path,
        f"{where}.support must be an integer or null",
    )
    return SceneObject(
        id=int(o["id"]),
        label=str(o["label"]),
        center=tuple(float(v) for v in as_vector3(o["center"], path, f"{where}.center")),
        extent=tuple(float(v) for v in extent),
        room=None if o.get("room") is None else str(o["room"]),
        support=support,
        relation=str(o.get("relation", "floor")),
    )


def _room_from_json(r: Any, path: Path, k: int) -> Room:
    where = f"rooms[{k}]"
    require(isinstance(r, dict), path, f"{where} must be an object")
    for key in ("id", "kind", "min", "max"):
        require(key in r, path, f"{where} lacks '{key}'")
    lo, hi = as_vector3(r["min"], path, f"{where}.min"), as_vector3(r["max"], path, f"{where}.max")
    return Room(
        id=str(r["id"]),
        kind=str(r["kind"]),
        name=str(r.get("name", r["kind"])),
        min_xy=(float(lo[0]), float(lo[1])),
        max_xy=(float(hi[0]), float(hi[1])),
        height=float(hi[2]),
    )


def _task_from_json(t: Any, path: Path, k: int) -> TaskCase:
    where = f"tasks[{k}]"
    require(isinstance(t, dict), path, f"{where} must be an object")
    for key in ("id", "text", "steps"):
        require(key in t, path, f"{where} lacks '{key}'")
    require(
        isinstance(t["steps"], list) and t["steps"], path, f"{where}.steps must be a non-empty list"
    )
    steps = []
    for j, s in enumerate(t["steps"]):
        w = f"{where}.steps[{j}]"
        require(isinstance(s, dict), path, f"{w} must be an object")
        for key in ("text", "target_object_id", "target_label", "has_twin"):
            require(key in s, path, f"{w} lacks '{key}'")
        require(
            isinstance(s["target_object_id"], int), path, f"{w}.target_object_id must be an integer"
        )
        steps.append(
            ReferenceStep(
                id=str(s.get("id", f"{t['id']}.s{j}")),
                text=str(s["text"]),
                target_object_id=int(s["target_object_id"]),
                target_label=str(s["target_label"]),
                has_twin=bool(s["has_twin"]),
                reference=str(s.get("reference", "")),
            )
        )
    return TaskCase(
        id=str(t["id"]),
        text=str(t["text"]),
        steps=tuple(steps),
        activity=str(t.get("activity", "")),
        room=None if t.get("room") is None else str(t["room"]),
    )


# --------------------------------------------------------------------------------------------------
# Inputs for the two evaluation modes


@dataclass(frozen=True)
class GroundingQuery:
    """What grounding-mode evaluation gives a method: tasks and subtasks, no items."""

    hierarchy: TaskHierarchy
    """One task per reference task (same id and text), one item-less subtask per reference step
    (id = step id, description = step text). Items come from the LLM in grounding mode."""
    step_of_subtask: Mapping[str, ReferenceStep]
    """Subtask id -> the reference step it stands for."""


def grounding_query(case: BenchmarkCase) -> GroundingQuery:
    """The given hierarchy of grounding-mode evaluation and its subtask -> reference step map."""
    tasks = tuple(
        Task(
            id=task.id,
            description=task.text,
            subtasks=tuple(Subtask(id=step.id, description=step.text) for step in task.steps),
        )
        for task in case.tasks
    )
    return GroundingQuery(
        hierarchy=TaskHierarchy(tasks=tasks),
        step_of_subtask={step.id: step for task in case.tasks for step in task.steps},
    )


def task_texts(case: BenchmarkCase) -> list[tuple[str, str]]:
    """(task id, task text) pairs: the only input of task-analysis evaluation."""
    return [(task.id, task.text) for task in case.tasks]


# --------------------------------------------------------------------------------------------------
# The relational suite (docs/grounding-relations.md)


@dataclass(frozen=True)
class RelationalSuiteConfig:
    """Size of the relational suite (`eval.world_relational`); dev and reported houses differ."""

    dev_houses: int = 3
    """Houses of the dev suite (tune here only)."""
    report_houses: int = 6
    """Houses of the reported suite."""
    tasks_per_house: int = 6
    """Relational tasks drawn per house (5 to 13 steps each)."""
    settings: tuple[Setting, ...] = (Setting.GT, Setting.REALISTIC)
    """Perception settings; every house appears once per setting, with the same tasks."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """Noise model of the realistic setting."""


def build_relational_suite(
    dev: bool = False,
    encoder_spec: str = DEFAULT_ENCODER,
    seed: int = 0,
    config: RelationalSuiteConfig = RelationalSuiteConfig(),
) -> list[BenchmarkCase]:
    """The relational suite: twin-heavy houses x settings with relational tasks (names `rel-...`)."""
    from ashita.eval.world_relational import (
        RELATIONAL_DEV_SALT,
        RELATIONAL_REPORT_SALT,
        make_relational_tasks,
        relational_house_config,
    )

    encoder = make_encoder(encoder_spec)
    salt = RELATIONAL_DEV_SALT if dev else RELATIONAL_REPORT_SALT
    n_houses = config.dev_houses if dev else config.report_houses
    house_config = relational_house_config()
    cases: list[BenchmarkCase] = []
    for index in range(n_houses):
        house_seed = int(np.random.SeedSequence([seed, salt, index]).generate_state(1)[0])
        name = f"rel{'dev' if dev else ''}{index:02d}"
        house = generate_house(house_seed, house_config, name=name)
        tasks = make_relational_tasks(
            house, np.random.default_rng([house_seed, 1]), config.tasks_per_house
        )
        cases.extend(
            perceived_cases(
                house, tasks, config.settings, encoder, house_seed, config.perception, True
            )
        )
    return cases
