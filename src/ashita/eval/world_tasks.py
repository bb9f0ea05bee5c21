"""Benchmark world, tasks: SG3D-style reference tasks whose steps each target ONE object instance.

Part of the procedural benchmark world (`ashita.eval.world`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.eval.world_catalog import (
    HOUSE_ANCHOR,
    MAX_STEPS,
    MIN_STEPS,
    Activity,
    load_activities,
)
from ashita.eval.world_house import (
    House,
    Room,
    SceneObject,
)


@dataclass(frozen=True)
class ReferenceStep:
    """One step of a reference task: its text and the ONE object instance it targets."""

    id: str
    text: str
    target_object_id: int
    target_label: str
    has_twin: bool
    """Another object with the same label exists in another room (in the SG3D loader, where rooms are
    unknown: anywhere else in the scene)."""
    reference: str = ""
    """How the text picks the target in relational tasks (`eval.world_relational`: support, near,
    pronoun, ...); "" for the other tasks (and then absent from the file)."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "text": self.text,
            "target_object_id": self.target_object_id,
            "target_label": self.target_label,
            "has_twin": self.has_twin,
        }
        if self.reference:
            out["reference"] = self.reference
        return out


@dataclass(frozen=True)
class TaskCase:
    """A high-level task with its reference steps (SG3D style)."""

    id: str
    text: str
    steps: tuple[ReferenceStep, ...]
    activity: str = ""
    """Template it was built from ("" for loaded data)."""
    room: str | None = None
    """Anchor room id (None for house-wide tasks and loaded data)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "text": self.text,
            "activity": self.activity,
            "room": self.room,
            "steps": [s.to_json() for s in self.steps],
        }


def has_twin_in_other_room(objects: Sequence[SceneObject], target: SceneObject) -> bool:
    """Whether another object with the target's label is in another room (any room if rooms are unknown)."""
    for obj in objects:
        if obj.id == target.id or obj.label != target.label:
            continue
        if target.room is None or obj.room is None or obj.room != target.room:
            return True
    return False


def make_tasks(
    house: House,
    rng: np.random.Generator,
    n_tasks: int = 8,
    activities: Sequence[Activity] | None = None,
) -> tuple[TaskCase, ...]:
    """Draw up to `n_tasks` tasks for a house; steps target objects of the anchor room.

    With `house.config.twin_heavy` the choice guarantees (when the house allows it) that at least a
    third of the steps target an object with a twin in another room, that two tasks need the same
    label in different rooms, and that some task mixes twinned items with room-anchoring unique ones.
    """
    activities = tuple(load_activities() if activities is None else activities)
    candidates: list[TaskCase] = []
    for act in activities:
        anchors: list[Room | None] = (
            [None] if act.room == HOUSE_ANCHOR else list(house.rooms_of(act.room))
        )
        for anchor in anchors:
            task = _resolve(act, anchor, house, rng)
            if task is not None:
                candidates.append(task)
    order = rng.permutation(len(candidates))
    candidates = [candidates[k] for k in order]
    if house.config.twin_heavy:
        chosen = _choose_twin_heavy(candidates, house, n_tasks)
    else:
        chosen = _choose_varied(candidates, n_tasks)
    return tuple(_renumber(task, k) for k, task in enumerate(chosen))


def _renumber(task: TaskCase, k: int) -> TaskCase:
    tid = f"t{k:02d}"
    steps = tuple(
        ReferenceStep(f"{tid}.s{j}", s.text, s.target_object_id, s.target_label, s.has_twin)
        for j, s in enumerate(task.steps)
    )
    return TaskCase(tid, task.text, steps, task.activity, task.room)


def _twin_share(task: TaskCase) -> float:
    return sum(s.has_twin for s in task.steps) / len(task.steps)


def _choose_varied(candidates: list[TaskCase], n_tasks: int) -> list[TaskCase]:
    """Spread the tasks over activities and rooms: each pick takes the least-used activity and room."""
    chosen: list[TaskCase] = []
    activity_uses: dict[str, int] = {}
    room_uses: dict[str | None, int] = {}
    remaining = list(candidates)
    while remaining and len(chosen) < n_tasks:
        best = min(
            range(len(remaining)),
            key=lambda k: (
                activity_uses.get(remaining[k].activity, 0),
                room_uses.get(remaining[k].room, 0),
                k,
            ),
        )
        task = remaining.pop(best)
        chosen.append(task)
        activity_uses[task.activity] = activity_uses.get(task.activity, 0) + 1
        room_uses[task.room] = room_uses.get(task.room, 0) + 1
    return chosen


