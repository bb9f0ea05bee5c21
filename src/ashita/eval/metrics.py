"""Evaluation metrics (docs/metrics.md): grounding (s-acc, t-acc) and task analysis (s-rec, s-prec, t-acc).

Both take plain data: a predicted (grounded) `TaskHierarchy`, the reference tasks and the
ground-truth objects, and return frozen dataclasses of counts; the rates are properties computed from
the counts, so scores of several cases combine by summing counts (`combine`), i.e. micro-averaged
over steps and tasks as in the paper. A rate whose denominator is zero is None (undefined), never 0.

Grounding (tasks and subtasks given, one target object per subtask):
  - a step is *correct* when the centre of its predicted subtask's `target` box (the grounding of the
    subtask's most confident grounded item) lies inside the target object's ground-truth box
    (closed box, 1e-9 m tolerance);
  - a step without a predicted subtask, or whose subtask has no target, is wrong (`unpredicted`);
  - a step whose target was never perceived (realistic setting) is scored like any other; the count
    is reported as `unperceived`;
  - s-acc = correct / steps; t-acc = tasks whose steps are all correct / tasks; s-acc is also given
    on the steps whose target has a twin in another room and on the others.

Task analysis (only the task texts given):
  - an estimated subtask *grounds to* the set of objects that contain the centres of its grounded
    items; a centre inside several boxes (a cup inside a cabinet, a cushion on a couch) maps to the
    one among them that overlaps the grounding's own box most (intersection over union; ties: the
    smallest box), a centre inside none maps to nothing;
  - it is *correct* when that set equals the object set of a reference step of the same task (the
    step's one target) that no earlier estimated subtask of the task has claimed; each reference step
    is matched at most once, in the order of the estimated subtasks. A further subtask grounding to an
    already claimed step's set is *incorrect* (counted in `duplicates`); so is a subtask with no
    grounded item, whose set is empty (counted in `ungrounded`);
  - a reference step that no estimated subtask claimed is *missed*;
  - s-rec = C / (C + M), s-prec = C / (C + I);
  - t-acc = share of reference tasks that have at least one estimated subtask and no incorrect one.
    A task with no estimated subtasks (or no predicted task at all) is a failure: a method that
    produces nothing must not score.
  - Predicted tasks are matched to reference tasks by id, else by identical text (case and surrounding
    blanks ignored); the null task and predicted tasks matching no reference are ignored.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.data.hierarchy import NULL_TASK_ID, Subtask, Task, TaskHierarchy
from ashita.eval.world import NO_OBJECT, SceneObject, TaskCase
from ashita.eval.world_relational import NON_RELATIONAL_KINDS

_EPS = 1e-9


def _rate(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def object_boxes(objects: Sequence[SceneObject]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (M,), mins (M, 3), maxs (M, 3)) of the objects' boxes."""
    ids = np.array([o.id for o in objects], dtype=np.int64)
    centers = np.array([o.center for o in objects], dtype=np.float64).reshape(-1, 3)
    extents = np.array([o.extent for o in objects], dtype=np.float64).reshape(-1, 3)
    return ids, centers - extents / 2, centers + extents / 2


def points_in_boxes(points: np.ndarray, mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """(K, M) bool: point k lies inside (closed) box m."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 1, 3)
    return np.all((points >= mins[None] - _EPS) & (points <= maxs[None] + _EPS), axis=2)


def containing_objects(
    points: np.ndarray, objects: Sequence[SceneObject], extents: np.ndarray | None = None
) -> np.ndarray:
    """(K,) id of the object box holding each point, -1 where none does.

    Among several boxes holding a point, the one whose box overlaps the point's own box (`extents`,
    centred on the point) most, by intersection over union; without `extents`, or where the
    overlaps tie, the smallest box. A couch grounding whose centre falls inside a cushion lying on
    the couch is the couch; a cup grounding inside a cabinet is the cup.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(objects) == 0 or len(points) == 0:
        return np.full(len(points), NO_OBJECT, dtype=np.int64)
    ids, mins, maxs = object_boxes(objects)
    inside = points_in_boxes(points, mins, maxs)
    volume = np.prod(maxs - mins, axis=1)
    ranked = np.where(inside, volume[None], np.inf)
    if extents is not None:
        half = np.abs(np.asarray(extents, dtype=np.float64).reshape(-1, 1, 3)) / 2
        lo, hi = points[:, None] - half, points[:, None] + half
        overlap = np.prod(
            np.clip(np.minimum(hi, maxs[None]) - np.maximum(lo, mins[None]), 0.0, None), axis=2
        )
        own = np.prod(2 * half, axis=2)
        iou = overlap / np.maximum(own + volume[None] - overlap, 1e-12)
        top = np.where(inside, iou, -1.0).max(axis=1, keepdims=True)
        ranked = np.where(inside & (iou >= top - 1e-9), ranked, np.inf)
    best = np.argmin(ranked, axis=1)
    return np.where(inside.any(axis=1), ids[best], NO_OBJECT)


