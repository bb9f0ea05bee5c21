"""The questions the method asks an LLM (docs/method.md, section 5), each a prompt file, a schema and `ask`.

Every function renders `prompts/<name>.txt` from its arguments, keeps those arguments as the query's
structured fields (what the offline reasoner reads) and returns the validated answer in plain Python.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from ashita.backends.llm.base import LLM, Query, ask, load_prompt
from ashita.errors import FormatError

QUESTIONS = (
    "initial_hierarchy",
    "score_items",
    "new_subtasks",
    "items_for_subtask",
    "ground_objects",
    "pick_objects",
)

DEFAULT_EXAMPLE: dict = {
    "task": "feed the cat",
    "subtasks": [
        {"description": "fill the cat bowl with dry food", "items": ["cat bowl", "cat food"]},
        {"description": "refill the water bowl at the sink", "items": ["water bowl", "sink"]},
        {"description": "scoop the litter box", "items": ["litter box", "scoop"]},
    ],
}
"""The example hierarchy shown in the initial-hierarchy prompt (docs/method.md, section 5, step 5)."""

_TEXT = {"type": "string", "minLength": 1, "pattern": "\\S"}  # not blank

SCENE_NOTE = (
    "\n\nThe scene holds these objects: {objects}. Where an item is one of them, use its name; "
    'you may name the object a subtask acts on as "target" (one of its items; default: the first).'
)
"""Appended to the initial-hierarchy prompt when the scene's object names are given."""


def hierarchy_schema(*, min_subtasks: int = 1, item_enum: Sequence[str] | None = None) -> dict:
    """Schema of {"subtasks": [{"description", "items"}]} (items restricted to `item_enum` if given)."""
    item = dict(_TEXT) if item_enum is None else {"type": "string", "enum": list(item_enum)}
    return {
        "type": "object",
        "properties": {
            "subtasks": {
                "type": "array",
                "minItems": min_subtasks,
                "items": {
                    "type": "object",
                    "properties": {
                        "description": _TEXT,
                        "items": {
                            "type": "array",
                            "minItems": 1,
                            "uniqueItems": True,
                            "items": item,
                        },
                    },
                    "required": ["description", "items"],
                },
            }
        },
        "required": ["subtasks"],
    }


def scores_schema(items: Sequence[str]) -> dict:
    """Schema of {"scores": {item: probability}} covering exactly `items`."""
    probability = {"type": "number", "minimum": 0, "maximum": 1}
    return {
        "type": "object",
        "properties": {
            "scores": {
                "type": "object",
                "properties": {item: probability for item in items},
                "required": list(items),
                "additionalProperties": False,
            }
        },
        "required": ["scores"],
    }


def items_schema() -> dict:
    return {
        "type": "object",
        "properties": {"items": {"type": "array", "minItems": 1, "items": _TEXT}},
        "required": ["items"],
    }


def grounding_schema(object_ids: Sequence[int]) -> dict:
    """Schema of {"subtasks": [{"description", "object_ids"}]} with ids among `object_ids`."""
    return {
        "type": "object",
        "properties": {
            "subtasks": {
                "type": "array",
                "minItems": 1,
                "items": {
                    "type": "object",
                    "properties": {
                        "description": _TEXT,
                        "object_ids": {
                            "type": "array",
                            "minItems": 1,
                            "uniqueItems": True,
                            "items": {"type": "integer", "enum": sorted(object_ids)},
                        },
                    },
                    "required": ["description", "object_ids"],
                },
            }
        },
        "required": ["subtasks"],
    }


