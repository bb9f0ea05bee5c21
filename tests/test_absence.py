"""Honest absence, item roles, the absence record in `ashita.hierarchy/1`, and calibration math."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.data import Absence, Grounding, Item, Subtask, Task, TaskHierarchy
from ashita.data.hierarchy import load_hierarchy
from ashita.errors import FormatError
from ashita.eval.absence_suite import AbsenceScores, score_absence, world_cases
from ashita.hierarchy.absence import same_kind
from ashita.hierarchy.calibration import (
    FEATURES,
    Calibration,
    Logistic,
    ModePair,
    expected_calibration_error,
    fit_logistic,
    load_calibration,
    reliability,
    save_calibration,
)
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from ashita.pipeline import Mode, PipelineConfig, run_pipeline


def _g(x: float, conf: float) -> Grounding:
    return Grounding(center=(x, 0, 0), extent=(1, 1, 1), radius=1.0, confidence=conf)


def test_role_and_absent_round_trip(tmp_path):
    sub = Subtask(
        id="t0.s0",
        description="make coffee",
        items=(
            Item(
                id="t0.s0.i0",
                name="mug",
                role="target",
                absent=Absence(nearest="cup", similarity=0.71, substitute="cup"),
            ),
            Item(id="t0.s0.i1", name="cup", role=None, grounding=_g(1.0, 0.9)),
            Item(id="t0.s0.i2", name="spoon", role="support", grounding=_g(2.0, 0.95)),
        ),
    )
    h = TaskHierarchy(tasks=(Task(id="t0", description="coffee", subtasks=(sub,)),))
    doc = h.to_json(grounded=True)
    items = doc["tasks"][0]["subtasks"][0]["items"]
    assert items[0]["grounding"] is None and items[0]["role"] == "target"
    assert items[0]["absent"] == {"nearest": "cup", "similarity": 0.71, "substitute": "cup"}
    assert "role" not in items[1] and "absent" not in items[1]
    # The target-role item is absent: the subtask's target is null, not the most confident item.
    assert doc["tasks"][0]["subtasks"][0]["target"] is None
    path = tmp_path / "h.json"
    path.write_text(json.dumps(doc))
    again = load_hierarchy(path)
    assert again.to_json(grounded=True) == doc
    assert again.tasks[0].subtasks[0].items[0].absent.substitute == "cup"


def test_target_without_roles_is_the_most_confident_item():
    sub = Subtask(
        id="s",
        description="d",
        items=(
            Item(id="a", name="a", grounding=_g(0, 0.3)),
            Item(id="b", name="b", grounding=_g(1, 0.8)),
        ),
    )
    assert sub.target.center == (1, 0, 0)
    named = Subtask(
        id="s",
        description="d",
        items=(
            Item(id="a", name="a", grounding=_g(0, 0.3), role="target"),
            Item(id="b", name="b", grounding=_g(1, 0.8), role="support"),
        ),
    )
    assert named.target.center == (0, 0, 0)


@pytest.mark.parametrize(
    "item, message",
    [
        ({"id": "i", "name": "x", "role": "tool"}, "role must be one of"),
        ({"id": "i", "name": "x", "absent": {"nearest": "", "similarity": 0.1}}, "nearest"),
        ({"id": "i", "name": "x", "absent": {"nearest": "a", "similarity": "hi"}}, "similarity"),
        (
            {"id": "i", "name": "x", "absent": {"nearest": "a", "similarity": 0.1, "x": 1}},
            "unknown",
        ),
        (
            {
                "id": "i",
                "name": "x",
                "absent": {"nearest": "a", "similarity": 0.1},
                "grounding": {
                    "center": [0, 0, 0],
                    "extent": [1, 1, 1],
                    "radius": 1,
                    "confidence": 1,
                },
            },
            "both grounded and absent",
        ),
    ],
)
def test_bad_role_or_absent_is_a_format_error(item, message):
    doc = {
        "format": "ashita.hierarchy/1",
        "tasks": [
            {
                "id": "t",
                "description": "d",
                "subtasks": [{"id": "s", "description": "d", "items": [item]}],
            }
        ],
    }
    with pytest.raises(FormatError, match=message):
        TaskHierarchy.from_json(doc)


def test_two_target_items_are_refused():
    items = [{"id": f"i{k}", "name": "x", "role": "target"} for k in range(2)]
    doc = {
        "format": "ashita.hierarchy/1",
        "tasks": [
            {
                "id": "t",
                "description": "d",
                "subtasks": [{"id": "s", "description": "d", "items": items}],
            }
        ],
    }
    with pytest.raises(FormatError, match="more than one"):
        TaskHierarchy.from_json(doc)


def test_same_kind_uses_the_synonym_map():
    assert same_kind("Trash_Cans", "trash can")
    assert same_kind("tap", "faucet")
    assert not same_kind("mirror", "toilet")


def test_logistic_fit_recovers_a_known_model():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 2))
    p = 1 / (1 + np.exp(-(1.5 * x[:, 0] - 0.5 * x[:, 1] + 0.3)))
    y = rng.random(4000) < p
    model = fit_logistic(x, y, l2=1e-6)
    assert model.weights == pytest.approx((1.5, -0.5), abs=0.15)
    assert model.bias == pytest.approx(0.3, abs=0.15)


def test_ece_by_hand():
    # Bin [0.9, 1.0): 4 predictions at 0.9, 3 right -> |0.75 - 0.9| = 0.15; bin [0.2, 0.3): one at
    # 0.2, wrong -> 0.2. ECE = (4 * 0.15 + 1 * 0.2) / 5 = 0.16.
    conf = [0.9, 0.9, 0.9, 0.9, 0.2]
    hit = [True, True, True, False, False]
    assert expected_calibration_error(conf, hit) == pytest.approx(0.16)
    assert [b["count"] for b in reliability(conf, hit)] == [1, 4]
    assert expected_calibration_error([], []) is None


def test_calibration_file_round_trip(tmp_path):
    cal = Calibration(
        models={"context": ModePair(Logistic((0.1,) * len(FEATURES), -0.2), Logistic((1.0,), 0.5))},
        info={"fitted_on": "test"},
    )
    save_calibration(cal, tmp_path / "c.json")
    again = load_calibration(tmp_path / "c.json")
    assert again.to_json() == cal.to_json()
    assert again.model("context").task_probability([1.0, 1.0]) == pytest.approx(
        1 / (1 + np.exp(-0.5))
    )
    bad = cal.to_json()
    bad["models"]["context"]["item"]["weights"] = [1.0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(FormatError, match=f"{len(FEATURES)} finite weights"):
        load_calibration(tmp_path / "bad.json")


@pytest.fixture(scope="module")
def gt_absence_case():
    encoder = make_encoder()
    from ashita.eval.world import Setting

    return encoder, world_cases(encoder, seed=5, houses=1, settings=(Setting.GT,))[0]


@pytest.mark.parametrize("strategy", ["context", "paper"])
def test_absent_items_stay_ungrounded_and_present_ones_ground(gt_absence_case, strategy):
    encoder, case = gt_absence_case
    assert 0 < sum(case.present.values()) < len(case.present)
    llm = make_llm("offline", encoder_spec=encoder.spec)
    config = PipelineConfig(
        scene=SceneUpdateConfig(grounding=GroundingStrategy(strategy)), refinement=False
    )
    result = run_pipeline(
        case.primitives, case.hierarchy, encoder, llm, config, mode=Mode.GROUNDING
    )
    score = score_absence(case, result.hierarchy)
    assert score.absent_rate >= 0.9 and score.present_rate >= 0.9
    items = {i.id: i for _, _, i in result.hierarchy.items()}
    for item_id in case.present:
        item = items[item_id]
        if item.absent is not None:
            assert item.grounding is None and item.absent.nearest
    # Absent items have no node in the scene graph.
    graph_entities = {n.entity for n in result.scene.graph.nodes}
    assert not {i for i, it in items.items() if it.absent is not None} & graph_entities
    # Without the decision, absent items are grounded on something else.
    off = PipelineConfig(
        scene=config.scene,
        refinement=False,
        absence=type(config.absence)(enabled=False, calibrate=False),
    )
    raw = run_pipeline(case.primitives, case.hierarchy, encoder, llm, off, mode=Mode.GROUNDING)
    assert score_absence(case, raw.hierarchy).absent_rate < score.absent_rate


def test_absence_scores_combine():
    a = AbsenceScores(2, 1, 1, 3, 3, 2)
    both = AbsenceScores.combine([a, a])
    assert both.absent_rate == 0.5 and both.present_rate == 1.0
    assert both.to_json()["present_correct_rate"] == pytest.approx(4 / 6)
