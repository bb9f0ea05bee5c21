"""The task hierarchy (tasks -> subtasks -> items) and the `ashita.hierarchy/1` file."""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ashita.data.io import as_vector3, atomic_write_json, read_json, require
from ashita.data.schema import check_document
from ashita.errors import FormatError

HIERARCHY_FORMAT = "ashita.hierarchy/1"
NULL_TASK_ID = "null"
NULL_SUBTASK_ID = "null.s0"
NULL_ITEM_NAMES = ("item", "thing")
ITEM_ROLES = ("target", "support")
"""`Item.role`: the object a subtask acts on, or a supporting item (a tool, a container)."""


@dataclass(frozen=True)
class Grounding:
    """Where an entity of the hierarchy is in the scene."""

    center: tuple[float, ...]
    extent: tuple[float, ...]
    radius: float
    confidence: float
    """P(the grounding lies on the right object), where calibrated (docs/absence-and-confidence.md)."""
    primitives: tuple[int, ...] = ()
    kind_confidence: float | None = None
    """Items only, where calibrated: P(the grounded object is of the item's kind), whichever
    instance it is (usually above `confidence`: among twins the kind is right more often than the
    instance). None: not estimated (written to JSON only when set)."""

    @property
    def center_array(self) -> np.ndarray:
        return np.asarray(self.center, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "center": [float(v) for v in self.center],
            "extent": [float(v) for v in self.extent],
            "radius": float(self.radius),
            "confidence": float(self.confidence),
            "primitives": [int(p) for p in self.primitives],
        }
        if self.kind_confidence is not None:
            out["kind_confidence"] = float(self.kind_confidence)
        return out

    @classmethod
    def from_json(cls, obj: Any, path: str | os.PathLike) -> Grounding | None:
        if obj is None:
            return None
        require(isinstance(obj, dict), path, "grounding must be an object or null")
        for key in ("center", "extent", "radius", "confidence"):
            require(key in obj, path, f"grounding lacks '{key}'")
        center = as_vector3(obj["center"], path, "grounding center")
        extent = as_vector3(obj["extent"], path, "grounding extent")
        try:
            radius, confidence = float(obj["radius"]), float(obj["confidence"])
            primitives = tuple(int(p) for p in obj.get("primitives", []))
        except (TypeError, ValueError):
            raise FormatError(
                f"{path}: grounding radius/confidence must be numbers and primitives integer ids"
            ) from None
        require(
            bool(np.isfinite(radius) and np.isfinite(confidence)),
            path,
            "grounding radius and confidence must be finite",
        )
        kind_confidence = obj.get("kind_confidence")
        if kind_confidence is not None:
            require(
                isinstance(kind_confidence, (int, float))
                and not isinstance(kind_confidence, bool)
                and bool(np.isfinite(kind_confidence))
                and 0.0 <= kind_confidence <= 1.0,
                path,
                "grounding kind_confidence must be a number in [0, 1] or null",
            )
            kind_confidence = float(kind_confidence)
        return cls(
            center=tuple(float(v) for v in center),
            extent=tuple(float(v) for v in extent),
            radius=radius,
            confidence=confidence,
            primitives=primitives,
            kind_confidence=kind_confidence,
        )