def build_query(name: str, fields: dict[str, Any]) -> Query:
    """The Query for question `name` with its arguments `fields` (rendered into the prompt file)."""
    if name == "initial_hierarchy":
        render = {"task": fields["task"], "example": json.dumps(fields["example"], indent=2)}
        schema = hierarchy_schema()
        if fields.get("scene_objects"):
            prompt = load_prompt(name).format(**render) + SCENE_NOTE.format(
                objects=", ".join(fields["scene_objects"])
            )
            return Query(name=name, prompt=prompt, schema=schema, fields=fields)
    elif name == "score_items":
        render = {"items": json.dumps(fields["items"]), "action": fields["action"]}
        schema = scores_schema(fields["items"])
    elif name == "new_subtasks":
        steps = fields["previous_steps"]
        render = {
            "task": fields["task"],
            "previous_steps": "\n".join(f"{k + 1}. {s}" for k, s in enumerate(steps)) or "(none)",
            "items": json.dumps(fields["items"]),
        }
        schema = hierarchy_schema(min_subtasks=0, item_enum=fields["items"])
    elif name == "items_for_subtask":
        render = {"task": fields["task"], "subtask": fields["subtask"]}
        schema = items_schema()
    elif name == "ground_objects":
        lines = [
            f"{o['id']}: {o['label']} at ({o['center'][0]:.2f}, {o['center'][1]:.2f}, "
            f"{o['center'][2]:.2f})"
            for o in fields["objects"]
        ]
        render = {"task": fields["task"], "objects": "\n".join(lines)}
        schema = grounding_schema([o["id"] for o in fields["objects"]])
    elif name == "pick_objects":
        render = pick_objects_render(fields)
        schema = picks_schema([o["id"] for o in fields["objects"]], len(fields["steps"]))
    else:
        raise ValueError(f"unknown question '{name}' (known: {', '.join(QUESTIONS)})")
    return Query(name=name, prompt=load_prompt(name).format(**render), schema=schema, fields=fields)


def initial_hierarchy(
    llm: LLM,
    task: str,
    example: dict | None = None,
    *,
    retries: int = 2,
    scene_objects: Sequence[str] | None = None,
) -> list[dict]:
    """Subtasks [{"description", "items", "roles"}] of a concise hierarchy for `task` (docs/method.md, section 5, step 5).

    `roles` is parallel to `items`: "target" for the object the step acts on (the answer's optional
    "target" when it names one of the items, else the first item), "support" for the others.
    `scene_objects`: names of objects the scene holds, offered to the LLM (sorted, unique).
    """
    task = _text(task, "task")
    example = DEFAULT_EXAMPLE if example is None else example
    fields: dict[str, Any] = {"task": task, "example": example}
    if scene_objects:
        fields["scene_objects"] = sorted({_text(n, "scene object") for n in scene_objects})
    value = ask(llm, build_query("initial_hierarchy", fields), retries=retries)
    steps = []
    for s in value["subtasks"]:
        items = _unique(i.strip() for i in s["items"])
        target = s.get("target")
        target = target.strip() if isinstance(target, str) and target.strip() in items else items[0]
        roles = ["target" if i == target else "support" for i in items]
        steps.append({"description": s["description"].strip(), "items": items, "roles": roles})
    return steps


def score_items(
    llm: LLM, items: Sequence[str], action: str, *, retries: int = 2
) -> dict[str, float]:
    """Probability in [0, 1] of each item being required for `action` (a subtask or task)."""
    asked = _unique(_text(i, "item") for i in items)
    if not asked:
        return {}
    query = build_query("score_items", {"items": asked, "action": _text(action, "action")})
    value = ask(llm, query, retries=retries)
    return {item: float(value["scores"][item]) for item in asked}


def new_subtasks(
    llm: LLM,
    task: str,
    previous_steps: Sequence[str],
    items: Sequence[str],
    *,
    retries: int = 2,
) -> list[dict]:
    """New steps [{"description", "items"}] for `task` using only `items`, each item at most once."""
    asked = _unique(_text(i, "item") for i in items)
    if not asked:
        return []
    fields = {
        "task": _text(task, "task"),
        "previous_steps": [_text(s, "previous step") for s in previous_steps],
        "items": asked,
    }
    value = ask(llm, build_query("new_subtasks", fields), retries=retries, check=_items_used_once)
    return [
        {"description": s["description"].strip(), "items": list(s["items"])}
        for s in value["subtasks"]
    ]


def items_for_subtask(llm: LLM, task: str, subtask: str, *, retries: int = 2) -> list[str]:
    """The object(s) the step `subtask` of `task` needs, main target first (grounding mode)."""
    fields = {"task": _text(task, "task"), "subtask": _text(subtask, "subtask")}
    value = ask(llm, build_query("items_for_subtask", fields), retries=retries)
    return _unique(i.strip() for i in value["items"])


