"""Benchmark world, houses: seeded multi-room floor plans furnished from the catalogue.

Part of the procedural benchmark world (`ashita.eval.world`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.eval.world_catalog import (
    _ORDINALS,
    PUBLIC_ROOMS,
    Catalog,
    Placement,
    load_catalog,
)


@dataclass(frozen=True)
class HouseConfig:
    """How a benchmark house is drawn."""

    bedrooms: tuple[int, int] = (1, 2)
    """Inclusive range of the number of bedrooms."""
    bathrooms: tuple[int, int] = (1, 2)
    """Inclusive range of the number of bathrooms."""
    laundry_probability: float = 0.5
    """Chance that the house has a laundry room (a third sink, more towels)."""
    office_probability: float = 0.5
    """Chance that the house has an office."""
    twin_heavy: bool = False
    """Force the rooms that repeat objects (two bathrooms, two or more bedrooms, laundry room and
    office) and pick tasks so that at least a third of the steps target an object with a twin."""
    ceiling_height: float = 2.6
    """Room height in metres."""
    wall_gap: float = 0.15
    """Gap between neighbouring rooms (the wall), metres."""
    size_jitter: float = 0.1
    """Relative uniform jitter of every object dimension."""
    placement_tries: int = 60
    """Rejection-sampling attempts per object before it is left out."""


@dataclass(frozen=True)
class Room:
    """An axis-aligned room rectangle; `name` is how task texts refer to it ("the guest bathroom")."""

    id: str
    kind: str
    name: str
    min_xy: tuple[float, float]
    max_xy: tuple[float, float]
    height: float

    @property
    def area(self) -> float:
        return (self.max_xy[0] - self.min_xy[0]) * (self.max_xy[1] - self.min_xy[1])

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "name": self.name,
            "min": [*self.min_xy, 0.0],
            "max": [*self.max_xy, self.height],
        }


@dataclass(frozen=True)
class SceneObject:
    """A ground-truth object: axis-aligned box (metres, z up), label, room and support."""

    id: int
    label: str
    center: tuple[float, ...]
    extent: tuple[float, ...]
    room: str | None = None
    support: int | None = None
    """Id of the object it stands on or in (None for floor, wall and ceiling objects)."""
    relation: str = "floor"
    """How it is placed: one of the catalogue's places (floor, wall, on, in, ...)."""

    @property
    def mins(self) -> np.ndarray:
        return np.asarray(self.center) - np.asarray(self.extent) / 2

    @property
    def maxs(self) -> np.ndarray:
        return np.asarray(self.center) + np.asarray(self.extent) / 2

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "label": self.label,
            "room": self.room,
            "center": list(self.center),
            "extent": list(self.extent),
            "support": self.support,
            "relation": self.relation,
        }


@dataclass(frozen=True)
class House:
    name: str
    seed: int
    config: HouseConfig
    rooms: tuple[Room, ...]
    objects: tuple[SceneObject, ...]
    skipped: tuple[str, ...] = ()
    """Labels the placer could not fit (rejection sampling ran out of tries)."""

    def room(self, room_id: str) -> Room:
        for room in self.rooms:
            if room.id == room_id:
                return room
        raise KeyError(room_id)

    def object(self, object_id: int) -> SceneObject:
        obj = self.objects[object_id]
        if obj.id != object_id:  # pragma: no cover - ids are positions by construction
            raise KeyError(object_id)
        return obj

    def objects_in(self, room_id: str) -> list[SceneObject]:
        return [o for o in self.objects if o.room == room_id]

    def rooms_of(self, kind: str) -> list[Room]:
        return [r for r in self.rooms if r.kind == kind]


def support_surface_z(support: SceneObject, relation: str) -> float:
    """Height at which an object placed `on`/`in` `support` rests (its box bottom)."""
    spec = load_catalog().objects[support.label]
    bottom, top = float(support.mins[2]), float(support.maxs[2])
    if relation == "in" or spec.surface == "bottom":
        return round(bottom + 0.03, 3)
    if isinstance(spec.surface, (int, float)):
        return round(bottom + min(float(spec.surface), top - bottom), 3)
    return round(top, 3)


def generate_house(seed: int, config: HouseConfig = HouseConfig(), name: str = "house") -> House:
    """Draw one furnished house; the same seed and config give the same house."""
    rng = np.random.default_rng(seed)
    catalog = load_catalog()
    rooms = _floor_plan(rng, config, catalog)
    placer = _Placer(rng, config, catalog)
    for room in rooms:
        placer.furnish(room)
    return House(
        name=name,
        seed=int(seed),
        config=config,
        rooms=tuple(rooms),
        objects=tuple(placer.objects),
        skipped=tuple(placer.skipped),
    )