@dataclass(frozen=True)
class Absence:
    """Why an item stays ungrounded: the scene holds nothing of its kind (docs/formats.md)."""

    nearest: str
    """Word-bank name (or label) of the scene primitive most similar to the item's name."""
    similarity: float
    """Cosine similarity of the item's name and that primitive's feature."""
    substitute: str | None = None
    """Name of the in-scene item refinement offered in its place ("cup" for an absent "mug")."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"nearest": self.nearest, "similarity": float(self.similarity)}
        if self.substitute is not None:
            out["substitute"] = self.substitute
        return out

    @classmethod
    def from_json(cls, obj: Any, path: str | os.PathLike, where: str) -> Absence | None:
        if obj is None:
            return None
        require(isinstance(obj, dict), path, f"{where}.absent must be an object or null")
        nearest, similarity = obj.get("nearest"), obj.get("similarity")
        require(
            isinstance(nearest, str) and nearest != "",
            path,
            f"{where}.absent.nearest must be a non-empty string",
        )
        require(
            isinstance(similarity, (int, float))
            and not isinstance(similarity, bool)
            and bool(np.isfinite(similarity)),
            path,
            f"{where}.absent.similarity must be a finite number",
        )
        substitute = obj.get("substitute")
        require(
            substitute is None or (isinstance(substitute, str) and substitute != ""),
            path,
            f"{where}.absent.substitute must be a non-empty string when given",
        )
        unknown = sorted(set(obj) - {"nearest", "similarity", "substitute"})
        require(not unknown, path, f"{where}.absent has unknown keys {unknown}")
        return cls(nearest=nearest, similarity=float(similarity), substitute=substitute)


@dataclass(frozen=True)
class Item:
    """An object a subtask needs, named as a household item ("fork", "towel")."""

    id: str
    name: str
    grounding: Grounding | None = None
    role: str | None = None
    """"target" (the object the subtask acts on, at most one per subtask), "support", or None."""
    absent: Absence | None = None
    """Set when the item is ungrounded because the scene holds nothing of its kind."""


@dataclass(frozen=True)
class Subtask:
    """One step of a task ("set the table"), with the items it needs."""

    id: str
    description: str
    items: tuple[Item, ...] = ()
    grounding: Grounding | None = None

    def __post_init__(self) -> None:
        for item in self.items:
            if item.role is not None and item.role not in ITEM_ROLES:
                raise FormatError(
                    f"item '{item.id}' has role '{item.role}', expected one of {ITEM_ROLES}"
                )
        if sum(item.role == "target" for item in self.items) > 1:
            raise FormatError(f"subtask '{self.id}' has more than one target item")

    @property
    def target_item(self) -> Item | None:
        """The item with role "target", if the subtask names one."""
        return next((item for item in self.items if item.role == "target"), None)

    @property
    def target(self) -> Grounding | None:
        """The subtask's target grounding (what grounding evaluation scores): its target-role item's
        grounding when it names one (None while that item is ungrounded or absent), else the most
        confident grounded item's."""
        named = self.target_item
        if named is not None:
            return named.grounding
        grounded = [item.grounding for item in self.items if item.grounding is not None]
        if not grounded:
            return None
        return max(grounded, key=lambda g: g.confidence)


@dataclass(frozen=True)
class Task:
    """A high-level task ("prepare for dinner") broken into subtasks."""

    id: str
    description: str
    subtasks: tuple[Subtask, ...] = ()
    grounding: Grounding | None = None


