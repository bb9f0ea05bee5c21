"""Baselines of the benchmark (docs/metrics.md): an LLM over a labelled scene, and nearest embedding.

- "flat scene graph + LLM" (the paper's Hydra + GPT): the LLM gets a flat object map, one labelled
  object with a position per line, and answers subtasks with the ids of the objects they need
  (`questions.ground_objects`). No mapping system runs here, so the object map is built from the
  case's perceived primitives the way a closed-set mapper would fuse them: every primitive is labelled
  with its nearest word-bank name, and primitives with the same label whose boxes overlap or lie
  within `merge_distance` (0.3 m) of each other are one object (connected components), with the union
  box. Primitives labelled with structure (wall, floor, door, ...) stay out of the object list, as
  Hydra keeps structure out of its object layer.
- "primitives + LLM": the same question over the primitives themselves, each labelled by its nearest
  word-bank name (structure left out likewise).
- "nearest embedding": items as the method gets them (from the LLM), each grounded on the primitive
  whose feature is most similar to the item's text; nothing else.

Grounding mode (tasks and subtasks given): the LLM is asked per given subtask (the paper's baseline
has GPT identify the node of each subtask); of the answered subtasks, the one whose text is most
similar to the given subtask (encoder cosine) supplies the target, its first object ("the main object
first", as the prompt asks). `GroundingQuestion.PER_TASK` asks once per task instead and maps every
given subtask to the most similar answered subtask.

Every baseline returns a grounded `TaskHierarchy` that the metrics score like the method's output:
items grounded on the boxes of the objects (or primitives) chosen, subtasks and tasks on the union
box of their items. Radius is the norm of the box dimensions at every level (the method's
nearest-neighbour radius of subtasks and tasks plays no role in scoring).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any

import numpy as np

from ashita.backends.embedding import TextEncoder, normalise_rows
from ashita.backends.llm import LLM
from ashita.backends.llm import questions as ask_llm
from ashita.data import Grounding, Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.eval.cases import BenchmarkCase, grounding_query, task_texts
from ashita.hierarchy.refine import complete_items, initial_hierarchy
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode
from ashita.text.vocab import STRUCTURE_WORDS


@dataclass(frozen=True)
class MapObject:
    """One object of a flat object map: a label, a union box and the primitives it fuses."""

    id: int
    label: str
    center: tuple[float, ...]
    extent: tuple[float, ...]
    primitives: tuple[int, ...]
    confidence: float
    """Mean cosine similarity between the members' features and the label's embedding."""

    def grounding(self, confidence: float | None = None) -> Grounding:
        return Grounding(
            center=self.center,
            extent=self.extent,
            radius=float(np.linalg.norm(self.extent)),
            confidence=self.confidence if confidence is None else confidence,
            primitives=self.primitives,
        )

    def to_prompt(self) -> dict[str, Any]:
        return {"id": self.id, "label": self.label, "center": list(self.center)}


class GroundingQuestion(str, Enum):
    """How an LLM baseline is asked in grounding mode."""

    PER_SUBTASK = "per-subtask"
    """One `ground_objects` question per given subtask (the paper: GPT identifies each subtask's node)."""
    PER_TASK = "per-task"
    """One question per task; every given subtask maps to the most similar answered subtask."""


@dataclass(frozen=True)
class ObjectMapConfig:
    """How primitives become the labelled objects an LLM baseline sees."""

    merge: bool = True
    """Fuse same-label primitives into objects (flat scene graph); False: one object per primitive."""
    merge_distance: float = 0.3
    """Same-label primitives whose boxes are at most this far apart (metres) are one object."""
    drop_structure: bool = True
    """Leave primitives labelled with structure words (wall, floor, door, ...) out of the list."""


@dataclass(frozen=True)
class LLMBaselineConfig:
    """Settings of the LLM-over-a-labelled-scene baselines."""

    objects: ObjectMapConfig = ObjectMapConfig()
    """How the object list is built."""
    grounding_question: GroundingQuestion = GroundingQuestion.PER_SUBTASK
    """How grounding mode asks the LLM."""

    def to_json(self) -> dict[str, Any]:
        return {
            "objects": asdict(self.objects),
            "grounding_question": self.grounding_question.value,
        }


# --------------------------------------------------------------------------------------------------
# Object maps


def label_primitives(prims: PrimitiveSet, wordbank: WordBank) -> tuple[list[str], np.ndarray]:
    """Nearest word-bank name of every primitive and its cosine similarity, (N,) each."""
    nearest = wordbank.nearest(prims.features, 1)
    return [row[0][0] for row in nearest], np.array([row[0][1] for row in nearest])


def box_gaps(mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """(N, N) Euclidean distance between axis-aligned boxes, 0 where they touch or overlap."""
    per_axis = np.maximum(
        0.0, np.maximum(mins[:, None] - maxs[None], mins[None] - maxs[:, None])
    )  # (N, N, 3)
    return np.linalg.norm(per_axis, axis=2)


def object_map(
    prims: PrimitiveSet, wordbank: WordBank, config: ObjectMapConfig = ObjectMapConfig()
) -> list[MapObject]:
    """The labelled objects of a scene (see the module docstring); ids 0.. in primitive order."""
    from scipy.sparse.csgraph import connected_components

    labels, sims = label_primitives(prims, wordbank)
    rows = np.array(
        [
            k
            for k, label in enumerate(labels)
            if not (config.drop_structure and label.lower() in STRUCTURE_WORDS)
        ],
        dtype=np.int64,
    )
    if rows.size == 0:
        return []
    kept_labels = np.array([labels[k] for k in rows], dtype=object)
    if config.merge:
        mins, maxs = prims.mins[rows], prims.maxs[rows]
        same = kept_labels[:, None] == kept_labels[None]
        adjacency = same & (box_gaps(mins, maxs) <= config.merge_distance)
        _, component = connected_components(adjacency, directed=False)
    else:
        component = np.arange(rows.size)
    # Number objects by their first primitive so that ids do not depend on scipy's labelling.
    first_row: dict[int, int] = {}
    for k, comp in enumerate(component.tolist()):
        first_row.setdefault(comp, k)
    objects = []
    for new_id, comp in enumerate(sorted(first_row, key=first_row.__getitem__)):
        members = rows[component == comp]
        lo, hi = prims.mins[members].min(axis=0), prims.maxs[members].max(axis=0)
        objects.append(
            MapObject(
                id=new_id if config.merge else int(prims.ids[members[0]]),
                label=labels[int(members[0])],
                center=tuple(float(v) for v in (lo + hi) / 2),
                extent=tuple(float(v) for v in hi - lo),
                primitives=tuple(int(p) for p in prims.ids[members]),
                confidence=float(sims[members].mean()),
            )
        )
    return objects


# --------------------------------------------------------------------------------------------------
# LLM over labelled objects


def _union(groundings: Sequence[Grounding]) -> Grounding | None:
    if not groundings:
        return None
    centers = np.array([g.center for g in groundings])
    extents = np.array([g.extent for g in groundings])
    lo, hi = (centers - extents / 2).min(axis=0), (centers + extents / 2).max(axis=0)
    extent = hi - lo
    primitives = tuple(dict.fromkeys(p for g in groundings for p in g.primitives))
    return Grounding(
        center=tuple(float(v) for v in (lo + hi) / 2),
        extent=tuple(float(v) for v in extent),
        radius=float(np.linalg.norm(extent)),
        confidence=max(g.confidence for g in groundings),
        primitives=primitives,
    )


def _subtask(sub_id: str, description: str, objects: Sequence[MapObject]) -> Subtask:
    items = tuple(
        Item(id=f"{sub_id}.i{k}", name=obj.label, grounding=obj.grounding())
        for k, obj in enumerate(objects)
    )
    return Subtask(
        id=sub_id,
        description=description,
        items=items,
        grounding=_union([i.grounding for i in items if i.grounding is not None]),
    )


def _task(task_id: str, text: str, subtasks: Sequence[Subtask]) -> Task:
    return Task(
        id=task_id,
        description=text,
        subtasks=tuple(subtasks),
        grounding=_union([s.grounding for s in subtasks if s.grounding is not None]),
    )


def _best_text(encoder: TextEncoder, query: str, candidates: Sequence[str]) -> int:
    """Index of the candidate text most similar to `query` (encoder cosine; first on ties)."""
    emb = normalise_rows(np.asarray(encoder.encode([query, *candidates]), dtype=np.float64))
    return int(np.argmax(emb[1:] @ emb[0]))


def llm_over_objects(
    case: BenchmarkCase,
    llm: LLM,
    encoder: TextEncoder,
    mode: Mode,
    objects: Sequence[MapObject],
    config: LLMBaselineConfig,
) -> TaskHierarchy:
    """Ask the LLM to break tasks into subtasks grounded on `objects` (both modes)."""
    by_id = {obj.id: obj for obj in objects}
    prompt_objects = [obj.to_prompt() for obj in objects]

    def answer(text: str) -> list[dict]:
        return ask_llm.ground_objects(llm, text, prompt_objects) if prompt_objects else []

    tasks = []
    if mode is Mode.TASK_ANALYSIS:
        for task_id, text in task_texts(case):
            subtasks = [
                _subtask(
                    f"{task_id}.s{k}", step["description"], [by_id[i] for i in step["object_ids"]]
                )
                for k, step in enumerate(answer(text))
            ]
            tasks.append(_task(task_id, text, subtasks))
        return TaskHierarchy(tasks=tuple(tasks))
    given = grounding_query(case).hierarchy
    for task in given.tasks:
        per_task = (
            answer(task.description)
            if config.grounding_question is GroundingQuestion.PER_TASK
            else None
        )
        subtasks = []
        for sub in task.subtasks:
            steps = per_task if per_task is not None else answer(sub.description)
            chosen: list[MapObject] = []
            if steps:
                best = _best_text(encoder, sub.description, [s["description"] for s in steps])
                chosen = [by_id[steps[best]["object_ids"][0]]]  # the main object, one per subtask
            subtasks.append(_subtask(sub.id, sub.description, chosen))
        tasks.append(_task(task.id, task.description, subtasks))
    return TaskHierarchy(tasks=tuple(tasks))


@dataclass(frozen=True)
class FlatSceneGraphLLM:
    """Baseline "flat scene graph + LLM": fused, labelled objects with positions, asked of the LLM."""

    config: LLMBaselineConfig = LLMBaselineConfig()

    def __call__(
        self, case: BenchmarkCase, llm: LLM, encoder: TextEncoder, mode: Mode
    ) -> TaskHierarchy:
        objects = object_map(case.primitives, WordBank.build(encoder), self.config.objects)
        return llm_over_objects(case, llm, encoder, mode, objects, self.config)


@dataclass(frozen=True)
class PrimitivesLLM:
    """Baseline "primitives + LLM": every primitive labelled by the word bank, asked of the LLM."""

    config: LLMBaselineConfig = LLMBaselineConfig(objects=ObjectMapConfig(merge=False))

    def __call__(
        self, case: BenchmarkCase, llm: LLM, encoder: TextEncoder, mode: Mode
    ) -> TaskHierarchy:
        objects = object_map(case.primitives, WordBank.build(encoder), self.config.objects)
        return llm_over_objects(case, llm, encoder, mode, objects, self.config)


# --------------------------------------------------------------------------------------------------
# Nearest embedding


def nearest_primitive_groundings(
    prims: PrimitiveSet, names: Sequence[str], encoder: TextEncoder
) -> list[Grounding]:
    """For each name, the grounding on the primitive of highest feature-text cosine (first on ties)."""
    if not names:
        return []
    text = normalise_rows(np.asarray(encoder.encode(list(names)), dtype=np.float64))
    sims = text @ prims.unit_features().T  # (names, N)
    best = np.argmax(sims, axis=1)
    return [
        Grounding(
            center=tuple(float(v) for v in prims.centers[row]),
            extent=tuple(float(v) for v in prims.extents[row]),
            radius=float(np.linalg.norm(prims.extents[row])),
            confidence=float(sims[k, row]),
            primitives=(int(prims.ids[row]),),
        )
        for k, row in enumerate(best.tolist())
    ]


def rename_tasks(hierarchy: TaskHierarchy, task_ids: Sequence[str]) -> TaskHierarchy:
    """Give the k-th task the id `task_ids[k]`, its subtasks and items prefixed to match."""
    if len(task_ids) != len(hierarchy.tasks):
        raise ValueError(f"{len(task_ids)} ids for {len(hierarchy.tasks)} tasks")
    tasks = []
    for task, new_id in zip(hierarchy.tasks, task_ids, strict=True):
        subtasks = []
        for s, sub in enumerate(task.subtasks):
            sub_id = f"{new_id}.s{s}"
            items = tuple(
                Item(id=f"{sub_id}.i{k}", name=item.name, grounding=item.grounding)
                for k, item in enumerate(sub.items)
            )
            subtasks.append(
                Subtask(
                    id=sub_id, description=sub.description, items=items, grounding=sub.grounding
                )
            )
        tasks.append(
            Task(
                id=new_id,
                description=task.description,
                subtasks=tuple(subtasks),
                grounding=task.grounding,
            )
        )
    return TaskHierarchy(tasks=tuple(tasks))


def case_initial_hierarchy(
    case: BenchmarkCase, llm: LLM, scene_objects: Sequence[str] | None = None
) -> TaskHierarchy:
    """The LLM's initial hierarchy of the case's task texts, with the case's task ids."""
    pairs = task_texts(case)
    texts = [text for _, text in pairs]
    return rename_tasks(initial_hierarchy(texts, llm, scene_objects), [i for i, _ in pairs])


@dataclass(frozen=True)
class NearestEmbedding:
    """Baseline "nearest embedding": each item on the primitive most similar to its text."""

    def __call__(
        self, case: BenchmarkCase, llm: LLM, encoder: TextEncoder, mode: Mode
    ) -> TaskHierarchy:
        if mode is Mode.GROUNDING:
            hierarchy = complete_items(grounding_query(case).hierarchy, llm)
        else:
            hierarchy = case_initial_hierarchy(case, llm)
        triples = hierarchy.items()
        groundings = nearest_primitive_groundings(
            case.primitives, [item.name for _, _, item in triples], encoder
        )
        grounding_of = {item.id: g for (_, _, item), g in zip(triples, groundings, strict=True)}
        tasks = []
        for task in hierarchy.tasks:
            subtasks = []
            for sub in task.subtasks:
                items = tuple(
                    Item(id=i.id, name=i.name, grounding=grounding_of[i.id]) for i in sub.items
                )
                subtasks.append(
                    Subtask(
                        id=sub.id,
                        description=sub.description,
                        items=items,
                        grounding=_union([i.grounding for i in items if i.grounding is not None]),
                    )
                )
            tasks.append(
                Task(
                    id=task.id,
                    description=task.description,
                    subtasks=tuple(subtasks),
                    grounding=_union([s.grounding for s in subtasks if s.grounding is not None]),
                )
            )
        return TaskHierarchy(tasks=tuple(tasks))
