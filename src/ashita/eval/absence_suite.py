"""Scenes with objects missing, to measure honest absence (absent items ungrounded, present grounded).

Two generators, both seeded and built by code:

- `world_cases`: benchmark houses (`ashita.eval.world`) in both perception settings with every
  object of some step targets' kinds removed (their primitives dropped, with the objects whose
  confusable labels or parts are of those kinds), plus per task one step needing a household
  object of a kind the house never held and none of its objects shows as a confusion or a part
  (drawn from the word bank). Items are
  the oracle names (the step's target label), so the measurement isolates the grounding decision
  from the item naming.
- `inventory_cases`: real HM3D inventories (what 181 real houses contain, no positions): each
  house's objects laid out at random, features the label embeddings (optionally noisy), items drawn
  half from the house's own labels and half from labels of other houses that it lacks.

An item is *expected absent* when no object of the scene is of its kind (`absence.same_kind`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ashita.data import Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.eval.hm3d_vocab import HM3D_SYNONYMS
from ashita.eval.world import SceneObject, Setting, generate_house, make_tasks, perceive
from ashita.hierarchy.absence import head_related, same_kind
from ashita.hierarchy.wordbank import load_wordbank
from ashita.text.vocab import STRUCTURE_WORDS, match_key


@dataclass(frozen=True, eq=False)
class AbsenceCase:
    """A scene, a hierarchy of oracle-named items, and which items' kinds the scene holds."""

    name: str
    setting: str
    primitives: PrimitiveSet
    primitive_to_object: np.ndarray
    objects: tuple[SceneObject, ...]
    hierarchy: TaskHierarchy
    present: dict[str, bool]
    """Item id -> the scene holds an object of its kind (ambiguous items left out)."""
    ambiguous: tuple[str, ...] = ()
    """Items whose kind no perceived object holds, but a perceived object shows as a confusable
    label or a part (realistic setting: a stove whose features mix in "dishwasher" when the
    dishwasher was missed): neither present nor absent for the map, so scored as neither."""

    def kind_objects(self, name: str) -> tuple[SceneObject, ...]:
        """Perceived objects of the item name's kind."""
        seen = set(self.primitive_to_object.tolist())
        return tuple(
            o
            for o in self.objects
            if o.id in seen and (same_kind(o.label, name) or head_related(name, o.label))
        )


def _spoken(label: str) -> str:
    return label.replace("_", " ")


def _holds(labels: Sequence[str], name: str) -> bool:
    """The scene holds the name's kind: an object of the same kind, or one whose name the item's
    is a compound of or that is a compound of the item's (the relation the decision accepts)."""
    return any(same_kind(label, name) or head_related(name, label) for label in labels)


def foreign_names(
    labels: Sequence[str], encoder, rng: np.random.Generator, count: int, near: float = 0.8
) -> list[str]:
    """Word-bank names of kinds the scene lacks, none a near-synonym of a scene label.

    Near-synonyms (text cosine above `near` to a label: "mug" in a house with cups) are left out:
    whether they count as present depends on a kinds table, not on grounding.
    """
    bank = [n for n in load_wordbank() if n not in STRUCTURE_WORDS]
    scene = sorted(set(labels))
    bank_e = encoder.encode(bank)
    scene_e = encoder.encode(scene)
    bank_e = bank_e / np.linalg.norm(bank_e, axis=1, keepdims=True)
    scene_e = scene_e / np.linalg.norm(scene_e, axis=1, keepdims=True)
    closest = (bank_e @ scene_e.T).max(axis=1)
    pool = [n for n, c in zip(bank, closest, strict=True) if c < near and not _holds(scene, n)]
    picks = rng.choice(len(pool), size=min(count, len(pool)), replace=False)
    return [pool[int(k)] for k in sorted(picks.tolist())]


def _shown_names(label: str) -> set[str]:
    """Names whose evidence a perceived object of this label can carry in the realistic setting:
    its label, the labels a detector confuses it with, its parts' names."""
    from ashita.eval.world import load_catalog

    catalog = load_catalog()
    spec = catalog.objects.get(label)
    return {label, *catalog.confusions.get(label, ()), *(spec.parts if spec else ())}


def _drop_objects(
    prims: PrimitiveSet, prim_to_obj: np.ndarray, removed: set[int]
) -> tuple[PrimitiveSet, np.ndarray]:
    keep = np.flatnonzero(~np.isin(prim_to_obj, sorted(removed)))
    return prims.subset(keep), prim_to_obj[keep]


