"""Kind-level item confidence: `Grounding.kind_confidence` in `ashita.hierarchy/1`, the optional kind
model of `ashita.calibration/1`, the absence step setting it, and the bench report's items level."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.data import Grounding, Item, Subtask, Task, TaskHierarchy
from ashita.data.hierarchy import load_hierarchy
from ashita.errors import FormatError
from ashita.eval.cases import build_house_cases
from ashita.eval.methods import get_method
from ashita.eval.report import confidence_records, items_on_their_kind
from ashita.eval.world import HouseConfig, Setting
from ashita.hierarchy.absence import AbsenceConfig, assess_groundings, same_kind
from ashita.hierarchy.calibration import (
    FEATURES,
    Calibration,
    Logistic,
    ModePair,
    load_calibration,
    save_calibration,
)
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode


def _g(x: float, conf: float, kind: float | None = None) -> Grounding:
    return Grounding(
        center=(x, 0, 0), extent=(1, 1, 1), radius=1.0, confidence=conf, kind_confidence=kind
    )


def _one_task(*items: Item) -> TaskHierarchy:
    sub = Subtask(id="t0.s0", description="do it", items=items, grounding=_g(0.0, 0.4))
    return TaskHierarchy(
        tasks=(Task(id="t0", description="task", subtasks=(sub,), grounding=_g(0.0, 0.3)),)
    )


def test_kind_confidence_round_trip_and_written_only_when_set(tmp_path):
    h = _one_task(
        Item(id="t0.s0.i0", name="cup", grounding=_g(1.0, 0.4, 0.93)),
        Item(id="t0.s0.i1", name="spoon", grounding=_g(2.0, 0.6)),
    )
    doc = h.to_json(grounded=True)
    items = doc["tasks"][0]["subtasks"][0]["items"]
    assert items[0]["grounding"]["kind_confidence"] == 0.93
    assert "kind_confidence" not in items[1]["grounding"]  # None is not written
    assert "kind_confidence" not in doc["tasks"][0]["grounding"]
    path = tmp_path / "h.json"
    path.write_text(json.dumps(doc))
    again = load_hierarchy(path)
    assert again.to_json(grounded=True) == doc
    first, second = again.tasks[0].subtasks[0].items
    assert first.grounding.kind_confidence == 0.93 and first.grounding.confidence == 0.4
    assert second.grounding.kind_confidence is None
    # An explicit null reads as not estimated.
    items[1]["grounding"]["kind_confidence"] = None
    path.write_text(json.dumps(doc))
    assert load_hierarchy(path).tasks[0].subtasks[0].items[1].grounding.kind_confidence is None


@pytest.mark.parametrize("bad", [1.5, -0.01, "0.5", True, [0.5]])
def test_bad_kind_confidence_is_a_format_error(tmp_path, bad):
    doc = _one_task(Item(id="t0.s0.i0", name="cup", grounding=_g(1.0, 0.4, 0.5))).to_json(
        grounded=True
    )
    doc["tasks"][0]["subtasks"][0]["items"][0]["grounding"]["kind_confidence"] = bad
    path = tmp_path / "h.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="kind_confidence must be a number in"):
        load_hierarchy(path)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_kind_confidence_is_refused(bad):
    # The file reader refuses NaN / Infinity already; a document built in Python is checked too.
    obj = _g(1.0, 0.4).to_json()
    obj["kind_confidence"] = bad
    with pytest.raises(FormatError, match="kind_confidence must be a number in"):
        Grounding.from_json(obj, "x.json")


def _pair(kind: Logistic | None) -> ModePair:
    return ModePair(Logistic((0.1,) * len(FEATURES), -0.2), Logistic((1.0,), 0.5), kind)


def test_calibration_file_with_and_without_a_kind_model(tmp_path):
    kind = Logistic(tuple(0.05 * k for k in range(len(FEATURES))), 1.5)
    cal = Calibration(models={"context": _pair(kind), "paper": _pair(None)})
    save_calibration(cal, tmp_path / "c.json")
    doc = json.loads((tmp_path / "c.json").read_text())
    assert doc["format"] == "ashita.calibration/1"
    assert "kind" in doc["models"]["context"] and "kind" not in doc["models"]["paper"]
    again = load_calibration(tmp_path / "c.json")
    assert again.to_json() == cal.to_json()
    x = np.linspace(-1, 1, len(FEATURES))
    expected = 1 / (1 + np.exp(-(float(np.dot(kind.weights, x)) + 1.5)))
    assert again.model("context").kind_probability(x) == pytest.approx(expected)
    assert again.model("paper").kind is None and again.model("paper").kind_probability(x) is None
    # A kind part is validated like the item part.
    doc["models"]["context"]["kind"]["weights"] = [1.0, 2.0]
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=f"models.context.kind needs {len(FEATURES)} finite"):
        load_calibration(tmp_path / "bad.json")
    doc["models"]["context"]["kind"] = "nope"
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="models.context.kind must be an object"):
        load_calibration(tmp_path / "bad.json")


def test_the_shipped_calibration_has_kind_models():
    shipped = load_calibration()
    for mode in ("context", "paper"):
        assert shipped.model(mode).kind is not None
    assert "kind" in shipped.info


@pytest.fixture(scope="module")
def analysed():
    """One small gt case and the default row's task-analysis result on it."""
    encoder = make_encoder()
    case = build_house_cases(3, HouseConfig(), encoder, "h", n_tasks=3, settings=(Setting.GT,))[0]
    case = replace(case, tasks=case.tasks[:2])
    llm = make_llm("offline", encoder_spec=encoder.spec)
    result = get_method("ashita").predict.run(case, llm, encoder, Mode.TASK_ANALYSIS)
    return encoder, case, result