# --------------------------------------------------------------------------------------------------
# Grounding


@dataclass(frozen=True)
class StepOutcome:
    step_id: str
    task_id: str
    target_object_id: int
    has_twin: bool
    predicted: bool
    """A subtask with a target box was predicted for this step."""
    correct: bool
    target_perceived: bool
    predicted_center: tuple[float, ...] | None = None
    relational: bool = False
    """The step's text picks its target by a relation, a back-reference or "the other"
    (`eval.world_relational`)."""


@dataclass(frozen=True)
class GroundingScores:
    """Counts of grounding evaluation; rates are properties (None when undefined)."""

    steps: int
    correct: int
    tasks: int
    tasks_correct: int
    twin_steps: int
    twin_correct: int
    unique_steps: int
    unique_correct: int
    unpredicted: int
    """Steps with no predicted subtask or no target box (counted wrong)."""
    unperceived: int
    """Steps whose target object has no primitive (counted like any other step)."""
    relational_steps: int = 0
    """Steps of relational tasks whose text picks the target by a relation or a reference back."""
    relational_correct: int = 0
    outcomes: tuple[StepOutcome, ...] = ()

    @property
    def s_acc(self) -> float | None:
        return _rate(self.correct, self.steps)

    @property
    def t_acc(self) -> float | None:
        return _rate(self.tasks_correct, self.tasks)

    @property
    def s_acc_twin(self) -> float | None:
        return _rate(self.twin_correct, self.twin_steps)

    @property
    def s_acc_unique(self) -> float | None:
        return _rate(self.unique_correct, self.unique_steps)

    @property
    def s_acc_relational(self) -> float | None:
        return _rate(self.relational_correct, self.relational_steps)

    @classmethod
    def combine(cls, scores: Iterable[GroundingScores]) -> GroundingScores:
        """Sum the counts of several cases (micro average)."""
        scores = list(scores)
        counts = {name: sum(getattr(s, name) for s in scores) for name in _counts(cls)}
        return cls(**counts, outcomes=tuple(o for s in scores for o in s.outcomes))

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            name: getattr(self, name)
            for name in (
                *_counts(type(self)),
                "s_acc",
                "t_acc",
                "s_acc_twin",
                "s_acc_unique",
                "s_acc_relational",
            )
        }
        return out


