"""The relational benchmark tasks (issue 13), their column and the LLM object-picker baseline."""

from __future__ import annotations

import numpy as np
import pytest

from ashita.backends.llm import make_llm
from ashita.eval.cases import RelationalSuiteConfig, build_relational_suite, load_case, write_case
from ashita.eval.methods import get_method
from ashita.eval.metrics import score_grounding
from ashita.eval.world import Setting, generate_house
from ashita.eval.world_relational import (
    MAX_RELATIONAL_STEPS,
    MIN_RELATIONAL_STEPS,
    make_relational_tasks,
    relational_house_config,
    relational_steps,
)
from ashita.pipeline import Mode


@pytest.fixture(scope="module")
def house():
    return generate_house(7, relational_house_config(), name="h")


@pytest.fixture(scope="module")
def tasks(house):
    return make_relational_tasks(house, np.random.default_rng(3), 6)


def test_tasks_have_5_to_13_steps_and_mostly_relational_steps(tasks):
    assert len(tasks) >= 3
    for task in tasks:
        assert MIN_RELATIONAL_STEPS <= len(task.steps) <= MAX_RELATIONAL_STEPS
    total = sum(len(t.steps) for t in tasks)
    assert relational_steps(tasks) >= total / 2
    kinds = {s.reference for t in tasks for s in t.steps}
    assert {"pronoun", "revisit"} <= kinds


def test_reference_kinds_agree_with_the_house(house, tasks):
    for task in tasks:
        seen: list[int] = []
        for k, step in enumerate(task.steps):
            target = house.object(step.target_object_id)
            if step.reference == "pronoun":
                assert step.target_object_id == task.steps[k - 1].target_object_id
            elif step.reference == "revisit":
                assert step.target_object_id in seen
            elif step.reference == "other":
                earlier = [house.object(i) for i in seen]
                assert any(o.label == target.label for o in earlier)
                assert step.target_object_id not in seen
            elif step.reference == "support":
                support = house.object(target.support)
                assert support.label.replace("_", " ") in step.text
            assert (
                target.label.replace("_", " ") in step.text
                or step.reference == "pronoun"
                or (step.reference == "placement")
            )
            seen.append(step.target_object_id)


def test_tasks_are_deterministic(house, tasks):
    again = make_relational_tasks(house, np.random.default_rng(3), 6)
    assert [t.to_json() for t in again] == [t.to_json() for t in tasks]


@pytest.fixture(scope="module")
def dev_case(encoder):
    config = RelationalSuiteConfig(dev_houses=1, report_houses=1, settings=(Setting.GT,))
    return build_relational_suite(dev=True, encoder_spec=encoder.spec, config=config)[0]


def test_dev_and_reported_houses_differ(encoder, dev_case):
    config = RelationalSuiteConfig(dev_houses=1, report_houses=1, settings=(Setting.GT,))
    report = build_relational_suite(dev=False, encoder_spec=encoder.spec, config=config)[0]
    assert dev_case.name == "reldev00-gt" and report.name == "rel00-gt"
    assert [t.text for t in dev_case.tasks] != [t.text for t in report.tasks] or (
        dev_case.objects != report.objects
    )


def test_case_round_trip_keeps_reference_kinds(dev_case, tmp_path):
    loaded = load_case(write_case(dev_case, tmp_path / "c"))
    assert [s.reference for _, s in loaded.steps()] == [s.reference for _, s in dev_case.steps()]


def test_relational_column_and_methods(dev_case, encoder):
    llm = make_llm("offline", encoder_spec=encoder.spec)
    scores = {}
    for name in ("ashita", "llm-object-picker", "nearest-embedding"):
        predicted = get_method(name).predict(dev_case, llm, encoder, Mode.GROUNDING)
        s = score_grounding(predicted, dev_case.tasks, dev_case.objects)
        assert s.relational_steps == relational_steps(dev_case.tasks)
        assert 0 <= s.relational_correct <= s.relational_steps
        scores[name] = s
    # relations and coreference are what this suite measures
    assert scores["ashita"].s_acc > scores["nearest-embedding"].s_acc
    assert scores["ashita"].s_acc >= 0.85