def world_cases(
    encoder,
    seed: int = 1,
    houses: int = 4,
    settings: Sequence[Setting] = (Setting.GT, Setting.REALISTIC),
    remove_share: float = 0.35,
    tasks_per_house: int = 6,
) -> list[AbsenceCase]:
    """Benchmark houses with a share of step-target kinds removed (see the module docstring)."""
    out = []
    for h in range(houses):
        house_seed = int(np.random.SeedSequence([seed, 11, h]).generate_state(1)[0])
        house = generate_house(house_seed, name=f"absent{h:02d}")
        tasks = make_tasks(house, np.random.default_rng([house_seed, 1]), tasks_per_house)
        rng = np.random.default_rng([house_seed, 3])
        target_labels = sorted({s.target_label for t in tasks for s in t.steps})
        n_remove = max(1, int(round(remove_share * len(target_labels))))
        removed_labels = sorted(rng.choice(target_labels, size=n_remove, replace=False).tolist())
        removed = {
            o.id
            for o in house.objects
            if any(
                same_kind(n, r) or head_related(r, n)
                for n in _shown_names(o.label)
                for r in removed_labels
            )
        }
        # Foreign names are of kinds nothing in the house shows: not a label, nor a name a detector
        # confuses a kept object with, nor a part's name (a stove's "knob", a tv's "screen"), the
        # same names the removal above treats as evidence of a kind.
        shown = sorted(
            {
                _spoken(n)
                for o in house.objects
                if o.id not in removed
                for n in _shown_names(o.label)
            }
        )
        foreign = foreign_names(
            shown + [_spoken(r) for r in removed_labels], encoder, rng, len(tasks)
        )
        hier_tasks = []
        for k, task in enumerate(tasks):
            subs = [
                Subtask(
                    id=step.id,
                    description=step.text,
                    items=(
                        Item(id=f"{step.id}.i0", name=_spoken(step.target_label), role="target"),
                    ),
                )
                for step in task.steps
            ]
            if k < len(foreign):
                sid = f"{task.id}.s{len(task.steps)}"
                subs.append(
                    Subtask(
                        id=sid,
                        description=f"get the {foreign[k]}",
                        items=(Item(id=f"{sid}.i0", name=foreign[k], role="target"),),
                    )
                )
            hier_tasks.append(Task(id=task.id, description=task.text, subtasks=tuple(subs)))
        hierarchy = TaskHierarchy(tasks=tuple(hier_tasks))
        id_name = {item.id: item.name for _, _, item in hierarchy.items()}
        for setting in settings:
            setting = Setting(setting)
            salt = list(Setting).index(setting)
            prims, p2o = perceive(
                house, setting, encoder, np.random.default_rng([house_seed, 2, salt])
            )
            prims, p2o = _drop_objects(prims, p2o, removed)
            perceived = {int(o) for o in p2o.tolist()}
            labels = [o.label for o in house.objects if o.id in perceived]
            present = {item.id: _holds(labels, item.name) for _, _, item in hierarchy.items()}
            ambiguous: tuple[str, ...] = ()
            if setting is Setting.REALISTIC:
                shown = sorted({n for lab in labels for n in _shown_names(lab)})
                ambiguous = tuple(
                    i for i, held in present.items() if not held and _holds(shown, id_name[i])
                )
                present = {i: held for i, held in present.items() if i not in ambiguous}
            out.append(
                AbsenceCase(
                    name=f"{house.name}-{setting.value}",
                    setting=setting.value,
                    primitives=prims,
                    primitive_to_object=p2o,
                    objects=house.objects,
                    hierarchy=hierarchy,
                    present=present,
                    ambiguous=ambiguous,
                )
            )
    return out


