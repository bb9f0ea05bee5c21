"""Instance evidence of the calibration (how many instances of an item's kind the map shows, how
likely the chosen one is given the task and the named room) and calibration files naming their
features (files with the seven features of earlier rounds stay valid)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ashita.data import PrimitiveSet
from ashita.errors import FormatError
from ashita.hierarchy.absence import Evidence, instance_posterior, kind_instances
from ashita.hierarchy.calibration import (
    FEATURES,
    LEGACY_FEATURES,
    Calibration,
    Logistic,
    ModePair,
    load_calibration,
    save_calibration,
)


def _evidence(**kw) -> Evidence:
    base = dict(
        item_id="i",
        name="lamp",
        grounded=True,
        similarity=0.8,
        nearest="lamp",
        nearest_similarity=0.8,
        kind_match=True,
        standout=0.3,
        twins=0,
        raw_confidence=0.6,
        clarity=0.9,
    )
    base.update(kw)
    return Evidence(**base)


def _prims(centers, extent=0.2) -> PrimitiveSet:
    centers = np.asarray(centers, dtype=np.float64)
    n = centers.shape[0]
    return PrimitiveSet(
        ids=np.arange(n, dtype=np.int64),
        centers=centers,
        extents=np.full((n, 3), extent),
        features=np.eye(n, 8, dtype=np.float32) + 0.1,
        encoder="test",
    )


def test_touching_primitives_make_one_instance():
    # Rows 0 and 1 overlap (one lamp in two parts), row 2 is 3 m away, row 3 is not of the kind.
    prims = _prims([[0, 0, 0], [0.15, 0, 0], [3, 0, 0], [6, 0, 0]])
    component, centres = kind_instances(np.array([0, 1, 2]), prims)
    assert component[0] == component[1] != component[2]
    assert centres.shape == (2, 3)
    assert centres[component[0]] == pytest.approx([0.075, 0, 0])
    empty_component, empty_centres = kind_instances(np.array([], dtype=np.int64), prims)
    assert empty_component.size == 0 and empty_centres.shape == (0, 3)


def test_instance_posterior_follows_the_task_and_the_room():
    centres = np.array([[0.0, 0, 0], [4.0, 0, 0]])
    # Nothing known: both alike.
    assert instance_posterior(centres, 0, None, None) == pytest.approx(0.5)
    # The task's other steps are near instance 0: it is the likely one, instance 1 the unlikely.
    near = instance_posterior(centres, 0, np.array([0.5, 0, 0]), None)
    assert near > 0.9
    assert instance_posterior(centres, 1, np.array([0.5, 0, 0]), None) == pytest.approx(1 - near)
    # The named room's anchors are by instance 1 and the task centre half way: the room decides.
    anchors = np.array([[4.2, 0, 0], [9.0, 0, 0]])
    assert instance_posterior(centres, 1, np.array([2.0, 0, 0]), anchors) > 0.9
    # Penalties are capped: two far-off instances stay alike.
    far = np.array([[50.0, 0, 0], [-50.0, 0, 0]])
    assert instance_posterior(far, 0, np.zeros(3), None) == pytest.approx(0.5)


def test_features_carry_the_instance_evidence():
    x = _evidence(instances=4, instance_posterior=0.25).features()
    assert x.shape == (len(FEATURES),)
    f = dict(zip(FEATURES, x.tolist(), strict=True))
    assert f["log_instances"] == pytest.approx(np.log(4))
    assert f["instance_log_posterior"] == pytest.approx(np.log(0.251))
    assert f["log_instances_x_clarity"] == pytest.approx(np.log(4) * 0.9)
    assert f["instance_log_posterior_x_clarity"] == pytest.approx(np.log(0.251) * 0.9)
    # One instance (or none): nothing to tell apart.
    lone = dict(zip(FEATURES, _evidence(instances=1).features().tolist(), strict=True))
    assert lone["log_instances"] == 0.0 and lone["instance_log_posterior"] == pytest.approx(
        np.log(1.001)
    )


def test_a_file_with_the_legacy_features_reads_only_those(tmp_path):
    weights = tuple(0.1 * (k + 1) for k in range(len(LEGACY_FEATURES)))
    pair = ModePair(Logistic(weights, -0.3), Logistic((1.0,), 0.5))
    legacy = Calibration(models={"context": pair}, features=LEGACY_FEATURES)
    save_calibration(legacy, tmp_path / "old.json")
    doc = json.loads((tmp_path / "old.json").read_text())
    assert doc["features"] == list(LEGACY_FEATURES)
    again = load_calibration(tmp_path / "old.json")
    assert again.features == LEGACY_FEATURES
    x = _evidence(instances=5, instance_posterior=0.1).features()
    expected = 1 / (1 + np.exp(-(np.dot(weights, x[: len(LEGACY_FEATURES)]) - 0.3)))
    assert again.model("context").item_probability(x) == pytest.approx(expected)
    # The instance features change nothing for it.
    y = _evidence(instances=1, instance_posterior=1.0).features()
    assert again.model("context").item_probability(y) == pytest.approx(expected)
    # A file of all features does read them.
    full = Calibration(
        models={"context": ModePair(Logistic((0.0,) * 8 + (1.0, 0.0, 0.0), 0.0), pair.task)}
    )
    assert full.model("context").item_probability(x) == pytest.approx(
        1 / (1 + np.exp(-np.log(0.101)))
    )


@pytest.mark.parametrize(
    "features, message",
    [
        (["logit_raw", "no_such_feature"], "distinct names among"),
        (["logit_raw", "logit_raw"], "distinct names among"),
        ([], "non-empty list"),
        ("logit_raw", "non-empty list"),
    ],
)
def test_bad_feature_lists_are_refused(tmp_path, features, message):
    doc = Calibration(
        models={"context": ModePair(Logistic((0.1,) * len(FEATURES), 0.0), Logistic((1.0,), 0.0))}
    ).to_json()
    doc["features"] = features
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=message):
        load_calibration(tmp_path / "c.json")


def test_weights_must_match_the_files_features(tmp_path):
    doc = Calibration(
        models={"context": ModePair(Logistic((0.1,) * len(FEATURES), 0.0), Logistic((1.0,), 0.0))}
    ).to_json()
    doc["features"] = list(LEGACY_FEATURES)
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=f"{len(LEGACY_FEATURES)} finite weights"):
        load_calibration(tmp_path / "c.json")


def test_the_shipped_calibration_reads_the_instance_features():
    shipped = load_calibration()
    assert "log_instances" in shipped.features and "instance_log_posterior" in shipped.features


@pytest.fixture(scope="module")
def twin_house():
    """A twin-heavy gt house in grounding mode with the default row (its evidence and case)."""
    from ashita.backends.embedding import make_encoder
    from ashita.backends.llm import make_llm
    from ashita.eval.cases import build_house_cases
    from ashita.eval.methods import get_method
    from ashita.eval.world import HouseConfig, Setting
    from ashita.pipeline import Mode

    encoder = make_encoder()
    config = HouseConfig(twin_heavy=True)
    case = build_house_cases(2, config, encoder, "h", n_tasks=4, settings=(Setting.GT,))[0]
    llm = make_llm("offline", encoder_spec=encoder.spec)
    result = get_method("ashita").predict.run(case, llm, encoder, Mode.GROUNDING)
    return case, result


def test_pipeline_evidence_counts_the_kinds_instances(twin_house):
    case, result = twin_house
    from ashita.hierarchy.absence import same_kind

    evidence = result.assessment.evidence
    assert evidence
    several = 0
    for ev in evidence.values():
        assert ev.instances >= 0 and 0.0 < ev.instance_posterior <= 1.0
        if not ev.kind_match:
            # Its primitive is not of the item's kind: no instance of the kind to weigh it against.
            assert ev.instance_posterior == 1.0
            continue
        assert ev.instances >= 1
        if ev.instances == 1:
            assert ev.instance_posterior == 1.0
        else:
            several += 1
            assert ev.instance_posterior < 1.0
        # In gt the map's names are the objects' labels and an object's primitives touch: the
        # instances the map shows are the house's objects of the item's kind.
        assert ev.instances == sum(1 for o in case.objects if same_kind(ev.name, o.label))
    assert several > 0  # a twin-heavy house has items whose kind has several instances
    # The calibrated confidences are the shipped model's on these features.
    from ashita.hierarchy.calibration import load_calibration

    model = load_calibration().model("context")
    for _, sub in result.hierarchy.subtasks():
        for item in sub.items:
            if item.grounding is not None and item.id in evidence:
                p = model.item_probability(evidence[item.id].features())
                assert item.grounding.confidence == pytest.approx(p)


def test_pipeline_task_confidence_is_the_task_model(twin_house):
    _, result = twin_house
    from ashita.hierarchy.calibration import load_calibration

    evidence = result.assessment.evidence
    (clarity,) = {ev.clarity for ev in evidence.values()}  # a scene-level quantity
    model = load_calibration().model("context")
    checked = 0
    for task in result.hierarchy.without_null_task().tasks:
        if task.grounding is None:
            continue
        steps = [0.0 if s.target is None else s.target.confidence for s in task.subtasks]
        expected = model.task_probability(steps, clarity)
        assert task.grounding.confidence == pytest.approx(expected)
        checked += 1
    assert checked > 0
