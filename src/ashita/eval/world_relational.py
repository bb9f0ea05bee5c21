"""Relational benchmark tasks: SG3D-style step lists that pick objects by relations and refer back.

Real step lists for robots name an object by what it stands on or next to ("the lamp on the
nightstand", "the chair between the desk and the wardrobe", "the shelf with the books"), by
superlatives ("the closest trash can"), as "the other sink", and refer back to it ("wipe it down",
"go back to the desk", "put it on the dresser"). This module draws such tasks, 5 to 13 steps each,
over the procedural houses of `ashita.eval.world` (twin-heavy, so that relations are needed), in both
perception settings. The phrasings are written here for this benchmark.

Every step targets one object instance; a first mention is unambiguous in the whole house under the
ground-truth relations below (computed from the house's placement records and boxes, not with the
predicates the method uses):

  support   "the X on/in the Y"     X's placement support is a Y and no other X stands on/in a Y;
  with      "the Y with the X"      the only Y that holds an X;
  near      "the X next to the Y"   X's box is within 0.4 m of a Y's box and every other X is at
                                    least 1.2 m from every Y;
  between   "the X between the Y and the Z"  X's centre lies within 0.5 m of the Y-Z segment (and
                                    projects inside it), no other X within 1.0 m of any Y-Z segment;
  nearest   "the nearest X"         X is the closest X to the previous step's object (within 5 m),
                                    the next one is 1.5 times and 1 m farther;
  other     "the other X"           exactly two X in the house, the first used earlier in the task;
  plain     "the X"                 the only X in the house;
  pronoun   "wipe it down"          the previous step's object;
  revisit   "go back to the X"      the latest X used earlier in the task;
  placement "put it on the Y"       the destination Y (the carried object is the previous step's):
                                    a Y named as above or revisited.

Dev and reported suites use different house seeds (`RELATIONAL_DEV_SALT`, `RELATIONAL_REPORT_SALT`);
tune only on the dev suite.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ashita.eval.world import (
    House,
    HouseConfig,
    ReferenceStep,
    SceneObject,
    TaskCase,
    has_twin_in_other_room,
)

MIN_RELATIONAL_STEPS = 5
MAX_RELATIONAL_STEPS = 13
RELATIONAL_DEV_SALT = 1301
RELATIONAL_REPORT_SALT = 1302
NON_RELATIONAL_KINDS = ("", "plain")
"""Reference kinds that are not relational (the rest make the "relational steps" column)."""

# Labels that are structure or too large to be a landmark phrase's target, and labels that never
# take a step in these tasks.
_SKIP = frozenset({"rug", "curtain", "ceiling_lamp", "picture", "clothes"})
_NO_TARGET = frozenset({"bathroom_counter", "paper_towel"})
"""Labels that the offline reasoner names as another object ("kitchen counter", "dish towel"): a
knowledge gap, not a relational one, so they are landmarks here but never targets."""

_TASK_TEXTS = (
    "tidy up {room}",
    "do a round of chores in {room}",
    "get {room} ready for guests",
    "check on things in {room}",
    "clean up {room} before dinner",
    "give {room} a quick once-over",
)
_GO = ("go to", "walk over to", "head to", "find", "approach", "look at")
_FIRST = {
    "support": ("{go} the {x} {rel} the {y}",),
    "with": ("{go} the {y} with the {x}", "{go} the {y} that has the {x}"),
    "near": (
        "{go} the {x} next to the {y}",
        "{go} the {x} near the {y}",
        "{go} the {x} by the {y}",
    ),
    "between": ("{go} the {x} between the {y} and the {z}",),
    "nearest": ("{go} the nearest {x}", "{go} the closest {x}", "now find the closest {x}"),
    "other": ("{go} the other {x}", "now check the other {x}"),
    "plain": ("{go} the {x}",),
}
_PRONOUN = (
    "wipe it down",
    "take a close look at it",
    "clean it",
    "check it carefully",
    "dust it off",
    "stay there for a moment",
)
_REVISIT = (
    "go back to the {x}",
    "return to the {x}",
    "check the {x} again",
    "head back to the {x}",
)
_PLACE = (
    "put it on the {y}",
    "set it down on the {y}",
    "bring it back to the {y}",
    "leave it on the {y}",
)


def readable(label: str) -> str:
    return label.replace("_", " ")


@dataclass(frozen=True)
class _Ref:
    kind: str
    target: SceneObject
    text: str


class _Relations:
    """Ground-truth relations of one house."""

    def __init__(self, house: House):
        self.house = house
        self.objects = [o for o in house.objects if o.label not in _SKIP]
        self.by_label: dict[str, list[SceneObject]] = {}
        for o in self.objects:
            self.by_label.setdefault(o.label, []).append(o)

    def gap(self, a: SceneObject, b: SceneObject) -> float:
        d = np.maximum(0.0, np.maximum(b.mins - a.maxs, a.mins - b.maxs))
        return float(np.linalg.norm(d))

    def support_of(self, o: SceneObject) -> SceneObject | None:
        return None if o.support is None else self.house.object(o.support)

    def support_phrase(self, o: SceneObject) -> tuple[str, SceneObject] | None:
        s = self.support_of(o)
        if s is None or s.label in _SKIP or o.relation not in ("on", "in"):
            return None
        same = [
            x
            for x in self.by_label[o.label]
            if x.id != o.id and (sx := self.support_of(x)) is not None and sx.label == s.label
        ]
        return None if same else (o.relation, s)

    def with_phrase(self, y: SceneObject) -> SceneObject | None:
        held = [o for o in self.objects if o.support == y.id]
        for x in held:
            holders = [
                h
                for h in self.by_label[y.label]
                if any(o.support == h.id and o.label == x.label for o in self.objects)
            ]
            if len(holders) == 1 and len(self.by_label.get(x.label, ())) >= 1:
                return x
        return None

    def near_phrase(self, o: SceneObject, rng: np.random.Generator) -> SceneObject | None:
        options = []
        for y in self.objects:
            if y.id == o.id or y.label == o.label or y.id == o.support or y.support == o.id:
                continue
            if self.gap(o, y) > 0.4:
                continue
            others = [x for x in self.by_label[o.label] if x.id != o.id]
            ys = self.by_label[y.label]
            if all(self.gap(x, yy) >= 1.2 for x in others for yy in ys):
                options.append(y)
        return options[int(rng.integers(len(options)))] if options else None

    def between_phrase(
        self, o: SceneObject, rng: np.random.Generator
    ) -> tuple[SceneObject, SceneObject] | None:
        room = [y for y in self.objects if y.room == o.room and y.label != o.label]
        c = np.asarray(o.center)[:2]
        options = []
        for i, y in enumerate(room):
            for z in room[i + 1 :]:
                if y.label == z.label or y.id in (o.support,) or z.id in (o.support,):
                    continue
                if _segment_distance(c, y, z)[0] > 0.5 or not _segment_distance(c, y, z)[1]:
                    continue
                if np.linalg.norm(np.subtract(y.center, z.center)[:2]) < 1.0:
                    continue
                others = [x for x in self.by_label[o.label] if x.id != o.id]
                pairs = [(yy, zz) for yy in self.by_label[y.label] for zz in self.by_label[z.label]]
                if all(
                    _segment_distance(np.asarray(x.center)[:2], yy, zz)[0] >= 1.0
                    for x in others
                    for yy, zz in pairs
                ):
                    options.append((y, z))
        return options[int(rng.integers(len(options)))] if options else None

    def nearest_to(self, label: str, point: np.ndarray) -> SceneObject | None:
        xs = self.by_label.get(label, [])
        if len(xs) < 2:
            return None
        d = sorted((float(np.linalg.norm(np.asarray(x.center)[:2] - point[:2])), x.id) for x in xs)
        if d[1][0] >= 1.5 * d[0][0] and d[1][0] >= d[0][0] + 1.0:
            return self.house.object(d[0][1])
        return None


def _segment_distance(c: np.ndarray, y: SceneObject, z: SceneObject) -> tuple[float, bool]:
    b, e = np.asarray(y.center)[:2], np.asarray(z.center)[:2]
    seg = e - b
    t = float(np.dot(c - b, seg) / max(np.dot(seg, seg), 1e-9))
    closest = b + np.clip(t, 0.0, 1.0) * seg
    return float(np.linalg.norm(c - closest)), 0.05 < t < 0.95


def _first_mention(
    rel: _Relations, o: SceneObject, used_labels: set[str], rng: np.random.Generator
) -> _Ref | None:
    """A phrase that picks `o` out in the whole house, or None."""
    go = _GO[int(rng.integers(len(_GO)))]
    x = readable(o.label)
    options: list[tuple[str, dict]] = []
    sp = rel.support_phrase(o)
    if sp is not None and sp[1].label not in used_labels:
        options.append(("support", {"rel": sp[0], "y": readable(sp[1].label)}))
    holds = rel.with_phrase(o)
    if holds is not None and holds.label not in used_labels:
        options.append(("with", {"x": readable(holds.label), "y": x}))
    near = rel.near_phrase(o, rng)
    if near is not None and near.label not in used_labels:
        options.append(("near", {"y": readable(near.label)}))
    pair = rel.between_phrase(o, rng)
    if pair is not None and not {pair[0].label, pair[1].label} & used_labels:
        options.append(("between", {"y": readable(pair[0].label), "z": readable(pair[1].label)}))
    if not options and len(rel.by_label[o.label]) == 1:
        options.append(("plain", {}))
    if not options:
        return None
    kind, fields = options[int(rng.integers(len(options)))]
    templates = _FIRST[kind]
    text = templates[int(rng.integers(len(templates)))].format(go=go, **{"x": x, **fields})
    return _Ref(kind, o, text)


def relational_task(
    house: House, room_id: str, rng: np.random.Generator, n_steps: int
) -> TaskCase | None:
    """One task of `n_steps` steps anchored in a room (objects of the room and, for superlatives and
    "the other X", of the house)."""
    rel = _Relations(house)
    room = house.room(room_id)
    local = [o for o in rel.objects if o.room == room_id and o.label not in _NO_TARGET]
    if len(local) < 3:
        return None
    steps: list[_Ref] = []
    chains: list[SceneObject] = []  # the objects used, in order of first use
    attempts = 0
    while len(steps) < n_steps and attempts < 40 * n_steps:
        attempts += 1
        prev = steps[-1].target if steps else None
        used_labels = {c.label for c in chains}
        move = (
            "first"
            if prev is None
            else str(
                rng.choice(
                    ["first", "pronoun", "revisit", "nearest", "other", "placement"],
                    p=[0.4, 0.17, 0.12, 0.1, 0.11, 0.1],
                )
            )
        )
        ref: _Ref | None = None
        if move == "first":
            fresh = [o for o in local if o.label not in used_labels]
            if not fresh:
                continue
            o = fresh[int(rng.integers(len(fresh)))]
            ref = _first_mention(rel, o, used_labels - {o.label}, rng)
        elif prev is None:  # never: only the first step has no previous target
            continue
        elif move == "pronoun" and steps[-1].kind != "pronoun":
            ref = _Ref("pronoun", prev, _PRONOUN[int(rng.integers(len(_PRONOUN)))])
        elif move == "revisit":
            latest = {c.label: c for c in chains}
            back = [c for c in latest.values() if c.id != prev.id]
            if back:
                c = back[int(rng.integers(len(back)))]
                text = _REVISIT[int(rng.integers(len(_REVISIT)))].format(x=readable(c.label))
                ref = _Ref("revisit", c, text)
        elif move == "nearest":
            labels = sorted({o.label for o in rel.objects} - used_labels - _NO_TARGET)
            rng.shuffle(labels)
            for label in labels:
                near = rel.nearest_to(label, np.asarray(prev.center))
                if near is None:
                    continue
                far = np.linalg.norm(np.subtract(near.center, prev.center)[:2]) > 5.0
                if not far and near.id != prev.id:
                    t = _FIRST["nearest"][int(rng.integers(len(_FIRST["nearest"])))]
                    go = _GO[int(rng.integers(len(_GO)))]
                    ref = _Ref("nearest", near, t.format(go=go, x=readable(label)))
                    break
        elif move == "other":
            for c in reversed(chains):
                twins = rel.by_label[c.label]
                if len(twins) == 2 and sum(x.label == c.label for x in chains) == 1:
                    o = twins[0] if twins[1].id == c.id else twins[1]
                    t = _FIRST["other"][int(rng.integers(len(_FIRST["other"])))]
                    go = _GO[int(rng.integers(len(_GO)))]
                    ref = _Ref("other", o, t.format(go=go, x=readable(c.label)))
                    break
        elif move == "placement":
            # Carry the previous object to a surface named plainly (unique) or revisited.
            latest = {c.label: c for c in chains}
            surfaces = [
                o
                for o in local
                if o.label
                in (
                    "table",
                    "desk",
                    "dresser",
                    "kitchen_counter",
                    "shelf",
                    "bench",
                    "nightstand",
                    "side_table",
                    "coffee_table",
                    "dining_table",
                    "bathroom_counter",
                    "tv_stand",
                    "washing_machine",
                    "stool",
                )
                and o.id != prev.id
                and (
                    latest.get(o.label) is o
                    or (o.label not in latest and len(rel.by_label[o.label]) == 1)
                )
            ]
            if surfaces:
                y = surfaces[int(rng.integers(len(surfaces)))]
                ref = _Ref(
                    "placement",
                    y,
                    _PLACE[int(rng.integers(len(_PLACE)))].format(y=readable(y.label)),
                )
        if ref is None:
            continue
        known = any(c.id == ref.target.id for c in chains)
        if ref.kind in ("pronoun", "revisit"):
            pass
        elif ref.kind == "placement":
            if not known:
                chains.append(ref.target)
        else:
            if known or (ref.target.label in used_labels and ref.kind != "other"):
                continue  # a new object of a used name must be "the other X"
            chains.append(ref.target)
        steps.append(ref)
    if len(steps) < MIN_RELATIONAL_STEPS:
        return None
    if sum(s.kind not in NON_RELATIONAL_KINDS for s in steps) < 2:
        return None
    text = _TASK_TEXTS[int(rng.integers(len(_TASK_TEXTS)))].format(room=room.name)
    refs = tuple(
        ReferenceStep(
            f"x.s{k}",
            s.text,
            s.target.id,
            s.target.label,
            has_twin_in_other_room(house.objects, s.target),
            reference=s.kind,
        )
        for k, s in enumerate(steps)
    )
    return TaskCase("x", text, refs, "relational", room_id)


def make_relational_tasks(
    house: House, rng: np.random.Generator, n_tasks: int = 6
) -> tuple[TaskCase, ...]:
    """Up to `n_tasks` relational tasks, spread over the house's rooms (most objects first)."""
    rooms = sorted(house.rooms, key=lambda r: (-len(house.objects_in(r.id)), r.id))
    out: list[TaskCase] = []
    for attempt in range(4 * n_tasks):
        if len(out) >= n_tasks:
            break
        room = rooms[attempt % len(rooms)]
        n_steps = int(rng.integers(MIN_RELATIONAL_STEPS, MAX_RELATIONAL_STEPS + 1))
        task = relational_task(house, room.id, rng, n_steps)
        if task is not None:
            out.append(task)
    tasks = []
    for k, task in enumerate(out):
        tid = f"t{k:02d}"
        steps = tuple(replace(s, id=f"{tid}.s{j}") for j, s in enumerate(task.steps))
        tasks.append(replace(task, id=tid, steps=steps))
    return tuple(tasks)


def relational_house_config() -> HouseConfig:
    """Houses of the relational suite: twin-heavy (two bathrooms, bedrooms, laundry, office)."""
    return HouseConfig(twin_heavy=True)


def relational_steps(tasks: Sequence[TaskCase]) -> int:
    return sum(s.reference not in NON_RELATIONAL_KINDS for t in tasks for s in t.steps)