def score_grounding(
    predicted: TaskHierarchy,
    tasks: Sequence[TaskCase],
    objects: Sequence[SceneObject],
    subtask_to_step: Mapping[str, str] | None = None,
    missing_object_ids: Collection[int] = (),
) -> GroundingScores:
    """Grounding s-acc / t-acc of a predicted hierarchy against the reference tasks.

    `subtask_to_step` maps predicted subtask ids to reference step ids; by default a subtask scores
    the step with its own id (the ids `ashita.eval.cases.grounding_query` hands out). When several
    subtasks map to one step, the first in file order counts.
    """
    by_id = {o.id: o for o in objects}
    missing = set(missing_object_ids)
    target_of_step: dict[str, Subtask] = {}
    for _, candidate in predicted.subtasks():
        step_id = candidate.id if subtask_to_step is None else subtask_to_step.get(candidate.id)
        if step_id is not None and step_id not in target_of_step:
            target_of_step[step_id] = candidate
    outcomes: list[StepOutcome] = []
    tasks_correct = 0
    for task in tasks:
        all_correct = True
        for step in task.steps:
            obj = by_id[step.target_object_id]
            sub = target_of_step.get(step.id)
            target = None if sub is None else sub.target
            correct = False
            center = None
            if target is not None:
                center = tuple(float(v) for v in target.center)
                correct = bool(
                    points_in_boxes(np.array(center), obj.mins[None], obj.maxs[None])[0, 0]
                )
            all_correct &= correct
            outcomes.append(
                StepOutcome(
                    step_id=step.id,
                    task_id=task.id,
                    target_object_id=step.target_object_id,
                    has_twin=step.has_twin,
                    predicted=target is not None,
                    correct=correct,
                    target_perceived=step.target_object_id not in missing,
                    predicted_center=center,
                    relational=step.reference not in NON_RELATIONAL_KINDS,
                )
            )
        tasks_correct += bool(task.steps) and all_correct
    twin = [o for o in outcomes if o.has_twin]
    unique = [o for o in outcomes if not o.has_twin]
    return GroundingScores(
        steps=len(outcomes),
        correct=sum(o.correct for o in outcomes),
        tasks=len(tasks),
        tasks_correct=int(tasks_correct),
        twin_steps=len(twin),
        twin_correct=sum(o.correct for o in twin),
        unique_steps=len(unique),
        unique_correct=sum(o.correct for o in unique),
        unpredicted=sum(not o.predicted for o in outcomes),
        unperceived=sum(not o.target_perceived for o in outcomes),
        relational_steps=sum(o.relational for o in outcomes),
        relational_correct=sum(o.relational and o.correct for o in outcomes),
        outcomes=tuple(outcomes),
    )


# --------------------------------------------------------------------------------------------------
# Task analysis


@dataclass(frozen=True)
class SubtaskOutcome:
    subtask_id: str
    objects: tuple[int, ...]
    """Sorted ids of the objects the estimated subtask grounds to."""
    matched_step: str | None
    """The reference step it is correct for, None when incorrect."""
    duplicate: bool = False
    """Incorrect only because the step with this object set was already claimed."""


@dataclass(frozen=True)
class TaskOutcome:
    task_id: str
    predicted_task_id: str | None
    correct: int
    incorrect: int
    missed: int
    subtasks: tuple[SubtaskOutcome, ...] = ()

    @property
    def success(self) -> bool:
        """At least one estimated subtask and none incorrect."""
        return self.correct + self.incorrect > 0 and self.incorrect == 0


@dataclass(frozen=True)
class TaskAnalysisScores:
    """Counts of task-analysis evaluation; rates are properties (None when undefined)."""

    correct: int
    incorrect: int
    missed: int
    duplicates: int
    """Incorrect subtasks that ground to an already matched reference step's objects."""
    ungrounded: int
    """Incorrect subtasks with no grounded item."""
    tasks: int
    tasks_ok: int
    tasks_empty: int
    """Reference tasks with no estimated subtask (failures)."""
    tasks_unmatched: int
    """Reference tasks that no predicted task matched (failures, counted in tasks_empty too)."""
    outcomes: tuple[TaskOutcome, ...] = ()

    @property
    def s_rec(self) -> float | None:
        return _rate(self.correct, self.correct + self.missed)

    @property
    def s_prec(self) -> float | None:
        return _rate(self.correct, self.correct + self.incorrect)

    @property
    def t_acc(self) -> float | None:
        return _rate(self.tasks_ok, self.tasks)

    @classmethod
    def combine(cls, scores: Iterable[TaskAnalysisScores]) -> TaskAnalysisScores:
        """Sum the counts of several cases (micro average)."""
        scores = list(scores)
        counts = {name: sum(getattr(s, name) for s in scores) for name in _counts(cls)}
        return cls(**counts, outcomes=tuple(o for s in scores for o in s.outcomes))

    def to_json(self) -> dict[str, Any]:
        names = (*_counts(type(self)), "s_rec", "s_prec", "t_acc")
        return {name: getattr(self, name) for name in names}


def subtask_objects(
    subtask: Subtask, objects: Sequence[SceneObject], use_target_only: bool = False
) -> frozenset[int]:
    """The set of objects an estimated subtask grounds to (see the module docstring)."""
    if use_target_only:
        groundings = [] if subtask.target is None else [subtask.target]
    else:
        groundings = [item.grounding for item in subtask.items if item.grounding is not None]
    if not groundings:
        return frozenset()
    centers = np.array([g.center for g in groundings], dtype=np.float64)
    extents = np.array([g.extent for g in groundings], dtype=np.float64)
    hits = containing_objects(centers, objects, extents)
    return frozenset(int(h) for h in hits if h != NO_OBJECT)


