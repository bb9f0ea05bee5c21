"""Benchmark world, perception: a house -> a primitives layer (`gt` or `realistic`).

Part of the procedural benchmark world (`ashita.eval.world`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from ashita.data.primitives import PrimitiveSet
from ashita.eval.world_catalog import (
    NO_OBJECT,
    load_catalog,
)
from ashita.eval.world_house import (
    House,
)


class Setting(str, Enum):
    """Perception setting of a benchmark scene."""

    GT = "gt"
    """One primitive per object, ground-truth box, feature = text embedding of the label."""
    REALISTIC = "realistic"
    """Part primitives, noisy boxes and features, spurious primitives, a few missed objects."""
    RGBD = "rgbd"
    """The gt objects rendered to RGB-D and rebuilt by the frontend (`ashita.eval.rgbd`)."""


@dataclass(frozen=True)
class PerceptionConfig:
    """Noise model of the realistic setting (the gt setting ignores it)."""

    max_parts: int = 4
    """Most part primitives one object is split into."""
    small_object: float = 0.15
    """Objects whose largest side is below this (metres) stay one primitive."""
    center_noise: float = 0.03
    """Std of the part-box centre noise, metres, plus `relative_center_noise` of the part size."""
    relative_center_noise: float = 0.05
    """Part of the centre noise that grows with the part's size (fraction of each side)."""
    extent_noise: float = 0.1
    """Std of the log scale factor applied to each part-box side."""
    confusion_probability: float = 0.45
    """Chance that an object's features mix in a confusable label (cup -> mug)."""
    confusion_weight: tuple[float, float] = (0.25, 0.65)
    """Uniform range of the confusable label's weight."""
    part_name_weight: tuple[float, float] = (0.25, 0.55)
    """Uniform range of the weight of a part's own name ("faucet") in a part primitive."""
    feature_noise: float = 0.6
    """Norm of the Gaussian noise added to a unit feature before renormalising."""
    miss_probability: float = 0.03
    """Chance that an object is not perceived at all (recorded: the case lists missing objects)."""
    clutter_per_room: tuple[int, int] = (1, 4)
    """Inclusive range of clutter primitives (boxes, bags, cables ...) per room."""
    windows_per_room: tuple[int, int] = (0, 2)
    """Inclusive range of window primitives per room (every room also gets walls, floor, ceiling, a door)."""


@dataclass
class _Proto:
    center: np.ndarray
    extent: np.ndarray
    label: str
    object_id: int
    text: str
    part_text: str | None = None
    part_weight: float = 0.0
    confusion: str | None = None
    confusion_weight: float = 0.0


def gt_primitives(objects, encoder, name: str, ids: np.ndarray | None = None) -> PrimitiveSet:
    """One primitive per object: its ground-truth box and the text embedding of its label (the
    paper's "GT Pos + Txt Emb"); ids default to the objects' own ids."""
    labels = [o.label for o in objects]
    return PrimitiveSet(
        ids=np.asarray([o.id for o in objects] if ids is None else ids, dtype=np.int64),
        centers=np.array([o.center for o in objects], dtype=np.float64).reshape(-1, 3),
        extents=np.array([o.extent for o in objects], dtype=np.float64).reshape(-1, 3),
        features=np.asarray(encoder.encode(labels), dtype=np.float32),
        encoder=encoder.spec,
        name=name,
        labels=tuple(labels),
    )


def perceive(
    house: House,
    setting: Setting,
    encoder: Any,
    rng: np.random.Generator,
    config: PerceptionConfig = PerceptionConfig(),
    name: str | None = None,
) -> tuple[PrimitiveSet, np.ndarray]:
    """The primitives layer a robot would build in `house`, and each primitive's source object id.

    `encoder` is a `TextEncoder` (its `spec` goes into the scene's `encoder` field). The second value
    is an (N,) int64 array aligned with the primitives' rows: the object id, or -1 for spurious
    primitives (walls, floor, ceiling, doors, windows, clutter). Objects absent from it were missed.
    """
    setting = Setting(setting)
    name = name or f"{house.name}-{setting.value}"
    if setting is Setting.GT:
        prims = gt_primitives(house.objects, encoder, name, ids=np.arange(len(house.objects)))
        return prims, np.array([o.id for o in house.objects], dtype=np.int64)
    protos = _object_parts(house, rng, config) + _spurious(house, rng, config)
    order = rng.permutation(len(protos))
    protos = [protos[k] for k in order]
    texts = sorted(
        {p.text for p in protos}
        | {p.part_text for p in protos if p.part_text}
        | {p.confusion for p in protos if p.confusion}
    )
    vectors = np.asarray(encoder.encode(texts), dtype=np.float64)
    index = {t: k for k, t in enumerate(texts)}
    base = vectors[[index[p.text] for p in protos]]
    part = vectors[[index[p.part_text or p.text] for p in protos]]
    conf = vectors[[index[p.confusion or p.text] for p in protos]]
    w_part = np.array([p.part_weight for p in protos])[:, None]
    w_conf = np.array([p.confusion_weight for p in protos])[:, None]
    mixed = (1 - w_part) * base + w_part * part
    mixed = (1 - w_conf) * mixed + w_conf * conf
    mixed /= np.linalg.norm(mixed, axis=1, keepdims=True)
    noise = rng.normal(0.0, config.feature_noise / np.sqrt(vectors.shape[1]), size=mixed.shape)
    feats = mixed + noise
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    prims = PrimitiveSet(
        ids=np.arange(len(protos), dtype=np.int64),
        centers=np.round(np.array([p.center for p in protos]), 4).reshape(-1, 3),
        extents=np.round(np.array([p.extent for p in protos]), 4).reshape(-1, 3),
        features=feats.astype(np.float32),
        encoder=encoder.spec,
        name=name,
        labels=tuple(p.label for p in protos),
    )
    return prims, np.array([p.object_id for p in protos], dtype=np.int64)


