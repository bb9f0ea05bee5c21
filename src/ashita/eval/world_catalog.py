"""Benchmark world, catalogue: the bundled object catalogue and activity templates (`data/*.json`), validated.

Part of the procedural benchmark world (`ashita.eval.world`).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

from ashita.errors import FormatError

ROOM_KINDS = (
    "kitchen",
    "dining_room",
    "living_room",
    "bathroom",
    "bedroom",
    "laundry_room",
    "office",
    "hallway",
)
PUBLIC_ROOMS = ("kitchen", "dining_room", "living_room")
HOUSE_ANCHOR = "house"
MIN_STEPS = 3
MAX_STEPS = 6
NO_OBJECT = -1
_PLACEMENTS = ("floor", "wall", "near", "center", "flat", "wall_mounted", "ceiling", "on", "in")
_ORDINALS = ("main", "second", "third", "fourth", "fifth")


@dataclass(frozen=True)
class ObjectSpec:
    """One object label of the catalogue."""

    label: str
    size: tuple[float, ...]
    """Width along the wall, depth, height (metres)."""
    parts: tuple[str, ...]
    """Names of visible parts, used for part primitives in the realistic setting."""
    surface: float | str | None
    """Where supported objects rest: None = the top, a number = height above the bottom, "bottom" = inside."""
    hm3d_labels: tuple[str, ...]
    hm3d_per_house: float
    """Mean instances per real HM3D house of `hm3d_labels` (181 houses)."""


@dataclass(frozen=True)
class Placement:
    """One line of a room's furnishing list."""

    labels: tuple[str, ...]
    """One label, or alternatives of which one is drawn per room."""
    place: str
    count: tuple[int, int]
    support: str | None = None
    near: str | None = None
    height: float | None = None
    size: tuple[float, ...] | None = None


@dataclass(frozen=True)
class RoomSpec:
    kind: str
    width: tuple[float, float]
    depth: tuple[float, float]
    placements: tuple[Placement, ...]


@dataclass(frozen=True)
class Catalog:
    objects: dict[str, ObjectSpec]
    rooms: dict[str, RoomSpec]
    confusions: dict[str, tuple[str, ...]]
    """label -> labels a detector confuses it with (first list naming the label wins)."""
    structure: tuple[str, ...]
    clutter: tuple[str, ...]


@dataclass(frozen=True)
class StepSpec:
    choices: tuple[tuple[str, tuple[str, ...]], ...]
    """(label, phrasings) alternatives, the first one present in the room is used."""
    room: str | None
    optional: bool


@dataclass(frozen=True)
class Activity:
    id: str
    room: str
    texts: tuple[str, ...]
    steps: tuple[StepSpec, ...]


def _data_text(name: str) -> tuple[str, Any]:
    path = resources.files("ashita.eval") / "data" / name
    try:
        return str(path), json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: cannot read bundled benchmark data ({exc})") from None


@functools.lru_cache(maxsize=1)
def load_catalog() -> Catalog:
    """The bundled object catalogue (`ashita/eval/data/catalog.json`), validated."""
    path, obj = _data_text("catalog.json")
    if obj.get("format") != "ashita.bench_catalog/1":
        raise FormatError(f"{path}: format must be 'ashita.bench_catalog/1'")
    objects = {}
    for label, spec in obj["objects"].items():
        hm3d = spec.get("hm3d", {})
        objects[label] = ObjectSpec(
            label=label,
            size=tuple(float(v) for v in spec["size"]),
            parts=tuple(spec.get("parts", ())),
            surface=spec.get("surface"),
            hm3d_labels=tuple(hm3d.get("labels", (label,))),
            hm3d_per_house=float(hm3d.get("per_house", 0.0)),
        )
    rooms = {}
    for kind, spec in obj["rooms"].items():
        placements, seen = [], set()
        for entry in spec["objects"]:
            labels = entry["label"] if isinstance(entry["label"], list) else [entry["label"]]
            place = entry["place"]
            for label in labels:
                if label not in objects:
                    raise FormatError(f"{path}: room '{kind}' lists unknown object '{label}'")
            if place not in _PLACEMENTS:
                raise FormatError(f"{path}: room '{kind}', '{labels[0]}': unknown place '{place}'")
            ref = entry.get("support") if place in ("on", "in") else entry.get("near")
            if place in ("on", "in", "near") and ref not in seen:
                raise FormatError(
                    f"{path}: room '{kind}', '{labels[0]}' refers to '{ref}', which must come earlier"
                )
            seen.update(labels)
            placements.append(
                Placement(
                    labels=tuple(labels),
                    place=place,
                    count=(int(entry["count"][0]), int(entry["count"][1])),
                    support=entry.get("support"),
                    near=entry.get("near"),
                    height=entry.get("height"),
                    size=tuple(entry["size"]) if "size" in entry else None,
                )
            )
        (w0, w1), (d0, d1) = spec["size"]
        rooms[kind] = RoomSpec(
            kind, (float(w0), float(w1)), (float(d0), float(d1)), tuple(placements)
        )
    missing = set(ROOM_KINDS) - set(rooms)
    if missing:
        raise FormatError(f"{path}: no furnishing for rooms {sorted(missing)}")
    confusions: dict[str, tuple[str, ...]] = {}
    for group in obj["confusions"]:
        confusions.setdefault(group[0], tuple(group[1:]))
    return Catalog(
        objects=objects,
        rooms=rooms,
        confusions=confusions,
        structure=tuple(obj["spurious"]["structure"]),
        clutter=tuple(obj["spurious"]["clutter"]),
    )


@functools.lru_cache(maxsize=1)
def load_activities() -> tuple[Activity, ...]:
    """The bundled activity templates (`ashita/eval/data/activities.json`), validated."""
    path, obj = _data_text("activities.json")
    if obj.get("format") != "ashita.bench_activities/1":
        raise FormatError(f"{path}: format must be 'ashita.bench_activities/1'")
    catalog = load_catalog()
    activities = []
    for act in obj["activities"]:
        steps = []
        for k, step in enumerate(act["steps"]):
            if "choices" in step:
                choices = tuple((c["label"], tuple(c["texts"])) for c in step["choices"])
            else:
                choices = ((step["label"], tuple(step["texts"])),)
            room = step.get("room")
            for label, texts in choices:
                if label not in catalog.objects or not texts:
                    raise FormatError(
                        f"{path}: activity '{act['id']}' step {k}: bad label or no text"
                    )
            if act["room"] == HOUSE_ANCHOR and room is None:
                raise FormatError(f"{path}: activity '{act['id']}' step {k} must name its room")
            steps.append(StepSpec(choices, room, bool(step.get("optional", False))))
        if act["room"] not in ROOM_KINDS and act["room"] != HOUSE_ANCHOR:
            raise FormatError(f"{path}: activity '{act['id']}' has unknown room '{act['room']}'")
        activities.append(Activity(act["id"], act["room"], tuple(act["texts"]), tuple(steps)))
    return tuple(activities)