def _match_tasks(
    predicted: TaskHierarchy, tasks: Sequence[TaskCase], task_map: Mapping[str, str] | None
) -> dict[str, Task]:
    pool = [t for t in predicted.tasks if t.id != NULL_TASK_ID]
    by_id = {t.id: t for t in pool}
    used: set[str] = set()
    matched: dict[str, Task] = {}
    for ref in tasks:
        want = task_map.get(ref.id) if task_map is not None else ref.id
        cand = by_id.get(want) if want is not None else None
        if cand is None and task_map is None:
            text = ref.text.strip().lower()
            cand = next(
                (t for t in pool if t.id not in used and t.description.strip().lower() == text),
                None,
            )
        if cand is not None and cand.id not in used:
            matched[ref.id] = cand
            used.add(cand.id)
    return matched


def score_task_analysis(
    predicted: TaskHierarchy,
    tasks: Sequence[TaskCase],
    objects: Sequence[SceneObject],
    task_map: Mapping[str, str] | None = None,
    use_target_only: bool = False,
) -> TaskAnalysisScores:
    """Task-analysis s-rec / s-prec / t-acc of an estimated hierarchy (rules in the module docstring).

    `task_map`: reference task id -> predicted task id (default: same id, else same text).
    `use_target_only`: ground a subtask by its target item alone instead of all its grounded items
    (an ablation; the default follows docs/metrics.md).
    """
    matched = _match_tasks(predicted, tasks, task_map)
    outcomes: list[TaskOutcome] = []
    duplicates = ungrounded = 0
    for ref in tasks:
        pred = matched.get(ref.id)
        open_steps = [(step.id, frozenset({step.target_object_id})) for step in ref.steps]
        claimed: set[frozenset[int]] = set()
        subs: list[SubtaskOutcome] = []
        for sub in () if pred is None else pred.subtasks:
            objs = subtask_objects(sub, objects, use_target_only)
            hit = next((k for k, (_, s) in enumerate(open_steps) if objs and s == objs), None)
            if hit is not None:
                step_id, objset = open_steps.pop(hit)
                claimed.add(objset)
                subs.append(SubtaskOutcome(sub.id, tuple(sorted(objs)), step_id))
                continue
            duplicate = bool(objs) and objs in claimed
            duplicates += duplicate
            ungrounded += not any(i.grounding is not None for i in sub.items)
            subs.append(SubtaskOutcome(sub.id, tuple(sorted(objs)), None, duplicate))
        correct = sum(s.matched_step is not None for s in subs)
        outcomes.append(
            TaskOutcome(
                task_id=ref.id,
                predicted_task_id=None if pred is None else pred.id,
                correct=correct,
                incorrect=len(subs) - correct,
                missed=len(open_steps),
                subtasks=tuple(subs),
            )
        )
    return TaskAnalysisScores(
        correct=sum(o.correct for o in outcomes),
        incorrect=sum(o.incorrect for o in outcomes),
        missed=sum(o.missed for o in outcomes),
        duplicates=duplicates,
        ungrounded=ungrounded,
        tasks=len(outcomes),
        tasks_ok=sum(o.success for o in outcomes),
        tasks_empty=sum(not o.subtasks for o in outcomes),
        tasks_unmatched=sum(o.predicted_task_id is None for o in outcomes),
        outcomes=tuple(outcomes),
    )


def score_grounding_case(
    predicted: TaskHierarchy, case: Any, subtask_to_step: Mapping[str, str] | None = None
) -> GroundingScores:
    """`score_grounding` on a `BenchmarkCase` (its tasks, objects and missed objects)."""
    return score_grounding(
        predicted, case.tasks, case.objects, subtask_to_step, case.missing_object_ids
    )


def score_task_analysis_case(
    predicted: TaskHierarchy,
    case: Any,
    task_map: Mapping[str, str] | None = None,
    use_target_only: bool = False,
) -> TaskAnalysisScores:
    """`score_task_analysis` on a `BenchmarkCase`."""
    return score_task_analysis(predicted, case.tasks, case.objects, task_map, use_target_only)


def _counts(cls: type) -> tuple[str, ...]:
    """The summable count fields of a scores dataclass (all but its per-step outcomes)."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.name != "outcomes")
