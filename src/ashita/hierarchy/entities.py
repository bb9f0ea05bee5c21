"""Flat, indexed view of a task hierarchy as the H-IB sees it: items, subtasks, tasks and the chain."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ashita.data import NULL_TASK_ID, Layer, TaskHierarchy


@dataclass(frozen=True)
class EntityIndex:
    """Items, subtasks and tasks of a hierarchy (null task included) in file order.

    item_subtask[j] is the subtask index owning item j; subtask_task[s] the task owning subtask s.
    """

    hierarchy: TaskHierarchy
    item_ids: tuple[str, ...]
    item_names: tuple[str, ...]
    item_subtask: np.ndarray
    subtask_ids: tuple[str, ...]
    subtask_task: np.ndarray
    task_ids: tuple[str, ...]

    @classmethod
    def build(cls, hierarchy: TaskHierarchy) -> EntityIndex:
        hierarchy = hierarchy.with_null_task()
        item_ids, item_names, item_subtask, subtask_ids, subtask_task, task_ids = (
            [],
            [],
            [],
            [],
            [],
            [],
        )
        for task in hierarchy.tasks:
            task_ids.append(task.id)
            for sub in task.subtasks:
                if not sub.items:
                    continue  # a subtask without items cannot be reached from the primitives
                subtask_ids.append(sub.id)
                subtask_task.append(len(task_ids) - 1)
                for item in sub.items:
                    item_ids.append(item.id)
                    item_names.append(item.name)
                    item_subtask.append(len(subtask_ids) - 1)
        return cls(
            hierarchy=hierarchy,
            item_ids=tuple(item_ids),
            item_names=tuple(item_names),
            item_subtask=np.asarray(item_subtask, dtype=np.int64),
            subtask_ids=tuple(subtask_ids),
            subtask_task=np.asarray(subtask_task, dtype=np.int64),
            task_ids=tuple(task_ids),
        )

    @property
    def null_task(self) -> int:
        return self.task_ids.index(NULL_TASK_ID)

    @property
    def item_task(self) -> np.ndarray:
        return self.subtask_task[self.item_subtask]

    def is_null_item(self) -> np.ndarray:
        return self.item_task == self.null_task

    def null_rows(self) -> dict[int, set[int]]:
        """Level (`Layer`: items, subtasks, tasks) -> the rows of that level under the null task."""
        return {
            Layer.TASKS: {self.null_task},
            Layer.SUBTASKS: set(np.flatnonzero(self.subtask_task == self.null_task).tolist()),
            Layer.ITEMS: set(np.flatnonzero(self.is_null_item()).tolist()),
        }

    def chain(self) -> list[np.ndarray]:
        """p(subtask | item) and p(task | subtask): 0/1 matrices since the hierarchy is a tree."""
        item_to_subtask = np.zeros((len(self.item_ids), len(self.subtask_ids)))
        item_to_subtask[np.arange(len(self.item_ids)), self.item_subtask] = 1.0
        subtask_to_task = np.zeros((len(self.subtask_ids), len(self.task_ids)))
        subtask_to_task[np.arange(len(self.subtask_ids)), self.subtask_task] = 1.0
        return [item_to_subtask, subtask_to_task]

    def level_ids(self, level: int) -> tuple[str, ...]:
        """The entity ids of one level (`Layer`: items, subtasks, tasks), in row order."""
        ids = {
            Layer.ITEMS: self.item_ids,
            Layer.SUBTASKS: self.subtask_ids,
            Layer.TASKS: self.task_ids,
        }
        return ids[Layer(level)]
