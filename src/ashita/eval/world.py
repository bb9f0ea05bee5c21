"""Procedural benchmark world: multi-room houses, SG3D-style tasks and two perception settings.

The paper evaluates on SG3D tasks over HM3DSem scans, which cannot be shipped. This module builds a
seeded stand-in: houses laid out on a floor plan of non-overlapping axis-aligned rooms, furnished from
an object catalogue (`data/catalog.json`, sizes in metres, which rooms hold what, what stands on
what, instance counts checked against the HM3D inventories), high-level tasks built from activity
templates (`data/activities.json`) whose steps each target ONE object instance, and a perception
model that turns a house into a primitives layer, either ideal (`gt`: one box per object, feature =
text embedding of its label) or `realistic` (objects split into part boxes, box noise, features mixed
with confusable labels and Gaussian noise, spurious structure and clutter, a few missed objects).

Frame: metres, z up, the floor at z = 0. Everything is deterministic in the seeds it is given.


The code lives in four modules, one per part: `world_catalog`, `world_house`, `world_tasks`,
`world_perception`; this module re-exports their names so `ashita.eval.world` stays the import path.
"""

from __future__ import annotations

from ashita.eval.world_catalog import (
    HOUSE_ANCHOR,
    MAX_STEPS,
    MIN_STEPS,
    NO_OBJECT,
    PUBLIC_ROOMS,
    ROOM_KINDS,
    Activity,
    Catalog,
    ObjectSpec,
    Placement,
    RoomSpec,
    StepSpec,
    load_activities,
    load_catalog,
)
from ashita.eval.world_house import (
    House,
    HouseConfig,
    Room,
    SceneObject,
    generate_house,
    support_surface_z,
)
from ashita.eval.world_perception import (
    PerceptionConfig,
    Setting,
    gt_primitives,
    perceive,
)
from ashita.eval.world_tasks import (
    ReferenceStep,
    TaskCase,
    has_twin_in_other_room,
    make_tasks,
)

__all__ = [
    "Activity",
    "Catalog",
    "HOUSE_ANCHOR",
    "House",
    "HouseConfig",
    "MAX_STEPS",
    "MIN_STEPS",
    "NO_OBJECT",
    "ObjectSpec",
    "PUBLIC_ROOMS",
    "PerceptionConfig",
    "Placement",
    "ROOM_KINDS",
    "ReferenceStep",
    "Room",
    "RoomSpec",
    "SceneObject",
    "Setting",
    "StepSpec",
    "TaskCase",
    "generate_house",
    "gt_primitives",
    "has_twin_in_other_room",
    "load_activities",
    "load_catalog",
    "make_tasks",
    "perceive",
    "support_surface_z",
]
