"""Retrieval-guided questions for small local models, and the per-question fallback to the offline reasoner.

A 135M-parameter model does not decompose household tasks by itself (it repeats one item, or one
step). `GuidedLLM` wraps such a model and, before each question reaches it:

- retrieves the nearest known activities (or known steps) of the offline reasoner's knowledge base and
  shows them as worked examples in the question's own answer format;
- lists the scene's vocabulary: the word-bank names of the scene's primitives (made from their
  features, never from ground-truth labels), set by `scene_context` around the method's run;
- tightens the grammar the model generates under: bounded lists and strings, items chosen among the
  candidates (scene vocabulary, retrieved items, items named in the text), probabilities on a 0.05
  grid. The tightened schema only accepts answers the question's own schema accepts, and validation
  stays in `ask`, against the question's own schema.

When the model's answers to one question keep failing validation, `ask` asks the offline reasoner
instead (`fallback`); each such switch is recorded (`fallbacks`) and written to `iterations.json`.
"""

from __future__ import annotations

import contextvars
import copy
import json
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from ashita.backends.llm.base import LLM, Query, llm_layers
from ashita.backends.llm.questions import build_query

_SCENE: contextvars.ContextVar[tuple[str, ...] | None] = contextvars.ContextVar(
    "ashita_scene_vocabulary", default=None
)

PROBABILITY_GRID = tuple(round(0.05 * k, 2) for k in range(21))
"""The values a guided model may give as an item's probability."""


@dataclass(frozen=True)
class GuideConfig:
    """How questions are guided for a small model."""

    activity_examples: int = 2
    """Nearest known activities shown as worked examples (initial hierarchy, grounding)."""
    step_examples: int = 3
    """Nearest known steps shown with their items (item questions, scores, new steps)."""
    vocabulary: int = 40
    """Most scene names listed (the most frequent word-bank names of the scene's primitives)."""
    min_subtasks: int = 3
    """Fewest steps the grammar lets the model give for a task (alone it stops at two)."""
    max_subtasks: int = 6
    max_items: int = 4
    max_description_chars: int = 64
    max_item_chars: int = 40


def scene_vocabulary(prims: Any, encoder: Any, limit: int = 40) -> tuple[str, ...]:
    """The scene's words: each primitive's nearest word-bank name, most frequent first (ties by name)."""
    from ashita.hierarchy.wordbank import WordBank

    if len(prims) == 0:
        return ()
    bank = WordBank.build(encoder)
    nearest = bank.nearest(prims.features, 1)
    counts = Counter(row[0][0] for row in nearest if row)
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return tuple(name for name, _ in ranked[:limit])


def current_vocabulary() -> tuple[str, ...] | None:
    """The vocabulary `scene_context` set for this run, None outside one."""
    return _SCENE.get()


@contextmanager
def scene_context(llm: LLM, prims: Any, encoder: Any) -> Iterator[None]:
    """Let a guided LLM see the scene's vocabulary while the method runs (no-op for other LLMs)."""
    if not getattr(llm, "wants_scene", False):
        yield
        return
    limit = getattr(getattr(llm, "guide", None), "vocabulary", 40)
    token = _SCENE.set(scene_vocabulary(prims, encoder, limit))
    try:
        yield
    finally:
        _SCENE.reset(token)


