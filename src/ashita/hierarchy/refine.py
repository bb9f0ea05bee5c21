"""Hierarchy refinement (docs/method.md, section 5): word generator, LLM item scores, new subtasks.

Also the LLM-driven hierarchy construction: the initial hierarchy from task texts, and the items of
item-less subtasks in grounding mode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from ashita import checks
from ashita.backends.llm import LLM
from ashita.backends.llm import questions as ask_llm
from ashita.data import Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.hierarchy.wordbank import WordBank
from ashita.text.vocab import STRUCTURE_WORDS


@dataclass(frozen=True)
class RefineConfig:
    """Settings of hierarchy refinement."""

    item_threshold: float = 0.8
    """r_s: a suggestion scoring above this for a subtask joins it."""
    task_threshold: float = 0.8
    """r_t: a leftover suggestion scoring above this for a task is offered for new subtasks."""
    words_per_primitive: int = 1
    """Word-bank names suggested per pruned primitive (the most similar first)."""
    max_suggestions: int = 8
    """At most this many suggestions per subtask, the most similar first."""
    new_subtasks: bool = True
    """Ask for new subtasks (False in grounding mode: only items of given subtasks are refined)."""
    substitutes: bool = True
    """Offer an in-scene substitute for an absent item (no mug, but a cup) when the LLM scores it
    above r_s for the subtask."""
    substitute_similarity: float = 0.6
    """Least text cosine between an absent item's name and a substitute's."""
    far_subtask_distance: float = 4.0
    """Metres (floor plane). A subtask whose grounded items all lie farther than this from every
    grounded item of the task's other subtasks is left out, when at least two of the task's
    grounded subtasks are not far: the task takes place elsewhere, so the step either acts on the
    wrong instance or does not belong to the task in this scene (`far_subtasks`). 0 keeps every
    subtask. Task-analysis mode only: given steps are never left out."""

    def __post_init__(self) -> None:
        checks.unit_interval("item_threshold", self.item_threshold)
        checks.unit_interval("task_threshold", self.task_threshold)
        checks.integer("words_per_primitive", self.words_per_primitive, 1, 1000)
        checks.integer("max_suggestions", self.max_suggestions, 0, 10_000)
        checks.unit_interval("substitute_similarity", self.substitute_similarity)
        checks.finite("far_subtask_distance", self.far_subtask_distance, low=0.0)


@dataclass(frozen=True)
class Refinement:
    """What one refinement added."""

    hierarchy: TaskHierarchy
    added_items: tuple[tuple[str, str], ...]  # (subtask id, item name)
    added_subtasks: tuple[tuple[str, str, tuple[str, ...]], ...]  # (task id, description, items)
    suggestions: dict[str, tuple[str, ...]]  # subtask id -> suggested names
    removed_subtasks: tuple[tuple[str, str, float], ...] = ()
    """(subtask id, description, metres to the task's nearest other grounded subtask): left out as
    grounded far from the rest of their task (`far_subtasks`)."""

    @property
    def changed(self) -> bool:
        return bool(self.added_items or self.added_subtasks or self.removed_subtasks)


def far_subtasks(grounded: TaskHierarchy, distance: float) -> dict[str, float]:
    """Subtasks of `grounded` that lie far from the rest of their task: subtask id -> the distance
    (metres, floor plane) from its grounded items to the nearest grounded item of another subtask.

    A task's steps happen in one place (a room, a corner of it); a step grounded more than
    `distance` from all the others acts on an instance elsewhere in the house (a cup in the kitchen
    for a bathroom routine) or is not part of the task in this scene. Steps are judged only when at
    least two of the task's grounded subtasks are not far, so that "the rest of the task" is itself
    a place: a task whose steps are all spread out ("switch every light off") keeps them. Subtasks
    without grounded items are never judged. Empty when `distance` is 0.
    """
    far: dict[str, float] = {}
    if distance <= 0:
        return far
    for task in grounded.tasks:
        points = [
            np.array([i.grounding.center[:2] for i in sub.items if i.grounding is not None])
            for sub in task.subtasks
        ]
        placed = [k for k, p in enumerate(points) if len(p)]
        if len(placed) < 3:
            continue
        nearest = {}
        for k in placed:
            others = np.concatenate([points[j] for j in placed if j != k])
            gaps = np.linalg.norm(points[k][:, None, :] - others[None, :, :], axis=-1)
            nearest[k] = float(gaps.min())
        if sum(d <= distance for d in nearest.values()) < 2:
            continue
        far.update((task.subtasks[k].id, round(d, 3)) for k, d in nearest.items() if d > distance)
    return far


def leave_out_far_subtasks(
    refinement: Refinement, grounded: TaskHierarchy, config: RefineConfig
) -> Refinement:
    """`refinement` without the subtasks `far_subtasks` finds in `grounded` (its hierarchy's
    subtasks keep their ids, so the grounded ones are found by id)."""
    far = far_subtasks(grounded, config.far_subtask_distance)
    if not far:
        return refinement
    tasks = []
    removed: list[tuple[str, str, float]] = []
    for task in refinement.hierarchy.tasks:
        kept = tuple(s for s in task.subtasks if s.id not in far)
        removed.extend((s.id, s.description, far[s.id]) for s in task.subtasks if s.id in far)
        tasks.append(replace(task, subtasks=kept))
    return replace(
        refinement,
        hierarchy=TaskHierarchy(tasks=tuple(tasks)),
        removed_subtasks=refinement.removed_subtasks + tuple(removed),
    )


def suggest_items(
    pruned_by_subtask: dict[str, tuple[int, ...]],
    prims: PrimitiveSet,
    wordbank: WordBank,
    hierarchy: TaskHierarchy,
    config: RefineConfig,
) -> dict[str, tuple[str, ...]]:
    """Word generator: per subtask, word-bank names of the primitives it lost in top-down pruning."""
    row_of = prims.index_of()
    existing = {sub.id: {i.name.lower() for i in sub.items} for _, sub in hierarchy.subtasks()}
    suggestions: dict[str, tuple[str, ...]] = {}
    for subtask_id, primitive_ids in pruned_by_subtask.items():
        if subtask_id not in existing or not primitive_ids:
            continue
        rows = np.asarray([row_of[p] for p in primitive_ids], dtype=np.int64)
        best: dict[str, float] = {}
        for candidates in wordbank.nearest(prims.features[rows], config.words_per_primitive):
            for name, sim in candidates:
                if name.lower() in existing[subtask_id] or name.lower() in STRUCTURE_WORDS:
                    continue
                best[name] = max(best.get(name, -1.0), sim)
        ranked = sorted(best, key=lambda n: (-best[n], n))[: config.max_suggestions]
        if ranked:
            suggestions[subtask_id] = tuple(ranked)
    return suggestions


def refine_hierarchy(
    hierarchy: TaskHierarchy,
    suggestions: dict[str, tuple[str, ...]],
    llm: LLM,
    config: RefineConfig,
) -> Refinement:
    """Add suggested items that the LLM scores above r_s; with the rest, new subtasks above r_t."""
    added_items: list[tuple[str, str]] = []
    added_subtasks: list[tuple[str, str, tuple[str, ...]]] = []
    tasks = []
    for task in hierarchy.tasks:
        leftovers: list[str] = []
        subtasks = []
        for sub in task.subtasks:
            names = tuple(n for n in suggestions.get(sub.id, ()) if not _kind_held(n, sub.items))
            scores = ask_llm.score_items(llm, names, sub.description) if names else {}
            accepted = [n for n in names if scores.get(n, 0.0) > config.item_threshold]
            leftovers.extend(n for n in names if n not in accepted and n not in leftovers)
            items = list(sub.items)
            for name in accepted:
                items.append(Item(id=_next_id(sub.id, "i", [i.id for i in items]), name=name))
                added_items.append((sub.id, name))
            subtasks.append(replace(sub, items=tuple(items)))
        if config.new_subtasks and leftovers:
            task_scores = ask_llm.score_items(llm, leftovers, task.description)
            offered = [n for n in leftovers if task_scores.get(n, 0.0) > config.task_threshold]
            if offered:
                steps = ask_llm.new_subtasks(
                    llm, task.description, [s.description for s in subtasks], offered
                )
                for step in steps:
                    if not step["items"]:
                        continue
                    sub_id = _next_id(task.id, "s", [s.id for s in subtasks])
                    new_items = tuple(
                        Item(id=f"{sub_id}.i{k}", name=name) for k, name in enumerate(step["items"])
                    )
                    subtasks.append(
                        Subtask(id=sub_id, description=step["description"], items=new_items)
                    )
                    added_subtasks.append((task.id, step["description"], tuple(step["items"])))
        tasks.append(replace(task, subtasks=tuple(subtasks)))
    return Refinement(
        hierarchy=TaskHierarchy(tasks=tuple(tasks)),
        added_items=tuple(added_items),
        added_subtasks=tuple(added_subtasks),
        suggestions=suggestions,
    )


def _kind_held(name: str, items: Sequence[Item]) -> bool:
    """Whether an item of `items` already is a `name` ("chair" for a subtask with a "dining chair",
    "lamp" with a "ceiling lamp"): a suggestion that names what the subtask holds adds nothing."""
    from ashita.text.kinds import is_a, kind_of

    kind = kind_of(name)
    return kind is not None and any(kind_of(i.name) == kind or is_a(i.name, kind) for i in items)


def initial_hierarchy(
    task_texts: Sequence[str], llm: LLM, scene_objects: Sequence[str] | None = None
) -> TaskHierarchy:
    """The initial hierarchy: the LLM's concise breakdown of each task (docs/method.md, section 5, step 5).

    `scene_objects`: names of what the scene holds (e.g. `scene_vocabulary`), offered to the LLM.
    Items carry the answer's roles (target / support) when the data model has them.
    """
    tasks = []
    for t, text in enumerate(task_texts):
        task_id = f"t{t}"
        subtasks = []
        steps = ask_llm.initial_hierarchy(llm, text, scene_objects=scene_objects)
        for s, step in enumerate(steps):
            sub_id = f"{task_id}.s{s}"
            roles = step.get("roles") or [None] * len(step["items"])
            items = tuple(
                _item(f"{sub_id}.i{k}", name, role)
                for k, (name, role) in enumerate(zip(step["items"], roles, strict=True))
            )
            subtasks.append(Subtask(id=sub_id, description=step["description"], items=items))
        tasks.append(Task(id=task_id, description=text, subtasks=tuple(subtasks)))
    return TaskHierarchy(tasks=tuple(tasks))


def scene_vocabulary(prims: PrimitiveSet, wordbank: WordBank) -> tuple[str, ...]:
    """Names of what the scene holds, as the method sees it: each primitive's nearest word-bank
    name (structure words left out), unique, sorted."""
    if len(prims) == 0:
        return ()
    names = {best[0][0] for best in wordbank.nearest(prims.features, 1) if best}
    return tuple(sorted(n for n in names if n.lower() not in STRUCTURE_WORDS))


_ITEM_HAS_ROLE = "role" in {f.name for f in fields(Item)}


def _item(item_id: str, name: str, role: str | None) -> Item:
    if _ITEM_HAS_ROLE and role is not None:
        return Item(id=item_id, name=name, role=role)  # type: ignore[call-arg]
    return Item(id=item_id, name=name)


def complete_items(hierarchy: TaskHierarchy, llm: LLM, items_per_subtask: int = 1) -> TaskHierarchy:
    """Grounding mode: give every item-less subtask the LLM's main item(s) for it."""
    tasks = []
    for task in hierarchy.tasks:
        subtasks = []
        for sub in task.subtasks:
            if not sub.items:
                names = ask_llm.items_for_subtask(llm, task.description, sub.description)[
                    :items_per_subtask
                ]
                sub = replace(
                    sub, items=tuple(Item(id=f"{sub.id}.i{k}", name=n) for k, n in enumerate(names))
                )
            subtasks.append(sub)
        tasks.append(replace(task, subtasks=tuple(subtasks)))
    return TaskHierarchy(tasks=tuple(tasks))


def _next_id(parent_id: str, kind: str, taken: Sequence[str]) -> str:
    taken_set = set(taken)
    k = 0
    while f"{parent_id}.{kind}{k}" in taken_set:
        k += 1
    return f"{parent_id}.{kind}{k}"


def offer_substitutes(
    refinement: Refinement,
    absent: dict,
    prims: PrimitiveSet,
    encoder,
    wordbank: WordBank,
    llm: LLM,
    config: RefineConfig,
) -> Refinement:
    """Add, for each absent item, an in-scene substitute the LLM accepts for its subtask; the absent
    item records it (`Absence.substitute`) and hands it its role."""
    from ashita.hierarchy.absence import substitute_for

    if not config.substitutes or not absent:
        return refinement
    added = list(refinement.added_items)
    tasks = []
    for task in refinement.hierarchy.tasks:
        subtasks = []
        for sub in task.subtasks:
            items = list(sub.items)
            for k, item in enumerate(sub.items):
                if item.id not in absent or (item.absent and item.absent.substitute):
                    continue
                names = {i.name.lower() for i in items}
                name = substitute_for(
                    item.name, prims, encoder, wordbank, names, config.substitute_similarity
                )
                if name is None:
                    continue
                score = ask_llm.score_items(llm, [name], sub.description).get(name, 0.0)
                if score <= config.item_threshold:
                    continue
                record = replace(absent[item.id], substitute=name)
                items[k] = replace(item, absent=record, role=None)
                items.append(
                    Item(
                        id=_next_id(sub.id, "i", [i.id for i in items]),
                        name=name,
                        role=item.role,
                    )
                )
                added.append((sub.id, name))
            subtasks.append(replace(sub, items=tuple(items)))
        tasks.append(replace(task, subtasks=tuple(subtasks)))
    return replace(
        refinement, hierarchy=TaskHierarchy(tasks=tuple(tasks)), added_items=tuple(added)
    )