def _choose_twin_heavy(candidates: list[TaskCase], house: House, n_tasks: int) -> list[TaskCase]:
    chosen: list[TaskCase] = []

    def target_rooms(task: TaskCase) -> set[tuple[str, str | None]]:
        return {(s.target_label, house.object(s.target_object_id).room) for s in task.steps}

    def add(task: TaskCase) -> None:
        if task not in chosen and len(chosen) < n_tasks:
            chosen.append(task)

    # Two tasks of different activities that need the same label in different rooms.
    pair = next(
        (
            (a, b)
            for i, a in enumerate(candidates)
            for b in candidates[i + 1 :]
            if a.activity != b.activity
            and any(
                la == lb and ra != rb for la, ra in target_rooms(a) for lb, rb in target_rooms(b)
            )
        ),
        None,
    )
    if pair:
        add(pair[0])
        add(pair[1])
    # One activity done in two rooms of the same kind (the shower in both bathrooms).
    twin_rooms = next(
        (
            (a, b)
            for i, a in enumerate(candidates)
            for b in candidates[i + 1 :]
            if a.activity == b.activity
            and a.room is not None
            and b.room is not None
            and a.room != b.room
        ),
        None,
    )
    if twin_rooms:
        add(twin_rooms[0])
        add(twin_rooms[1])
    # A task whose unique items anchor the room of its twinned ones.
    if not any(0 < _twin_share(t) < 1 for t in chosen):
        mixed = next((t for t in candidates if 0 < _twin_share(t) < 1 and t not in chosen), None)
        if mixed is not None:
            add(mixed)
    protected = len(chosen)
    for task in _choose_varied([t for t in candidates if t not in chosen], n_tasks - len(chosen)):
        add(task)
    # Swap low-twin tasks for high-twin ones until at least a third of the steps have twins.
    spare = sorted((t for t in candidates if t not in chosen), key=_twin_share, reverse=True)
    while spare and _steps_with_twins(chosen) * 3 < sum(len(t.steps) for t in chosen):
        k = min(range(protected, len(chosen)), key=lambda j: _twin_share(chosen[j]), default=None)
        if k is None or _twin_share(spare[0]) <= _twin_share(chosen[k]):
            break
        chosen[k] = spare.pop(0)
    return chosen


def _steps_with_twins(tasks: Sequence[TaskCase]) -> int:
    return sum(s.has_twin for t in tasks for s in t.steps)


def _resolve(
    act: Activity, anchor: Room | None, house: House, rng: np.random.Generator
) -> TaskCase | None:
    """Instantiate an activity in one room, or None when a required step has no unique target there."""
    picked: list[tuple[bool, ReferenceStep]] = []
    spare: list[tuple[int, ReferenceStep]] = []
    used: set[int] = set()
    for k, step in enumerate(act.steps):
        kind = step.room or act.room
        if anchor is not None and kind == anchor.kind:
            rooms = [anchor]
        else:
            rooms = house.rooms_of(kind)
            rooms = [rooms[j] for j in rng.permutation(len(rooms))]
        found = None
        for room in rooms:
            members = house.objects_in(room.id)
            for label, texts in step.choices:
                matches = [o for o in members if o.label == label]
                if len(matches) == 1 and matches[0].id not in used:
                    found = (room, matches[0], texts)
                    break
            if found:
                break
        include = not step.optional or rng.random() < 0.6
        if found is None:
            if step.optional:
                continue
            return None
        room, target, texts = found
        text = str(texts[int(rng.integers(len(texts)))]).replace("{room}", room.name)
        ref = ReferenceStep(
            f"x.s{k}", text, target.id, target.label, has_twin_in_other_room(house.objects, target)
        )
        used.add(target.id)
        if include:
            picked.append((step.optional, ref))
        else:
            spare.append((len(picked), ref))
    while len(picked) < MIN_STEPS and spare:
        pos, ref = spare.pop(0)
        picked.insert(min(pos, len(picked)), (True, ref))
    while len(picked) > MAX_STEPS:
        drop = max(k for k, (optional, _) in enumerate(picked) if optional)
        picked.pop(drop)
    if len(picked) < MIN_STEPS:
        return None
    text = str(act.texts[int(rng.integers(len(act.texts)))])
    if anchor is not None:
        generic = f"the {anchor.kind.replace('_', ' ')}"
        if "{room}" in text:
            text = text.replace("{room}", anchor.name)
        elif len(house.rooms_of(anchor.kind)) > 1:
            text = (
                text.replace(generic, anchor.name)
                if generic in text
                else f"{text} in {anchor.name}"
            )
    return TaskCase(
        "x", text, tuple(ref for _, ref in picked), act.id, None if anchor is None else anchor.id
    )