def _object_parts(house: House, rng: np.random.Generator, config: PerceptionConfig) -> list[_Proto]:
    catalog = load_catalog()
    protos: list[_Proto] = []
    for obj in house.objects:
        if rng.random() < config.miss_probability:
            continue
        spec = catalog.objects[obj.label]
        extent = np.asarray(obj.extent)
        if extent.max() < config.small_object:
            k = 1
        else:
            most = (
                min(config.max_parts, 1 + len(spec.parts))
                if spec.parts
                else (2 if extent.max() > 1.0 else 1)
            )
            k = int(rng.integers(1, most + 1))
        confusion, w_conf = None, 0.0
        options = catalog.confusions.get(obj.label, ())
        if options and rng.random() < config.confusion_probability:
            confusion = str(options[int(rng.integers(len(options)))])
            w_conf = float(rng.uniform(*config.confusion_weight))
        axis = int(np.argmax(extent))
        cuts = np.concatenate([[0.0], np.cumsum(rng.dirichlet(np.full(k, 3.0)))])
        cuts[-1] = 1.0
        part_names = (
            [spec.parts[j] for j in rng.permutation(len(spec.parts))[: k - 1]] if k > 1 else []
        )
        for j in range(k):
            lo = np.asarray(obj.mins, dtype=np.float64).copy()
            hi = np.asarray(obj.maxs, dtype=np.float64).copy()
            span = hi[axis] - lo[axis]
            lo[axis], hi[axis] = lo[axis] + cuts[j] * span, lo[axis] + cuts[j + 1] * span
            size = hi - lo
            center = (lo + hi) / 2 + rng.normal(
                0.0, config.center_noise + config.relative_center_noise * size
            )
            size = np.maximum(size * np.exp(rng.normal(0.0, config.extent_noise, size=3)), 0.005)
            part_text = part_names[j - 1] if j >= 1 and j - 1 < len(part_names) else None
            protos.append(
                _Proto(
                    center=center,
                    extent=size,
                    label=obj.label,
                    object_id=obj.id,
                    text=obj.label,
                    part_text=part_text,
                    part_weight=float(rng.uniform(*config.part_name_weight)) if part_text else 0.0,
                    confusion=confusion,
                    confusion_weight=w_conf,
                )
            )
    return protos


def _spurious(house: House, rng: np.random.Generator, config: PerceptionConfig) -> list[_Proto]:
    """Walls, floor, ceiling, doors and windows of each room, plus a little clutter."""
    catalog = load_catalog()
    protos: list[_Proto] = []
    thick = 0.1

    def add(lo: np.ndarray, hi: np.ndarray, label: str) -> None:
        protos.append(
            _Proto(
                center=(lo + hi) / 2, extent=hi - lo, label=label, object_id=NO_OBJECT, text=label
            )
        )

    for room in house.rooms:
        lo2, hi2, h = np.asarray(room.min_xy), np.asarray(room.max_xy), room.height
        add(np.r_[lo2, -0.02], np.r_[hi2, 0.0], "floor")
        add(np.r_[lo2, h], np.r_[hi2, h + 0.02], "ceiling")
        add(np.r_[lo2[0], lo2[1] - thick, 0.0], np.r_[hi2[0], lo2[1], h], "wall")
        add(np.r_[lo2[0], hi2[1], 0.0], np.r_[hi2[0], hi2[1] + thick, h], "wall")
        add(np.r_[lo2[0] - thick, lo2[1], 0.0], np.r_[lo2[0], hi2[1], h], "wall")
        add(np.r_[hi2[0], lo2[1], 0.0], np.r_[hi2[0] + thick, hi2[1], h], "wall")
        # The door opens onto the hallway side (the wall nearest y = 0 .. hallway band).
        door_y = hi2[1] if hi2[1] <= 0.0 else lo2[1]
        x = rng.uniform(lo2[0] + 0.1, max(hi2[0] - 1.0, lo2[0] + 0.1))
        add(np.r_[x, door_y - 0.03, 0.0], np.r_[x + 0.9, door_y + 0.03, 2.05], "door")
        for _ in range(
            int(rng.integers(config.windows_per_room[0], config.windows_per_room[1] + 1))
        ):
            wy = lo2[1] if hi2[1] <= 0.0 else hi2[1]
            wx = rng.uniform(lo2[0] + 0.1, max(hi2[0] - 1.1, lo2[0] + 0.1))
            add(np.r_[wx, wy - 0.03, 0.9], np.r_[wx + 1.0, wy + 0.03, 2.1], "window")
        for _ in range(
            int(rng.integers(config.clutter_per_room[0], config.clutter_per_room[1] + 1))
        ):
            word = str(catalog.clutter[int(rng.integers(len(catalog.clutter)))])
            size = rng.uniform(0.1, 0.45, size=3)
            lo = rng.uniform(lo2, np.maximum(hi2 - size[:2], lo2))
            add(np.r_[lo, 0.0], np.r_[lo + size[:2], size[2]], word)
    for p in protos:
        p.label = p.label if p.label in catalog.structure else "clutter"
    return protos