def inventory_labels(path: str | os.PathLike) -> list[str]:
    """The object labels of one HM3D inventory file (`{id: [hm3d_id, label]}`), normalised and
    mapped to word-bank names where the bank's synonym map knows them; building parts dropped."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    bank = set(load_wordbank())
    out = []
    for _, value in sorted(doc.items(), key=lambda kv: str(kv[0])):
        label = match_key(str(value[1]))
        label = HM3D_SYNONYMS.get(label, label)
        if label in bank and label not in STRUCTURE_WORDS:
            out.append(label)
    return out


def inventory_cases(
    paths: Sequence[str | os.PathLike],
    encoder,
    seed: int = 1,
    items: int = 16,
    noise: float = 0.0,
) -> list[AbsenceCase]:
    """HM3D inventories as scenes (random layout) with half present, half absent oracle items."""
    inventories = [(Path(p).stem, inventory_labels(p)) for p in paths]
    everything = sorted({lab for _, labels in inventories for lab in labels})
    out = []
    for h, (stem, labels) in enumerate(inventories):
        if len(set(labels)) < items:
            continue
        rng = np.random.default_rng([seed, 13, h])
        n = len(labels)
        centers = np.column_stack(
            [rng.uniform(0, 20, n), rng.uniform(0, 15, n), rng.uniform(0.2, 2.0, n)]
        )
        extents = rng.uniform(0.2, 1.0, (n, 3))
        feats = np.asarray(encoder.encode(labels), dtype=np.float64)
        if noise > 0:
            feats = feats / np.linalg.norm(feats, axis=1, keepdims=True)
            feats = feats + rng.normal(0, noise / np.sqrt(feats.shape[1]), feats.shape)
        feats /= np.linalg.norm(feats, axis=1, keepdims=True)
        prims = PrimitiveSet(
            ids=np.arange(n, dtype=np.int64),
            centers=centers,
            extents=extents,
            features=feats.astype(np.float32),
            encoder=encoder.spec,
            name=f"hm3d-{stem}",
            labels=tuple(labels),
        )
        objects = tuple(
            SceneObject(id=k, label=labels[k], center=tuple(centers[k]), extent=tuple(extents[k]))
            for k in range(n)
        )
        own = sorted(set(labels))
        chosen_present = [own[int(k)] for k in rng.choice(len(own), items // 2, replace=False)]
        others = [lab for lab in everything if not _holds(own, lab)]
        chosen_absent = [
            others[int(k)] for k in rng.choice(len(others), items - items // 2, replace=False)
        ]
        names = chosen_present + chosen_absent
        order = rng.permutation(len(names))
        subs = []
        for k, j in enumerate(order.tolist()):
            sid = f"t{k // 4}.s{k % 4}"
            subs.append(
                (
                    f"t{k // 4}",
                    Subtask(
                        id=sid,
                        description=f"use the {names[j]}",
                        items=(Item(id=f"{sid}.i0", name=names[j], role="target"),),
                    ),
                )
            )
        tasks = []
        for tid in sorted({t for t, _ in subs}, key=lambda t: int(t[1:])):
            tasks.append(
                Task(
                    id=tid,
                    description=f"household task {tid[1:]}",
                    subtasks=tuple(s for t, s in subs if t == tid),
                )
            )
        hierarchy = TaskHierarchy(tasks=tuple(tasks))
        present = {item.id: _holds(own, item.name) for _, _, item in hierarchy.items()}
        out.append(
            AbsenceCase(
                name=prims.name,
                setting="gt" if noise == 0 else "noisy",
                primitives=prims,
                primitive_to_object=np.arange(n, dtype=np.int64),
                objects=objects,
                hierarchy=hierarchy,
                present=present,
            )
        )
    return out


@dataclass(frozen=True)
class AbsenceScores:
    """Counts of the absence measurement; rates are properties (None when undefined)."""

    absent: int
    absent_ungrounded: int
    absent_confident: int
    """Absent items grounded anyway with confidence >= 0.5 (confident nonsense)."""
    present: int
    present_grounded: int
    present_correct: int
    """Present items grounded on an object of their kind."""
    ambiguous: int = 0
    """Items scored as neither (`AbsenceCase.ambiguous`)."""
    present_visible: int = 0
    """Present items whose kind the map's features show (`visible_present`; 0 when not measured)."""
    present_visible_grounded: int = 0

    @property
    def absent_rate(self) -> float | None:
        return None if self.absent == 0 else self.absent_ungrounded / self.absent

    @property
    def present_rate(self) -> float | None:
        return None if self.present == 0 else self.present_grounded / self.present

    @property
    def present_correct_rate(self) -> float | None:
        return None if self.present == 0 else self.present_correct / self.present

    @classmethod
    def combine(cls, scores: Sequence[AbsenceScores]) -> AbsenceScores:
        names = cls.__dataclass_fields__
        return cls(**{n: sum(getattr(s, n) for s in scores) for n in names})

    def to_json(self) -> dict:
        out = {n: getattr(self, n) for n in type(self).__dataclass_fields__}
        out.update(
            absent_rate=self.absent_rate,
            present_rate=self.present_rate,
            present_correct_rate=self.present_correct_rate,
        )
        return out


def score_absence(case: AbsenceCase, predicted: TaskHierarchy) -> AbsenceScores:
    """Score the case's own items (by id) in a grounded hierarchy; added items are ignored."""
    from ashita.eval.metrics import points_in_boxes

    by_id = {item.id: item for _, _, item in predicted.items()}
    counts = dict.fromkeys(AbsenceScores.__dataclass_fields__, 0)
    for item_id, present in sorted(case.present.items()):
        item = by_id[item_id]
        g = item.grounding
        if not present:
            counts["absent"] += 1
            counts["absent_ungrounded"] += g is None
            counts["absent_confident"] += g is not None and g.confidence >= 0.5
            continue
        counts["present"] += 1
        counts["present_grounded"] += g is not None
        if g is not None:
            objs = case.kind_objects(item.name)
            if objs:
                mins = np.stack([o.mins for o in objs])
                maxs = np.stack([o.maxs for o in objs])
                counts["present_correct"] += bool(
                    points_in_boxes(np.asarray(g.center), mins, maxs).any()
                )
    counts["ambiguous"] = len(case.ambiguous)
    return AbsenceScores(**counts)