def _room_kinds(rng: np.random.Generator, config: HouseConfig) -> tuple[list[str], list[str]]:
    bed_lo, bed_hi = config.bedrooms
    bath_lo, bath_hi = config.bathrooms
    if config.twin_heavy:
        bed_lo, bath_lo = max(bed_lo, 2), max(bath_lo, 2)
        bed_hi, bath_hi = max(bed_hi, bed_lo), max(bath_hi, bath_lo)
    n_bed = int(rng.integers(bed_lo, bed_hi + 1))
    n_bath = int(rng.integers(bath_lo, bath_hi + 1))
    laundry = config.twin_heavy or rng.random() < config.laundry_probability
    office = config.twin_heavy or rng.random() < config.office_probability
    public = list(PUBLIC_ROOMS) if rng.random() < 0.5 else list(reversed(PUBLIC_ROOMS))
    private = ["bedroom"] * n_bed + ["bathroom"] * n_bath
    private += ["laundry_room"] * laundry + ["office"] * office
    private = [private[k] for k in rng.permutation(len(private))]
    return public, private


def _floor_plan(rng: np.random.Generator, config: HouseConfig, catalog: Catalog) -> list[Room]:
    """Two rows of rooms on either side of a hallway: rectangles that never overlap."""
    public, private = _room_kinds(rng, config)
    gap, height = config.wall_gap, config.ceiling_height
    hall_spec = catalog.rooms["hallway"]
    hall_depth = round(float(rng.uniform(*hall_spec.depth)), 2)
    sized: list[tuple[str, float, float, int]] = []
    for row, kinds in enumerate((public, private)):
        for kind in kinds:
            spec = catalog.rooms[kind]
            sized.append(
                (
                    kind,
                    round(float(rng.uniform(*spec.width)), 2),
                    round(float(rng.uniform(*spec.depth)), 2),
                    row,
                )
            )
    rects: list[tuple[str, tuple[float, float], tuple[float, float]]] = []
    cursor = [0.0, 0.0]
    y_hall0, y_hall1 = 0.0, hall_depth
    for kind, width, depth, row in sized:
        x0 = cursor[row]
        cursor[row] = round(x0 + width + gap, 4)
        if row == 0:
            rects.append(
                (
                    kind,
                    (x0, round(y_hall0 - gap - depth, 4)),
                    (round(x0 + width, 4), round(y_hall0 - gap, 4)),
                )
            )
        else:
            rects.append(
                (
                    kind,
                    (x0, round(y_hall1 + gap, 4)),
                    (round(x0 + width, 4), round(y_hall1 + gap + depth, 4)),
                )
            )
    hall_len = round(max(cursor) - gap, 4)
    rects.append(("hallway", (0.0, y_hall0), (hall_len, y_hall1)))
    kinds = [k for k, _, _ in rects]
    counters: dict[str, int] = {}
    ids = []
    for kind in kinds:
        counters[kind] = counters.get(kind, 0) + 1
        ids.append(f"{kind}_{counters[kind]}")
    names = _room_names(rects)
    return [
        Room(id=rid, kind=kind, name=names[k], min_xy=lo, max_xy=hi, height=height)
        for k, (rid, (kind, lo, hi)) in enumerate(zip(ids, rects, strict=True))
    ]


def _room_names(rects: list[tuple[str, tuple[float, float], tuple[float, float]]]) -> list[str]:
    """'the kitchen'; repeated kinds by size: 'the main bedroom', ..., the smallest one 'the guest ...'."""
    names = [""] * len(rects)
    by_kind: dict[str, list[int]] = {}
    for k, (kind, _, _) in enumerate(rects):
        by_kind.setdefault(kind, []).append(k)
    for kind, members in by_kind.items():
        readable = kind.replace("_", " ")
        if len(members) == 1:
            names[members[0]] = f"the {readable}"
            continue
        area = {
            k: (rects[k][2][0] - rects[k][1][0]) * (rects[k][2][1] - rects[k][1][1])
            for k in members
        }
        order = sorted(members, key=lambda k: (-area[k], k))
        for rank, k in enumerate(order):
            word = "guest" if rank == len(order) - 1 else _ORDINALS[rank]
            names[k] = f"the {word} {readable}"
    return names