@dataclass(frozen=True)
class TaskHierarchy:
    """Tasks -> subtasks -> items; ids are unique across the whole hierarchy."""

    tasks: tuple[Task, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for entity_id in self.entity_ids():
            if entity_id in seen:
                raise FormatError(f"duplicate id '{entity_id}' in task hierarchy")
            seen.add(entity_id)

    def entity_ids(self) -> Iterator[str]:
        for task in self.tasks:
            yield task.id
            for subtask in task.subtasks:
                yield subtask.id
                for item in subtask.items:
                    yield item.id

    def items(self) -> list[tuple[Task, Subtask, Item]]:
        """Every item with its subtask and task, in file order."""
        return [(t, s, i) for t in self.tasks for s in t.subtasks for i in s.items]

    def subtasks(self) -> list[tuple[Task, Subtask]]:
        return [(t, s) for t in self.tasks for s in t.subtasks]

    def task(self, task_id: str) -> Task:
        entity = self._by_id.get(task_id)
        if not isinstance(entity, Task):
            raise KeyError(task_id)
        return entity

    @functools.cached_property
    def _by_id(self) -> dict[str, Task | Subtask | Item]:
        by_id: dict[str, Task | Subtask | Item] = {}
        for task in self.tasks:
            by_id[task.id] = task
            for sub in task.subtasks:
                by_id[sub.id] = sub
                for item in sub.items:
                    by_id[item.id] = item
        return by_id

    def entity(self, entity_id: str) -> Task | Subtask | Item:
        """The task, subtask or item with this id (KeyError if none), in O(1)."""
        return self._by_id[entity_id]

    def entity_names(self) -> dict[str, str]:
        """Entity id -> its text: a task's or subtask's description, an item's name."""
        return {
            eid: e.name if isinstance(e, Item) else e.description for eid, e in self._by_id.items()
        }

    def null_entity_ids(self) -> frozenset[str]:
        """Ids of the null task and of everything under it (empty without a null task)."""
        found: set[str] = set()
        for task in self.tasks:
            if task.id == NULL_TASK_ID:
                found.add(task.id)
                for sub in task.subtasks:
                    found.add(sub.id)
                    found.update(item.id for item in sub.items)
        return frozenset(found)

    def map_entities(
        self,
        task: Callable[[Task], Task] | None = None,
        subtask: Callable[[Subtask], Subtask] | None = None,
        item: Callable[[Item], Item] | None = None,
    ) -> TaskHierarchy:
        """A new hierarchy with each entity replaced by `task`/`subtask`/`item` of it (identity where
        None), bottom up: a subtask's function sees its mapped items, a task's its mapped subtasks."""

        def map_subtask(sub: Subtask) -> Subtask:
            if item is not None:
                sub = replace(sub, items=tuple(item(i) for i in sub.items))
            return subtask(sub) if subtask is not None else sub

        def map_task(t: Task) -> Task:
            t = replace(t, subtasks=tuple(map_subtask(s) for s in t.subtasks))
            return task(t) if task is not None else t

        return TaskHierarchy(tasks=tuple(map_task(t) for t in self.tasks))

    def with_groundings(self, groundings: Mapping[str, Grounding | None]) -> TaskHierarchy:
        """Every entity's grounding set from `groundings` (None where it has none)."""
        return self.map_entities(
            task=lambda t: replace(t, grounding=groundings.get(t.id)),
            subtask=lambda s: replace(s, grounding=groundings.get(s.id)),
            item=lambda i: replace(i, grounding=groundings.get(i.id)),
        )

    def has_null_task(self) -> bool:
        return any(task.id == NULL_TASK_ID for task in self.tasks)

    def with_null_task(self) -> TaskHierarchy:
        """Add the null task of docs/method.md, section 4: one null subtask whose items are "item" and "thing"."""
        if self.has_null_task():
            return self
        items = tuple(
            Item(id=f"{NULL_SUBTASK_ID}.i{k}", name=n) for k, n in enumerate(NULL_ITEM_NAMES)
        )
        null_task = Task(
            id=NULL_TASK_ID,
            description="null task (irrelevant parts of the scene)",
            subtasks=(Subtask(id=NULL_SUBTASK_ID, description="null subtask", items=items),),
        )
        return TaskHierarchy(tasks=(*self.tasks, null_task))

    def without_null_task(self) -> TaskHierarchy:
        return TaskHierarchy(tasks=tuple(t for t in self.tasks if t.id != NULL_TASK_ID))

    def ungrounded(self) -> TaskHierarchy:
        """The same hierarchy with every grounding (and absence record) removed."""
        return self.map_entities(
            task=lambda t: replace(t, grounding=None),
            subtask=lambda s: replace(s, grounding=None),
            item=lambda i: replace(i, grounding=None, absent=None),
        )

    def structure(self) -> tuple:
        """Ids, names and descriptions only: two hierarchies with equal structure differ only in groundings."""
        return tuple(
            (
                t.id,
                t.description,
                tuple(
                    (s.id, s.description, tuple((i.id, i.name, i.role) for i in s.items))
                    for s in t.subtasks
                ),
            )
            for t in self.tasks
        )

    def to_json(self, grounded: bool | None = None) -> dict[str, Any]:
        """The `ashita.hierarchy/1` document; `grounded=True` writes every grounding key (null where
        an entity is ungrounded), as a grounded output must even when nothing was grounded."""
        if grounded is None:
            grounded = any(_has_grounding(t) for t in self.tasks)

        def with_grounding(obj: dict[str, Any], grounding: Grounding | None) -> dict[str, Any]:
            if grounded:
                obj["grounding"] = None if grounding is None else grounding.to_json()
            return obj

        tasks = []
        for task in self.tasks:
            subtasks = []
            for sub in task.subtasks:
                items = [with_grounding(_item_json(i), i.grounding) for i in sub.items]
                sub_obj = with_grounding(
                    {"id": sub.id, "description": sub.description, "items": items}, sub.grounding
                )
                if grounded:
                    target = sub.target
                    sub_obj["target"] = None if target is None else target.to_json()
                subtasks.append(sub_obj)
            tasks.append(
                with_grounding(
                    {"id": task.id, "description": task.description, "subtasks": subtasks},
                    task.grounding,
                )
            )
        return {"format": HIERARCHY_FORMAT, "tasks": tasks}

    @classmethod
    def from_json(cls, obj: Any, path: str | os.PathLike = "<hierarchy>") -> TaskHierarchy:
        require(isinstance(obj, dict), path, "hierarchy must be a JSON object")
        require("format" in obj, path, f"missing 'format' (expected '{HIERARCHY_FORMAT}')")
        require(
            obj["format"] == HIERARCHY_FORMAT,
            path,
            f"format is '{obj['format']}', expected '{HIERARCHY_FORMAT}'",
        )
        require(isinstance(obj.get("tasks"), list), path, "'tasks' must be a list")
        tasks = []
        for t in obj["tasks"]:
            task_id = str(t.get("id", "")) if isinstance(t, dict) else ""
            if is_null_entity_id(task_id) and not _is_null_task(t):
                raise FormatError(f"{path}: task id '{task_id}' is reserved for the null task")
        for ti, t in enumerate(obj["tasks"]):
            require(isinstance(t, dict), path, f"tasks[{ti}] must be an object")
            _require_keys(t, ("id", "description"), path, f"tasks[{ti}]")
            subtasks = []
            require(
                isinstance(t.get("subtasks", []), list),
                path,
                f"tasks[{ti}].subtasks must be a list",
            )
            for si, s in enumerate(t.get("subtasks", [])):
                require(isinstance(s, dict), path, f"tasks[{ti}].subtasks[{si}] must be an object")
                _require_keys(s, ("id", "description"), path, f"tasks[{ti}].subtasks[{si}]")
                items = []
                require(
                    isinstance(s.get("items", []), list),
                    path,
                    f"tasks[{ti}].subtasks[{si}].items must be a list",
                )
                for ii, i in enumerate(s.get("items", [])):
                    where = f"tasks[{ti}].subtasks[{si}].items[{ii}]"
                    require(isinstance(i, dict), path, f"{where} must be an object")
                    _require_keys(i, ("id", "name"), path, where)
                    role = i.get("role")
                    require(
                        role is None or role in ITEM_ROLES,
                        path,
                        f"{where}.role must be one of {list(ITEM_ROLES)} or null",
                    )
                    grounding = Grounding.from_json(i.get("grounding"), path)
                    absent = Absence.from_json(i.get("absent"), path, where)
                    require(
                        absent is None or grounding is None,
                        path,
                        f"{where} is both grounded and absent",
                    )
                    items.append(
                        Item(
                            id=str(i["id"]),
                            name=str(i["name"]),
                            grounding=grounding,
                            role=role,
                            absent=absent,
                        )
                    )
                require(
                    sum(item.role == "target" for item in items) <= 1,
                    path,
                    f"tasks[{ti}].subtasks[{si}] has more than one item with role 'target'",
                )
                subtasks.append(
                    Subtask(
                        id=str(s["id"]),
                        description=str(s["description"]),
                        items=tuple(items),
                        grounding=Grounding.from_json(s.get("grounding"), path),
                    )
                )
            tasks.append(
                Task(
                    id=str(t["id"]),
                    description=str(t["description"]),
                    subtasks=tuple(subtasks),
                    grounding=Grounding.from_json(t.get("grounding"), path),
                )
            )
        # the structure is known good: the schema adds ranges, blank names, roles, absence records
        check_document(obj, "hierarchy", path)
        try:
            return cls(tasks=tuple(tasks))
        except FormatError as exc:
            raise FormatError(f"{path}: {exc}") from None


def _item_json(item: Item) -> dict[str, Any]:
    obj: dict[str, Any] = {"id": item.id, "name": item.name}
    if item.role is not None:
        obj["role"] = item.role
    if item.absent is not None:
        obj["absent"] = item.absent.to_json()
    return obj


def is_null_entity_id(entity_id: str | None) -> bool:
    """Whether an id is the null task's or one under it ("null", "null.s0", "null.s0.i1"): the ids
    `with_null_task` gives and the hierarchy format reserves. Needs no hierarchy (a scene graph
    alone names them); `TaskHierarchy.null_entity_ids` lists those a hierarchy holds."""
    return entity_id is not None and (
        entity_id == NULL_TASK_ID or entity_id.startswith(NULL_TASK_ID + ".")
    )


def _is_null_task(obj: dict) -> bool:
    """Whether a task object is the null task exactly as `with_null_task` writes it."""
    subtasks = obj.get("subtasks")
    if obj.get("id") != NULL_TASK_ID or not isinstance(subtasks, list) or len(subtasks) != 1:
        return False
    sub = subtasks[0]
    return (
        isinstance(sub, dict)
        and sub.get("id") == NULL_SUBTASK_ID
        and isinstance(sub.get("items"), list)
        and [i.get("name") for i in sub["items"] if isinstance(i, dict)] == list(NULL_ITEM_NAMES)
    )


def _has_grounding(task: Task) -> bool:
    return task.grounding is not None or any(
        s.grounding is not None or any(i.grounding is not None for i in s.items)
        for s in task.subtasks
    )


def _require_keys(obj: dict, keys: Sequence[str], path: str | os.PathLike, where: str) -> None:
    for key in keys:
        require(key in obj, path, f"{where} lacks '{key}'")
        require(
            isinstance(obj[key], str) and obj[key].strip() != "",
            path,
            f"{where}.{key} must be a non-empty string (not blank)",
        )


def slug(text: str, max_len: int = 24) -> str:
    """A short id-safe form of a text ("Set the table!" -> "set_the_table")."""
    words = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    return words[:max_len].rstrip("_") or "x"


def load_hierarchy(path: str | os.PathLike) -> TaskHierarchy:
    """Load and validate an `ashita.hierarchy/1` file."""
    return TaskHierarchy.from_json(read_json(path), path)


def save_hierarchy(hierarchy: TaskHierarchy, path: str | os.PathLike) -> None:
    """Write an `ashita.hierarchy/1` file atomically."""
    atomic_write_json(path, hierarchy.to_json())
