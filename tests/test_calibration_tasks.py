"""The task model's inputs: the summed log step probability and, in files that name them, the
scene's clarity and its product with the summed log (`calibration.TASK_FEATURES`); files without a
`"task_features"` list stay valid and read the summed log alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ashita.errors import FormatError
from ashita.hierarchy.calibration import (
    FEATURES,
    LEGACY_TASK_FEATURES,
    TASK_FEATURES,
    Calibration,
    Logistic,
    ModePair,
    load_calibration,
    save_calibration,
    task_vector,
)

ITEM = Logistic((0.1,) * len(FEATURES), 0.0)


def _sigmoid(z: float) -> float:
    return 1 / (1 + np.exp(-z))


def test_task_vector_by_hand():
    # An ungrounded step counts as probability 0, floored at 1e-4.
    v = task_vector([0.5, 0.8, 0.0], 0.84)
    log_all = np.log(0.5) + np.log(0.8) + np.log(1e-4)
    assert v == pytest.approx([log_all, 0.84, 0.84 * log_all])


def test_a_file_without_task_features_reads_the_summed_log(tmp_path):
    doc = Calibration(models={"context": ModePair(ITEM, Logistic((0.7,), -0.4))}).to_json()
    del doc["task_features"]  # as written before the list existed
    (tmp_path / "old.json").write_text(json.dumps(doc))
    old = load_calibration(tmp_path / "old.json")
    assert old.task_features == LEGACY_TASK_FEATURES
    pair = old.model("context")
    expected = _sigmoid(0.7 * (np.log(0.5) + np.log(0.9)) - 0.4)
    assert pair.task_probability([0.5, 0.9]) == pytest.approx(expected)
    # Clarity is not among its inputs: it changes nothing.
    assert pair.task_probability([0.5, 0.9], 0.84) == pytest.approx(expected)
    assert pair.task_probability([]) == 0.0


def test_a_clarity_task_model_reads_the_scene(tmp_path):
    task = Logistic((0.3, 4.0, 0.4), -4.2)
    cal = Calibration(models={"context": ModePair(ITEM, task)}, task_features=TASK_FEATURES)
    save_calibration(cal, tmp_path / "c.json")
    again = load_calibration(tmp_path / "c.json")
    assert again.to_json() == cal.to_json()
    assert json.loads((tmp_path / "c.json").read_text())["task_features"] == list(TASK_FEATURES)
    pair = again.model("context")
    steps = [0.6, 0.7]
    log_all = np.log(0.6) + np.log(0.7)
    for clarity in (1.0, 0.84):
        z = 0.3 * log_all + 4.0 * clarity + 0.4 * log_all * clarity - 4.2
        assert pair.task_probability(steps, clarity) == pytest.approx(_sigmoid(z))
    assert pair.task_probability(steps, 1.0) > pair.task_probability(steps, 0.84)
    with pytest.raises(ValueError, match="clarity"):
        pair.task_probability(steps)
    # A subset in another order reads those inputs in that order.
    sub = Calibration(
        models={"context": ModePair(ITEM, Logistic((2.0, 0.5), 0.0))},
        task_features=("scene_clarity", "log_product"),
    )
    assert sub.model("context").task_probability(steps, 0.9) == pytest.approx(
        _sigmoid(2.0 * 0.9 + 0.5 * log_all)
    )


@pytest.mark.parametrize(
    "names, message",
    [
        (["log_product", "no_such_input"], "task_features must be"),
        (["log_product", "log_product"], "task_features must be"),
        ([], "task_features must be"),
        ("log_product", "task_features must be"),
        (list(TASK_FEATURES), "needs 3 finite weights"),
    ],
)
def test_bad_task_feature_lists_are_refused(tmp_path, names, message):
    doc = Calibration(models={"context": ModePair(ITEM, Logistic((1.0,), 0.0))}).to_json()
    doc["task_features"] = names
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=message):
        load_calibration(tmp_path / "c.json")


def test_the_shipped_task_models_read_the_scene():
    shipped = load_calibration()
    assert shipped.task_features == TASK_FEATURES
    for mode in ("context", "paper"):
        pair = shipped.model(mode)
        assert len(pair.task.weights) == len(TASK_FEATURES)
        # More likely right when the steps are: non-decreasing in every step's probability (a
        # second stage's isotonic levels are flat between knots), and far apart, increasing.
        for clarity in (1.0, 0.84):
            high, mid = (
                pair.task_probability([0.9, 0.9], clarity),
                pair.task_probability([0.9, 0.5], clarity),
            )
            assert high >= mid > pair.task_probability([0.9, 0.02], clarity)