class GuidedLLM:
    """A model asked retrieval-guided questions, with the offline reasoner as per-question fallback."""

    wants_scene = True

    def __init__(self, inner: LLM, reasoner: Any, *, guide: GuideConfig = GuideConfig()):
        self.inner = inner
        self.reasoner = reasoner
        """The offline reasoner: its knowledge is retrieved from, and it answers on fallback."""
        self.fallback: LLM = reasoner
        self.guide = guide
        self.spec = inner.spec
        self.fallbacks: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ LLM protocol + ask hooks

    def answer(self, query: Query) -> str:
        return self.inner.answer(self.guided(query))

    def remember(self, query: Query, answer: str) -> None:
        remember = getattr(self.inner, "remember", None)
        if callable(remember):
            remember(self.guided(query), answer)

    def forget(self, query: Query) -> None:
        forget = getattr(self.inner, "forget", None)
        if callable(forget):
            forget(self.guided(query))

    def note_fallback(self, query: Query, reason: str, tries: int) -> None:
        subject = (
            query.fields.get("subtask") or query.fields.get("task") or query.fields.get("action")
        )
        self.fallbacks.append(
            {
                "question": query.name,
                "about": None if subject is None else str(subject),
                "tries": tries,
                "reason": reason,
                "answered_by": getattr(self.fallback, "spec", "offline"),
            }
        )

    def report(self) -> dict[str, Any]:
        """What goes into iterations.json: fallbacks and the model's token usage."""
        usage = llm_layers(self.inner)[-1].__dict__.get("usage")
        return {
            "spec": self.spec,
            "fallbacks": list(self.fallbacks),
            "usage": None if usage is None else usage.to_json(),
        }

    # ------------------------------------------------------------------ retrieval

    def nearest_activities(self, text: str, k: int) -> list[Any]:
        scores = np.asarray(self.reasoner.activity_scores(text))
        order = np.argsort(-scores, kind="stable")[:k]
        activities = self.reasoner.knowledge.activities
        return [activities[int(i)] for i in order]

    def nearest_steps(self, text: str, k: int) -> list[Any]:
        scores = np.asarray(self.reasoner.subtask_scores(text))
        order = np.argsort(-scores, kind="stable")[:k]
        steps = self.reasoner.knowledge.subtasks()
        return [steps[int(i)] for i in order]

    def _example(self, activity: Any) -> dict:
        g = self.guide
        subtasks = []
        for sub in activity.subtasks[: g.max_subtasks]:
            subtasks.append(
                {
                    "description": sub.description,
                    "items": [_readable(i) for i in sub.items][: g.max_items],
                }
            )
        return {"task": activity.name, "subtasks": subtasks}

    # ------------------------------------------------------------------ guided questions

    def guided(self, query: Query) -> Query:
        """The question as the small model sees it: retrieved examples, vocabulary, tight grammar."""
        build = {
            "initial_hierarchy": self._initial_hierarchy,
            "score_items": self._score_items,
            "new_subtasks": self._new_subtasks,
            "items_for_subtask": self._items_for_subtask,
            "ground_objects": self._ground_objects,
        }.get(query.name)
        if build is None:
            return query
        base = build_query(query.name, query.fields).prompt.rstrip()
        # What `ask` appended (the reason a previous answer was rejected) is kept.
        extra = query.prompt[len(base) :] if query.prompt.startswith(base) else ""
        prompt, schema = build(query)
        return Query(
            name=query.name,
            prompt=prompt.rstrip() + "\n" + extra.rstrip() + ("\n" if extra.strip() else ""),
            schema=schema,
            fields=query.fields,
            system=query.system,
        )

    def _vocabulary_line(self) -> tuple[str, list[str]]:
        vocabulary = list(current_vocabulary() or ())
        if not vocabulary:
            return "", []
        return "Objects seen in this home: " + ", ".join(vocabulary) + ".\n\n", vocabulary

    def _steps_block(self, text: str) -> tuple[str, list[str]]:
        # Nearest last: a small model leans on what it read most recently.
        steps = self.nearest_steps(text, self.guide.step_examples)[::-1]
        lines = [
            f'Step: "{s.description}"\n' + json.dumps({"items": [_readable(i) for i in s.items]})
            for s in steps
        ]
        items = [_readable(i) for s in steps[::-1] for i in s.items]
        return "Known steps and the objects they need:\n\n" + "\n\n".join(lines) + "\n\n", items

    def _initial_hierarchy(self, query: Query) -> tuple[str, dict]:
        task = str(query.fields["task"])
        g = self.guide
        activities = self.nearest_activities(task, g.activity_examples)
        examples = [self._example(a) for a in activities]
        shots = "\n\n".join(
            f'Task: "{e["task"]}"\n' + json.dumps({"subtasks": e["subtasks"]})
            for e in examples[::-1]
        )
        vocab_line, vocabulary = self._vocabulary_line()
        prompt = (
            "Break a household task into 2 to 6 short steps; list for each step the objects it "
            "needs, the main object first.\n\n"
            f'{shots}\n\n{vocab_line}Task: "{task}"\n'
        )
        candidates = _candidates(
            [_readable(i) for i in self.reasoner.mentioned_items(task)],
            vocabulary,
            [i for e in examples for s in e["subtasks"] for i in s["items"]],
            g.max_item_chars,
        )
        schema = copy.deepcopy(query.schema)
        subtasks = schema["properties"]["subtasks"]
        subtasks["minItems"] = max(subtasks.get("minItems", 1), g.min_subtasks)
        subtasks["maxItems"] = g.max_subtasks
        step = subtasks["items"]["properties"]
        step["description"] = _bounded_text(g.max_description_chars)
        step["items"]["maxItems"] = g.max_items
        step["items"]["items"] = {"type": "string", "enum": candidates}
        return prompt, schema

    def _score_items(self, query: Query) -> tuple[str, dict]:
        action = str(query.fields["action"])
        block, _ = self._steps_block(action)
        items = ", ".join(query.fields["items"])
        prompt = (
            f'{block}Step: "{action}"\nObjects: {items}\n'
            "For each object, the probability that this step needs it (1: certainly needed, "
            "0: certainly not needed).\n"
        )
        schema = copy.deepcopy(query.schema)
        for name in schema["properties"]["scores"]["properties"]:
            schema["properties"]["scores"]["properties"][name] = {
                "type": "number",
                "enum": list(PROBABILITY_GRID),
            }
        return prompt, schema

    def _new_subtasks(self, query: Query) -> tuple[str, dict]:
        block, _ = self._steps_block(str(query.fields["task"]))
        g = self.guide
        schema = copy.deepcopy(query.schema)
        subtasks = schema["properties"]["subtasks"]
        subtasks["maxItems"] = max(1, min(g.max_subtasks, len(query.fields["items"])))
        step = subtasks["items"]["properties"]
        step["description"] = _bounded_text(g.max_description_chars)
        step["items"]["maxItems"] = g.max_items
        return block + _without_format_line(
            build_query("new_subtasks", query.fields).prompt
        ), schema

    def _items_for_subtask(self, query: Query) -> tuple[str, dict]:
        subtask = str(query.fields["subtask"])
        block, step_items = self._steps_block(subtask)
        vocab_line, vocabulary = self._vocabulary_line()
        named = [_readable(i) for i in self.reasoner.mentioned_items(subtask)]
        candidates = _candidates(named, vocabulary, step_items, self.guide.max_item_chars)
        schema = copy.deepcopy(query.schema)
        schema["properties"]["items"]["maxItems"] = 3
        schema["properties"]["items"]["items"] = {"type": "string", "enum": candidates}
        prompt = (
            f'{block}{vocab_line}The task is "{query.fields["task"]}". Which objects does this '
            f'step need, the main object first?\nStep: "{subtask}"\n'
        )
        return prompt, schema

    def _ground_objects(self, query: Query) -> tuple[str, dict]:
        g = self.guide
        (activity,) = self.nearest_activities(str(query.fields["task"]), 1)
        example = self._example(activity)
        block = (
            f'A known task and its steps: "{example["task"]}": '
            + json.dumps({"subtasks": example["subtasks"]})
            + "\n\n"
        )
        schema = copy.deepcopy(query.schema)
        subtasks = schema["properties"]["subtasks"]
        subtasks["maxItems"] = g.max_subtasks
        step = subtasks["items"]["properties"]
        step["description"] = _bounded_text(g.max_description_chars)
        step["object_ids"]["maxItems"] = g.max_items
        return block + build_query("ground_objects", query.fields).prompt, schema


def _without_format_line(prompt: str) -> str:
    """The prompt without its "Answer as JSON: <template>" line (the grammar fixes the format, and a
    small model copies the template's placeholders)."""
    lines = [ln for ln in prompt.rstrip().splitlines() if not ln.startswith("Answer as JSON:")]
    return "\n".join(lines).rstrip() + "\n"


def _bounded_text(max_chars: int) -> dict:
    return {"type": "string", "minLength": 3, "maxLength": max_chars, "pattern": "\\S"}


def _candidates(
    first: Sequence[str], second: Sequence[str], third: Sequence[str], max_chars: int
) -> list[str]:
    """Unique non-blank names in order of the three lists, each at most `max_chars` long."""
    out = dict.fromkeys(" ".join(n.split()) for n in (*first, *second, *third) if n and n.strip())
    return [n for n in out if len(n) <= max_chars] or ["object"]


def _readable(name: str) -> str:
    return " ".join(str(name).replace("_", " ").split())