def ground_objects(llm: LLM, task: str, objects: Sequence[dict], *, retries: int = 2) -> list[dict]:
    """Baseline "flat scene graph + LLM": subtasks [{"description", "object_ids"}] over `objects`.

    `objects`: [{"id": int, "label": str, "center": [x, y, z]}] with unique ids.
    """
    clean = []
    for k, obj in enumerate(objects):
        try:
            ident, label = obj["id"], _text(obj["label"], "label")
            center = [float(c) for c in obj["center"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(
                f"objects[{k}]: needs id, label and center [x, y, z] ({exc})"
            ) from None
        if isinstance(ident, bool) or not isinstance(ident, int) or len(center) != 3:
            raise FormatError(f"objects[{k}]: id must be an integer and center three numbers")
        clean.append({"id": ident, "label": label, "center": center})
    if len({o["id"] for o in clean}) != len(clean):
        raise FormatError("objects: ids must be unique")
    if not clean:
        return []
    query = build_query("ground_objects", {"task": _text(task, "task"), "objects": clean})
    value = ask(llm, query, retries=retries)
    return [
        {"description": s["description"].strip(), "object_ids": [int(i) for i in s["object_ids"]]}
        for s in value["subtasks"]
    ]


def _items_used_once(value: dict) -> str | None:
    seen: set[str] = set()
    for step in value["subtasks"]:
        for item in step["items"]:
            if item in seen:
                return f"item '{item}' is used in more than one step"
            seen.add(item)
    return None


def _text(value: object, what: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise FormatError(f"{what} must be a non-empty string, got {value!r}")
    return value.strip()


def _unique(values) -> list[str]:
    return [v for v in dict.fromkeys(values) if v]


# --------------------------------------------------------------------------------------------------
# Object picker baseline (eval.object_picker): one object per given step, from rooms, labels and positions


def picks_schema(object_ids: Sequence[int], n_steps: int) -> dict:
    """Schema of {"object_ids": [id, ...]} with exactly `n_steps` ids among `object_ids`."""
    return {
        "type": "object",
        "properties": {
            "object_ids": {
                "type": "array",
                "minItems": n_steps,
                "maxItems": n_steps,
                "items": {"type": "integer", "enum": sorted(object_ids)},
            }
        },
        "required": ["object_ids"],
    }


def pick_objects_render(fields: dict) -> dict:
    rooms = "\n".join(
        f"{r['id']}: {r['name']}, ({r['min'][0]:.1f}, {r['min'][1]:.1f}) to "
        f"({r['max'][0]:.1f}, {r['max'][1]:.1f})"
        for r in fields["rooms"]
    )
    objects = "\n".join(
        f"{o['id']}: {o['label']}, {o.get('room') or 'no room'}, ({o['center'][0]:.2f}, "
        f"{o['center'][1]:.2f}, {o['center'][2]:.2f})"
        for o in fields["objects"]
    )
    steps = "\n".join(f"{k + 1}. {s}" for k, s in enumerate(fields["steps"]))
    return {
        "rooms": rooms or "(none known)",
        "objects": objects,
        "task": fields["task"],
        "steps": steps,
    }


def pick_objects(
    llm: LLM,
    task: str,
    steps: Sequence[str],
    objects: Sequence[dict],
    rooms: Sequence[dict] = (),
    *,
    retries: int = 2,
) -> list[int]:
    """The object id each step of `task` acts on (baseline "LLM object picker").

    `objects`: [{"id": int, "label": str, "room": str | None, "center": [x, y, z]}];
    `rooms`: [{"id": str, "name": str, "min": [x, y], "max": [x, y]}].
    """
    if not objects or not steps:
        return []
    if len({o["id"] for o in objects}) != len(objects):
        raise FormatError("objects: ids must be unique")
    fields = {
        "task": _text(task, "task"),
        "steps": [_text(s, "step") for s in steps],
        "objects": [dict(o) for o in objects],
        "rooms": [dict(r) for r in rooms],
    }
    value = ask(llm, build_query("pick_objects", fields), retries=retries)
    return [int(i) for i in value["object_ids"]]
