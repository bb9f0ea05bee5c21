"""Matching a task to knowledge: retrieval on held-apart phrasings, merging, scene-aware steps,
decomposition when nothing fits, and roles in the initial-hierarchy answer."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

from ashita.backends.llm.knowledge import load_knowledge
from ashita.backends.llm.offline import OfflineReasoner
from ashita.backends.llm.questions import build_query, initial_hierarchy
from ashita.eval.cases import SuiteConfig, build_suite
from ashita.eval.world import Setting

_SPEC = importlib.util.spec_from_file_location(
    "offline_retrieval", Path(__file__).parents[1] / "benchmarks" / "offline_retrieval.py"
)
retrieval = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(retrieval)


@pytest.fixture(scope="module")
def reasoner():
    return OfflineReasoner()


def _normal(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9]+", text.lower()))


def test_held_apart_phrasings_are_neither_knowledge_nor_benchmark():
    known = {_normal(t) for t in load_knowledge().all_texts()}
    config = SuiteConfig(settings=(Setting.GT,))
    bench = {_normal(t.text) for case in build_suite(quick=True, config=config) for t in case.tasks}
    for text, _ in retrieval.PHRASINGS:
        assert _normal(text) not in known and _normal(text) not in bench, text


def test_retrieval_on_held_apart_phrasings(reasoner):
    top1, top3, misses = retrieval.hit_rates(reasoner)
    # Measured: top-1 85.0 %, top-3 97.5 % (40 phrasings, merged knowledge, WordLlama).
    assert top1 >= 0.8 and top3 >= 0.95, "\n".join(misses)


def test_scene_names_and_absent_targets(reasoner):
    scene = ["cup", "coffee machine", "refrigerator", "kitchen counter", "sink"]
    steps = reasoner.initial_steps("make a coffee", scene)
    targets = [s["items"][0] for s in steps]
    assert targets and set(targets) <= set(scene)  # only what the scene holds is acted on
    assert all(i in scene for s in steps for i in s["items"])
    assert "coffee machine" in targets
    # Without a scene the knowledge's own names stand.
    assert reasoner.initial_steps("make a coffee")[0]["items"]


def test_decomposition_when_nothing_fits(reasoner):
    task = "use the computer to answer some emails"
    assert max(s for _, s in reasoner.retrieve(task)) < reasoner.config.fit_threshold
    scene = ["laptop", "desk", "office chair", "plant", "bed"]
    steps = reasoner.initial_steps(task, scene)
    targets = [s["items"][0] for s in steps]
    assert "laptop" in targets  # "computer" names the laptop's kind
    assert "bed" not in targets and "plant" not in targets


def test_initial_hierarchy_answers_carry_roles(reasoner):
    steps = initial_hierarchy(reasoner, "clean the bathroom")
    assert steps and all(len(s["roles"]) == len(s["items"]) for s in steps)
    assert all(s["roles"][0] == "target" and s["roles"].count("target") == 1 for s in steps)
    query = build_query(
        "initial_hierarchy",
        {"task": "feed the cat", "example": {"task": "x"}, "scene_objects": ["bowl", "sink"]},
    )
    assert "The scene holds these objects: bowl, sink" in query.prompt
    plain = build_query("initial_hierarchy", {"task": "feed the cat", "example": {"task": "x"}})
    assert "scene holds" not in plain.prompt
