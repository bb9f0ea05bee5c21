"""Baseline "LLM object picker": the paper's Hydra + GPT set-up, asked to pick objects.

The paper's baselines hand GPT a scene graph's rooms, object labels and positions. Here the LLM gets
the rooms of the case (the benchmark's room rectangles: a mapper like Hydra segments rooms), the
labelled object map of `eval.baselines.object_map` (word-bank labels, same-label primitives fused,
structure left out) with each object's room and centre, and ONE task's given steps; it answers one
object id per step (`questions.pick_objects`). Each step's target is that object's box.

Grounding mode only asks this question; in task-analysis mode the row falls back to the flat scene
graph baseline (the LLM plans the subtasks and grounds them), so the row has both columns.

With the offline reasoner (no network LLM), `offline_picks` stands in for the LLM: the step's first
named known item (`mentioned_items`), objects whose label names that item, then among them the one
in the room that the step or task names, the one nearest (centre distance) to an object the step
names after its head (a landmark), for "the other X" one not picked before, else the one nearest to
the previous step's pick; "it", "there" and other bare back-references repeat the previous pick.
It reads labels and positions only, as an LLM over a text scene graph does (no boxes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.backends.embedding import TextEncoder
from ashita.backends.llm import LLM
from ashita.backends.llm import questions as ask_llm
from ashita.data import TaskHierarchy
from ashita.eval.baselines import (
    FlatSceneGraphLLM,
    LLMBaselineConfig,
    MapObject,
    _subtask,
    _task,
    object_map,
)
from ashita.eval.cases import BenchmarkCase, grounding_query
from ashita.hierarchy.references import parse_reference, words
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode


def room_of(center: tuple[float, ...], rooms) -> str | None:
    """Id of the room rectangle holding a point (first in order), None outside all."""
    for room in rooms:
        if (
            room.min_xy[0] <= center[0] <= room.max_xy[0]
            and room.min_xy[1] <= center[1] <= room.max_xy[1]
        ):
            return room.id
    return None


@dataclass(frozen=True)
class LLMObjectPicker:
    """The baseline row: rooms, labels and positions to the LLM, one object per step."""

    config: LLMBaselineConfig = LLMBaselineConfig()

    def __call__(
        self, case: BenchmarkCase, llm: LLM, encoder: TextEncoder, mode: Mode
    ) -> TaskHierarchy:
        if mode is Mode.TASK_ANALYSIS:
            return FlatSceneGraphLLM(self.config)(case, llm, encoder, mode)
        objects = object_map(case.primitives, WordBank.build(encoder), self.config.objects)
        by_id: dict[int, MapObject] = {o.id: o for o in objects}
        rooms = [
            {"id": r.id, "name": r.name, "min": list(r.min_xy), "max": list(r.max_xy)}
            for r in case.rooms
        ]
        prompt_objects = [{**o.to_prompt(), "room": room_of(o.center, case.rooms)} for o in objects]
        tasks = []
        for task in grounding_query(case).hierarchy.tasks:
            steps = [s.description for s in task.subtasks]
            picks = ask_llm.pick_objects(llm, task.description, steps, prompt_objects, rooms)
            subtasks = [
                _subtask(sub.id, sub.description, [by_id[k]] if k in by_id else [])
                for sub, k in zip(task.subtasks, picks, strict=False)
            ]
            subtasks += [_subtask(s.id, s.description, []) for s in task.subtasks[len(picks) :]]
            tasks.append(_task(task.id, task.description, subtasks))
        return TaskHierarchy(tasks=tuple(tasks))


def offline_picks(reasoner: Any, fields: dict) -> list[int]:
    """The offline reasoner's answer to `pick_objects` (see the module docstring)."""
    objects = list(fields["objects"])
    rooms = {r["id"]: " ".join(words(r["name"])) for r in fields.get("rooms", [])}
    ids = [int(o["id"]) for o in objects]
    centers = np.array([[float(c) for c in o["center"]] for o in objects], dtype=np.float64)
    items = [reasoner.resolve_item(str(o["label"])) for o in objects]
    task_text = " ".join(words(str(fields["task"])))
    picks: list[int] = []
    for step in fields["steps"]:
        ref = parse_reference(step)
        named = reasoner.mentioned_items(step)
        if (ref.bare_back_reference or not named) and picks:
            picks.append(picks[-1])
            continue
        if not named:
            picks.append(ids[0])
            continue
        head = named[0]
        cand = [k for k, item in enumerate(items) if item == head]
        if not cand:
            sim = np.array([1.0 if item == head else 0.0 for item in items])
            cand = [int(np.argmax(sim))]
        step_text = " ".join(words(step))

        texts = (f" {step_text} ", f" {task_text} ")
        in_room = [
            k for k in cand if _room_named(rooms.get(objects[k].get("room") or "", ""), texts)
        ]
        cand = in_room or cand
        if ref.other:
            fresh = [k for k in cand if ids[k] not in picks]
            cand = fresh or cand
        landmarks = [
            [k for k, item in enumerate(items) if item == name and k not in cand]
            for name in named[1:]
        ]
        landmarks = [marks for marks in landmarks if marks]
        if landmarks:
            cost = [
                sum(
                    min(np.linalg.norm(centers[k] - centers[m]) for m in marks)
                    for marks in landmarks
                )
                for k in cand
            ]
            best = cand[int(np.argmin(np.asarray(cost, dtype=float)))]
        elif picks:
            prev = centers[ids.index(picks[-1])]
            best = cand[int(np.argmin([np.linalg.norm(centers[k] - prev) for k in cand]))]
        else:
            best = cand[0]
        picks.append(ids[best])
    return picks


def _room_named(name: str, texts: tuple[str, ...]) -> bool:
    return bool(name) and any(f" {name} " in text for text in texts)