@dataclass(frozen=True)
class KindCheck:
    """One grounded item compared with the objects its primitives come from (evaluation only: the
    primitives' perceived labels, which the method never reads)."""

    item_id: str
    name: str
    labels: tuple[str, ...]
    """Labels of the grounding's primitives (sorted, spoken form)."""
    confidence: float
    relation: str
    """"same" (a label is of the item's kind: same kind, one a kind of the other, or a compound
    of it), "other" (item and labels have known kinds, none related), "unknown" (a kind the
    tables do not know; names compared through the synonym map only)."""
    map_names: tuple[str, ...] = ()
    """What the map's features say the primitives are (each one's nearest word-bank name), when a
    word bank was given: tells a perception confusion (the map reads the object as the item's
    kind) from a decision error."""

    def mismatch(self, threshold: float = 0.5) -> bool:
        """Grounded on an object of another kind with confidence >= `threshold`."""
        return self.relation == "other" and self.confidence >= threshold


def kind_relation(item: str, label: str) -> str:
    """ "same", "other" or "unknown" (see `KindCheck.relation`), through `ashita.text.kinds`."""
    from ashita.hierarchy.absence import kinds_related, kinds_unrelated

    if kinds_related(item, label):
        return "same"
    return "other" if kinds_unrelated(item, label) else "unknown"


def check_kinds(hierarchy: TaskHierarchy, prims: PrimitiveSet, wordbank=None) -> list[KindCheck]:
    """Every grounded item of `hierarchy` (null task excluded, file order) against the labels of
    its grounding's primitives; `prims` must carry labels."""
    scene_labels = prims.labels
    if scene_labels is None:
        raise ValueError("the kind check needs a scene with labels")
    row_of = prims.index_of()
    bank = None
    out = []
    for _, _, item in hierarchy.without_null_task().items():
        g = item.grounding
        if g is None or not g.primitives:
            continue
        rows = [row_of[p] for p in g.primitives if p in row_of]
        labels = tuple(sorted({_spoken(str(scene_labels[r])) for r in rows}))
        relations = {kind_relation(item.name, lab) for lab in labels}
        relation = (
            "same" if "same" in relations else "unknown" if "unknown" in relations else "other"
        )
        map_names: tuple[str, ...] = ()
        if wordbank is not None and rows:
            if bank is None:
                bank = wordbank.similarities(prims.features)
            best = np.argmax(bank[rows], axis=1)
            map_names = tuple(dict.fromkeys(wordbank.names[int(j)] for j in best))
        out.append(
            KindCheck(
                item_id=item.id,
                name=item.name,
                labels=labels,
                confidence=float(g.confidence),
                relation=relation,
                map_names=map_names,
            )
        )
    return out


def visible_present(case: AbsenceCase, encoder, wordbank, config=None) -> dict[str, bool]:
    """Present item id -> some primitive of an object of its kind *reads* as its kind by the
    decision's own test (`absence.is_there`: a nearest name of its kind, or its name within the
    margin of the best). A present item that is not visible cannot be kept by any decision that
    trusts the map's features: its objects look like something else (a plant whose features mix
    in "vase" more than "plant"). Evaluation only (it reads which primitives belong to which object)."""
    from ashita.data import Grounding
    from ashita.hierarchy.absence import AbsenceConfig, collect_evidence, is_there

    config = config or AbsenceConfig()
    prims = case.primitives
    by_id = {item.id: item for _, _, item in case.hierarchy.items()}
    items, groundings, owner = [], {}, {}
    for item_id, held in sorted(case.present.items()):
        if not held:
            continue
        objs = {o.id for o in case.kind_objects(by_id[item_id].name)}
        for row in np.flatnonzero(np.isin(case.primitive_to_object, sorted(objs))).tolist():
            probe = f"{item_id}@{row}"
            items.append(Item(id=probe, name=by_id[item_id].name))
            groundings[probe] = Grounding(
                center=tuple(float(v) for v in prims.centers[row]),
                extent=tuple(float(v) for v in prims.extents[row]),
                radius=1.0,
                confidence=1.0,
                primitives=(int(prims.ids[row]),),
            )
            owner[probe] = item_id
    out = {item_id: False for item_id, held in case.present.items() if held}
    if not items:
        return out
    probes = TaskHierarchy(
        tasks=(
            Task(
                id="probe",
                description="probe",
                subtasks=(Subtask(id="probe.s0", description="probe", items=tuple(items)),),
            ),
        )
    )
    evidence = collect_evidence(
        probes, groundings, prims, encoder, wordbank, replace(config, alternatives=0)
    )
    for probe, ev in evidence.items():
        out[owner[probe]] |= is_there(ev, config)
    return out