def test_pipeline_items_carry_the_shipped_kind_probability(analysed):
    _, _, result = analysed
    model = load_calibration().model("context")
    items = [i for _, _, i in result.hierarchy.without_null_task().items() if i.grounding]
    assert items
    for item in items:
        ev = result.assessment.evidence[item.id]
        p_kind, p_right = (
            model.kind_probability(ev.features()),
            model.item_probability(ev.features()),
        )
        # On the right object is on its kind: the kind probability is never the lower one.
        assert item.grounding.kind_confidence == pytest.approx(max(p_kind, p_right))
        assert item.grounding.confidence == pytest.approx(p_right)
    for task in result.hierarchy.tasks:
        assert task.grounding is None or task.grounding.kind_confidence is None
        for sub in task.subtasks:
            assert sub.grounding is None or sub.grounding.kind_confidence is None


def test_assess_sets_kind_confidence_only_with_a_kind_model(analysed):
    encoder, case, result = analysed
    wordbank = WordBank.build(encoder)
    # depends on kind_match alone
    kind = Logistic(tuple(2.0 if n == "kind_match" else 0.0 for n in FEATURES), 0.5)

    def assess(pair: ModePair):
        return assess_groundings(
            result.scene,
            result.hierarchy,
            case.primitives,
            encoder,
            wordbank,
            AbsenceConfig(),
            calibration=Calibration(models={"context": pair}),
            strategy="context",
        )

    with_kind, without = assess(_pair(kind)), assess(_pair(None))
    item_ids = {i.id for _, _, i in result.hierarchy.items()}
    kept = [i for i in with_kind.scene.groundings if i in item_ids]
    assert kept and with_kind.kind_probability.keys() == set(kept)
    for item_id in kept:
        g = with_kind.scene.groundings[item_id]
        match = with_kind.evidence[item_id].kind_match
        logistic = 1 / (1 + np.exp(-(2.0 * match + 0.5)))
        assert g.kind_confidence == pytest.approx(max(logistic, g.confidence))
    for entity, g in with_kind.scene.groundings.items():
        if entity not in item_ids:  # subtasks and tasks keep P(right) only
            assert g.kind_confidence is None
    assert all(g.kind_confidence is None for g in without.scene.groundings.values())
    assert without.kind_probability == {}
    # The kind model changes no decision and no other confidence.
    assert with_kind.absent == without.absent
    assert {k: replace(g, kind_confidence=None) for k, g in with_kind.scene.groundings.items()} == (
        without.scene.groundings
    )


def test_kind_confidence_is_never_below_the_right_object_probability(analysed):
    encoder, case, result = analysed
    low = Logistic((0.0,) * len(FEATURES), -8.0)  # a kind model that says "hardly ever"
    out = assess_groundings(
        result.scene,
        result.hierarchy,
        case.primitives,
        encoder,
        WordBank.build(encoder),
        AbsenceConfig(),
        calibration=Calibration(models={"context": _pair(low)}),
        strategy="context",
    )
    item_ids = {i.id for _, _, i in result.hierarchy.items()}
    kept = [out.scene.groundings[i] for i in out.scene.groundings if i in item_ids]
    assert kept and all(g.kind_confidence == pytest.approx(g.confidence) for g in kept)
    assert any(g.confidence > 0.01 for g in kept)  # the floor did lift them


def test_report_items_use_kind_confidence_when_present(analysed):
    _, case, _ = analysed
    perceived = set(case.primitive_to_object.tolist())
    objects = [o for o in case.objects if o.id in perceived]
    a = objects[0]
    # An object whose centre lies in no object of a's kind (labels differ, boxes apart).
    b = next(
        o
        for o in objects
        if not same_kind(o.label, a.label)
        and not any(
            same_kind(p.label, a.label) and np.all((p.mins <= o.center) & (o.center <= p.maxs))
            for p in objects
        )
    )

    def at(obj, conf, kind):
        return Grounding(
            center=obj.center, extent=obj.extent, radius=1.0, confidence=conf, kind_confidence=kind
        )

    h = _one_task(
        Item(id="t0.s0.i0", name=a.label, grounding=at(a, 0.3, 0.9)),
        Item(id="t0.s0.i1", name=a.label, grounding=at(b, 0.25, 0.2)),
        Item(id="t0.s0.i2", name=a.label, grounding=at(a, 0.35, None)),
        Item(id="t0.s0.i3", name=b.label),  # ungrounded: says nothing
    )
    assert [(i.id, ok) for i, ok in items_on_their_kind(h, case)] == [
        ("t0.s0.i0", True),
        ("t0.s0.i1", False),
        ("t0.s0.i2", True),
    ]
    records = confidence_records(h, case, Mode.TASK_ANALYSIS)
    assert records["items"] == [(0.9, True), (0.2, False), (0.35, True)]
    assert records["steps"] == [] and records["tasks"] == []