class _Placer:
    """Rejection sampler that furnishes rooms without overlaps, supported objects on their support."""

    def __init__(self, rng: np.random.Generator, config: HouseConfig, catalog: Catalog):
        self.rng = rng
        self.config = config
        self.catalog = catalog
        self.objects: list[SceneObject] = []
        self.skipped: list[str] = []

    def furnish(self, room: Room) -> None:
        self.floor: list[
            np.ndarray
        ] = []  # (4,) xmin ymin xmax ymax footprints of standing furniture
        self.mounted: list[tuple[np.ndarray, np.ndarray]] = []
        self.on_support: dict[int, list[np.ndarray]] = {}
        self.room = room
        for placement in self.catalog.rooms[room.kind].placements:
            lo, hi = placement.count
            count = int(self.rng.integers(lo, hi + 1))
            label = placement.labels[int(self.rng.integers(len(placement.labels)))]
            for _ in range(count):
                if not self._place(label, placement):
                    if placement.place not in ("on", "in") or self._room_has(placement.support):
                        self.skipped.append(f"{room.id}:{label}")

    def _room_has(self, label: str | None) -> bool:
        return any(o.room == self.room.id and o.label == label for o in self.objects)

    def _size(self, label: str, placement: Placement) -> np.ndarray:
        base = np.asarray(placement.size or self.catalog.objects[label].size, dtype=np.float64)
        j = self.config.size_jitter
        return base * self.rng.uniform(1 - j, 1 + j, size=3)

    def _add(
        self, label: str, lo: np.ndarray, hi: np.ndarray, relation: str, support: int | None
    ) -> None:
        # Millimetre corners keep centre (half-mm) and extent exact, so boxes never poke out.
        lo, hi = np.round(lo, 3), np.round(hi, 3)
        center = tuple(float(v) for v in np.round((lo + hi) / 2, 4))
        extent = tuple(float(v) for v in np.round(hi - lo, 3))
        self.objects.append(
            SceneObject(len(self.objects), label, center, extent, self.room.id, support, relation)
        )

    def _free(self, rect: np.ndarray, clearance: float = 0.05) -> bool:
        room_lo, room_hi = np.asarray(self.room.min_xy), np.asarray(self.room.max_xy)
        if np.any(rect[:2] < room_lo - 1e-9) or np.any(rect[2:] > room_hi + 1e-9):
            return False
        for other in self.floor:
            if np.all(rect[:2] < other[2:] + clearance) and np.all(
                other[:2] < rect[2:] + clearance
            ):
                return False
        return True

    def _place(self, label: str, placement: Placement) -> bool:
        size = self._size(label, placement)
        place = placement.place
        if place in ("on", "in"):
            return self._place_supported(label, size, placement)
        if place == "ceiling":
            return self._place_ceiling(label, size)
        if place == "wall_mounted":
            return self._place_mounted(label, size, float(placement.height or 1.5))
        room_lo, room_hi = np.asarray(self.room.min_xy), np.asarray(self.room.max_xy)
        near: SceneObject | None = None
        if place == "near":
            candidates = [
                o for o in self.objects if o.room == self.room.id and o.label == placement.near
            ]
            if not candidates:
                return False
            near = candidates[int(self.rng.integers(len(candidates)))]
        for _ in range(self.config.placement_tries):
            if place == "wall":
                rect = self._against_wall(size)
            else:
                wd = size[:2] if self.rng.random() < 0.5 else size[1::-1]
                if place == "near" and near is not None:
                    lo = self._beside(near, wd)
                elif place == "center":
                    mid = (room_lo + room_hi) / 2 + self.rng.normal(0.0, 0.2, size=2)
                    lo = mid - wd / 2
                else:
                    lo = self.rng.uniform(
                        room_lo + 0.05, np.maximum(room_hi - wd - 0.05, room_lo + 0.05)
                    )
                rect = np.concatenate([lo, lo + wd])
            if place == "flat":
                if np.all(rect[:2] >= room_lo) and np.all(rect[2:] <= room_hi):
                    self._add(label, np.r_[rect[:2], 0.0], np.r_[rect[2:], size[2]], "flat", None)
                    return True
                continue
            if self._free(rect):
                self.floor.append(rect)
                self._add(label, np.r_[rect[:2], 0.0], np.r_[rect[2:], size[2]], place, None)
                return True
        return False

    def _wall_frame(self, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Footprint corner and (dx, dy) of a box whose back touches a random wall."""
        room_lo, room_hi = np.asarray(self.room.min_xy), np.asarray(self.room.max_xy)
        side = int(self.rng.integers(4))
        width, depth = size[0], size[1]
        if side < 2:  # walls along x (y = min or y = max)
            wd = np.array([width, depth])
            x = self.rng.uniform(
                room_lo[0] + 0.02, max(room_hi[0] - width - 0.02, room_lo[0] + 0.02)
            )
            y = room_lo[1] + 0.02 if side == 0 else room_hi[1] - depth - 0.02
        else:
            wd = np.array([depth, width])
            y = self.rng.uniform(
                room_lo[1] + 0.02, max(room_hi[1] - width - 0.02, room_lo[1] + 0.02)
            )
            x = room_lo[0] + 0.02 if side == 2 else room_hi[0] - depth - 0.02
        return np.array([x, y]), wd

    def _against_wall(self, size: np.ndarray) -> np.ndarray:
        lo, wd = self._wall_frame(size)
        return np.concatenate([lo, lo + wd])

    def _beside(self, near: SceneObject, wd: np.ndarray) -> np.ndarray:
        n_lo, n_hi = near.mins[:2], near.maxs[:2]
        gap = self.rng.uniform(0.08, 0.45)
        side = int(self.rng.integers(4))
        axis, other = (0, 1) if side < 2 else (1, 0)
        lo = np.zeros(2)
        lo[axis] = n_lo[axis] - gap - wd[axis] if side % 2 == 0 else n_hi[axis] + gap
        lo[other] = self.rng.uniform(n_lo[other] - wd[other] / 2, n_hi[other] - wd[other] / 2)
        return lo

    def _place_mounted(self, label: str, size: np.ndarray, height: float) -> bool:
        room_h = self.room.height
        for _ in range(self.config.placement_tries):
            lo2, wd = self._wall_frame(size)
            z = min(
                max(height + self.rng.uniform(-0.05, 0.05), size[2] / 2 + 0.05),
                room_h - size[2] / 2 - 0.02,
            )
            lo = np.r_[lo2, z - size[2] / 2]
            hi = np.r_[lo2 + wd, z + size[2] / 2]
            if all(
                not (np.all(lo < o_hi + 0.05) and np.all(o_lo < hi + 0.05))
                for o_lo, o_hi in self.mounted
            ):
                self.mounted.append((lo, hi))
                self._add(label, lo, hi, "wall_mounted", None)
                return True
        return False

    def _place_ceiling(self, label: str, size: np.ndarray) -> bool:
        room_lo, room_hi = np.asarray(self.room.min_xy), np.asarray(self.room.max_xy)
        top = self.room.height - 0.02
        for _ in range(self.config.placement_tries):
            margin = np.minimum(0.5, (room_hi - room_lo - size[:2]) / 2)
            lo2 = self.rng.uniform(room_lo + margin, room_hi - size[:2] - margin)
            lo = np.r_[lo2, top - size[2]]
            hi = np.r_[lo2 + size[:2], top]
            if all(
                not (np.all(lo < o_hi + 0.3) and np.all(o_lo < hi + 0.3))
                for o_lo, o_hi in self.mounted
            ):
                self.mounted.append((lo, hi))
                self._add(label, lo, hi, "ceiling", None)
                return True
        return False

    def _place_supported(self, label: str, size: np.ndarray, placement: Placement) -> bool:
        supports = [
            o for o in self.objects if o.room == self.room.id and o.label == placement.support
        ]
        if not supports:
            return False
        support = supports[int(self.rng.integers(len(supports)))]
        s_lo, s_hi = support.mins, support.maxs
        base = support_surface_z(support, placement.place)
        wd = size[:2] if self.rng.random() < 0.5 else size[1::-1]
        wd = np.minimum(wd, (s_hi[:2] - s_lo[:2]) * 0.9)
        height = size[2]
        if placement.place == "in":
            height = min(height, (s_hi[2] - base) * 0.9)
        taken = self.on_support.setdefault(support.id, [])
        for _ in range(self.config.placement_tries):
            lo2 = self.rng.uniform(s_lo[:2], s_hi[:2] - wd)
            rect = np.concatenate([lo2, lo2 + wd])
            if all(
                not (np.all(rect[:2] < o[2:] + 0.02) and np.all(o[:2] < rect[2:] + 0.02))
                for o in taken
            ):
                taken.append(rect)
                self._add(
                    label,
                    np.r_[lo2, base],
                    np.r_[lo2 + wd, base + height],
                    placement.place,
                    support.id,
                )
                return True
        return False
