"""The calibration's second stage: isotonic maps of the item and task logistics' log-odds per band
of scene clarity (`calibration.fit_isotonic`, `Monotone`, `BandedMap`), their file form, and their
fit in `benchmarks/calibrate.py` on a synthetic world whose reliability curve no logistic can
follow."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from ashita.errors import FormatError
from ashita.hierarchy.calibration import (
    FEATURES,
    TASK_FEATURES,
    BandedMap,
    Calibration,
    Logistic,
    ModePair,
    Monotone,
    expected_calibration_error,
    fit_isotonic,
    load_calibration,
    save_calibration,
)
from calibration_rows import synthetic_rows

_SPEC = importlib.util.spec_from_file_location(
    "calibrate", Path(__file__).parents[1] / "benchmarks" / "calibrate.py"
)
calibrate = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(calibrate)

CLARITY = FEATURES.index("scene_clarity")


def _brute_isotonic(z: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The least-squares non-decreasing fit by the max-min formula (O(n^3), small n only)."""
    order = np.argsort(z, kind="stable")
    t = y[order].astype(float)
    n = len(t)
    fit = np.array(
        [max(min(t[i : j + 1].mean() for j in range(k, n)) for i in range(k + 1)) for k in range(n)]
    )
    out = np.empty(n)
    out[order] = fit
    return out


def test_isotonic_is_the_least_squares_monotone_fit():
    rng = np.random.default_rng(3)
    z = rng.normal(size=40)
    y = (rng.random(40) < 1 / (1 + np.exp(-2 * z))).astype(float)
    m = fit_isotonic(z, y, floor=0.0)
    got = np.array([m(1 / (1 + np.exp(-v))) for v in z])
    assert got == pytest.approx(
        _brute_isotonic(z, y), abs=1e-5
    )  # (levels 0 and 1 are held at 1e-6 off)
    assert all(b >= a for a, b in zip(m.probabilities, m.probabilities[1:], strict=False))


def test_isotonic_levels_hold_min_count_outcomes_and_stay_monotone():
    rng = np.random.default_rng(4)
    z = rng.normal(size=2000)
    y = (rng.random(2000) < 1 / (1 + np.exp(-z))).astype(float)
    fine, coarse = fit_isotonic(z, y), fit_isotonic(z, y, min_count=200)
    assert len(coarse.logits) < len(fine.logits)
    levels = sorted(set(coarse.probabilities))
    assert len(levels) <= 2000 // 200
    p = np.array([coarse(1 / (1 + np.exp(-v))) for v in np.sort(z)])
    assert np.all(np.diff(p) >= 0)
    for level in levels:  # every level is the mean outcome of at least 200 of the points
        on = np.isclose(np.array([coarse(1 / (1 + np.exp(-v))) for v in z]), level)
        assert on.sum() >= 200
    # The mean outcome is kept (a level is the mean of its block).
    assert np.mean([coarse(1 / (1 + np.exp(-v))) for v in z]) == pytest.approx(y.mean(), abs=0.01)


def test_isotonic_floors_the_probabilities_and_refuses_no_data():
    m = fit_isotonic(np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.0, 1.0]), floor=0.01)
    assert min(m.probabilities) == 0.01 and max(m.probabilities) == 0.99
    with pytest.raises(ValueError, match="at least one"):
        fit_isotonic(np.zeros(0), np.zeros(0))


def test_a_banded_map_picks_its_band_by_clarity():
    low = Monotone((-1.0, 1.0), (0.2, 0.4))
    high = Monotone((-1.0, 1.0), (0.6, 0.9))
    bands = BandedMap((0.0, 0.92), (low, high))
    p = 0.5  # log-odds 0: halfway between the knots
    assert bands(p, 0.84) == pytest.approx(0.3)
    assert bands(p, 1.0) == pytest.approx(0.75)
    assert bands(p, -0.5) == pytest.approx(0.3)  # below the first start: the first band
    # Beyond the last knot: the first stage's log-odds shifted to meet the last level (continuous,
    # increasing); likewise below the first.
    shift = np.log(0.9 / 0.1) - 1.0
    assert bands(0.95, 1.0) == pytest.approx(1 / (1 + np.exp(-(np.log(19) + shift))))
    assert bands(1 / (1 + np.exp(-1.0)), 1.0) == pytest.approx(0.9)
    assert bands(0.999, 1.0) > bands(0.95, 1.0) > 0.9
    assert bands(0.01, 0.84) < 0.2


def _pair_with_maps() -> ModePair:
    item = Logistic((1.0,) + (0.0,) * (len(FEATURES) - 1), 0.0)
    task = Logistic((1.0, 0.0, 0.0), 0.0)
    item_map = BandedMap((0.0, 0.92), (Monotone((0.0,), (0.3,)), Monotone((-2.0, 2.0), (0.1, 0.7))))
    task_map = BandedMap((0.0,), (Monotone((-3.0, 0.0), (0.05, 0.5)),))
    return ModePair(item, task, item_map=item_map, task_map=task_map)


def test_the_pair_applies_its_second_stages(tmp_path):
    cal = Calibration(models={"context": _pair_with_maps()}, task_features=TASK_FEATURES)
    save_calibration(cal, tmp_path / "c.json")
    again = load_calibration(tmp_path / "c.json")
    assert again.to_json() == cal.to_json()
    pair = again.model("context")
    x = np.zeros(len(FEATURES))
    x[CLARITY] = 1.0  # logistic: 0.5, log-odds 0, halfway on the high band's map
    assert pair.item_probability(x) == pytest.approx(0.4)
    x[CLARITY] = 0.84
    assert pair.item_probability(x) == pytest.approx(0.3)
    # The task map reads the scene's clarity: it must be given.
    with pytest.raises(ValueError, match="clarity"):
        pair.task_probability([0.5])
    z = np.log(0.5)  # the summed log of one step at 0.5, weight 1: sigmoid(z) = 1/3
    expected = np.interp(
        np.log((1 / (1 + np.exp(-z))) / (1 - 1 / (1 + np.exp(-z)))), [-3, 0], [0.05, 0.5]
    )
    assert pair.task_probability([0.5], 1.0) == pytest.approx(expected)


def test_files_without_second_stages_read_the_logistic_alone(tmp_path):
    pair = _pair_with_maps()
    doc = Calibration(models={"context": pair}, task_features=TASK_FEATURES).to_json()
    del doc["models"]["context"]["item_map"], doc["models"]["context"]["task_map"]
    (tmp_path / "old.json").write_text(json.dumps(doc))
    old = load_calibration(tmp_path / "old.json").model("context")
    assert old.item_map is None and old.task_map is None
    x = np.zeros(len(FEATURES))
    x[CLARITY] = 1.0
    assert old.item_probability(x) == pytest.approx(0.5)


@pytest.mark.parametrize(
    "bands, message",
    [
        ([], "non-empty list of bands"),
        ("0.5", "non-empty list of bands"),
        ([{"clarity_from": 0.0, "logits": [0.0, 1.0], "probabilities": [0.5]}], "equal, non-empty"),
        (
            [{"clarity_from": 0.0, "logits": [1.0, 0.0], "probabilities": [0.1, 0.2]}],
            "non-decreasing",
        ),
        (
            [{"clarity_from": 0.0, "logits": [0.0, 1.0], "probabilities": [0.3, 0.2]}],
            "non-decreasing",
        ),
        ([{"clarity_from": 0.0, "logits": [0.0], "probabilities": [1.5]}], "in \\[0, 1\\]"),
        ([{"clarity_from": "x", "logits": [0.0], "probabilities": [0.5]}], "finite clarity_from"),
        (
            [{"clarity_from": 0.0, "logits": [float("nan")], "probabilities": [0.5]}],
            "not valid JSON",
        ),
        (
            [
                {"clarity_from": 0.5, "logits": [0.0], "probabilities": [0.5]},
                {"clarity_from": 0.5, "logits": [0.0], "probabilities": [0.5]},
            ],
            "must increase",
        ),
    ],
)
def test_bad_second_stages_are_refused(tmp_path, bands, message):
    doc = Calibration(models={"context": _pair_with_maps()}, task_features=TASK_FEATURES).to_json()
    doc["models"]["context"]["item_map"] = bands
    (tmp_path / "c.json").write_text(json.dumps(doc, allow_nan=True))
    with pytest.raises(FormatError, match=message):
        load_calibration(tmp_path / "c.json")


def _true_probability(x0: float, clarity: float) -> float:
    """A reliability curve no logistic in x0 follows: flat, then a steep rise, then flat again, and
    another level on the noisy maps."""
    base = 0.25 + 0.5 / (1 + np.exp(-6 * x0))
    return base if clarity == 1.0 else 0.8 * base


def _kinked_rows(houses: int, seed: int):
    return synthetic_rows(
        houses, seed, lambda rng, setting: rng.normal(0.0, 1.0), _true_probability
    )


@pytest.fixture(scope="module")
def kinked():
    return calibrate.fit_mode(_kinked_rows(48, 0), repeats=1)


def test_the_second_stage_follows_what_the_logistic_cannot(kinked):
    pair, info = kinked
    # The item model keeps its second stage (it lowers the held-out log-loss); the task model keeps
    # one exactly when that lowers its own.
    assert pair.item_map is not None and info["second_stage"]["steps"] is True
    assert info["second_stage"]["clarity_from"] == pytest.approx([0.0, 0.92])
    other = "_steps_stage_only" if pair.task_map is not None else "_both_stages"
    assert (pair.task_map is not None) == info["second_stage"]["tasks"]
    assert info["held_out_log_loss_1"]["tasks"] < info["held_out_log_loss_1" + other]["tasks"]
    held, alone = info["ece_steps_4fold_held_out"], info["ece_steps_4fold_held_out_logistic_only"]
    assert info["held_out_log_loss_1"]["steps"] < info["held_out_log_loss_1_logistic_only"]["steps"]
    loss = info["log_loss_steps_4fold_held_out"]
    loss_alone = info["log_loss_steps_4fold_held_out_logistic_only"]
    for setting in ("gt", "realistic"):
        assert held[setting] < alone[setting]
        assert loss[setting] < loss_alone[setting]
    # On fresh rows the fitted steps are near the true curve, and closer than the logistic alone.
    fresh = _kinked_rows(8, 1)
    truth = np.array([_true_probability(x[0], x[CLARITY]) for x, *_ in fresh])
    got = np.array([pair.item_probability(x) for x, *_ in fresh])
    alone_pair = ModePair(pair.item, pair.task)
    logistic = np.array([alone_pair.item_probability(x) for x, *_ in fresh])
    # (about 0.037 against the logistic's 0.074: a step function of ~40-outcome levels)
    assert np.mean(np.abs(got - truth)) < 0.05
    assert np.mean(np.abs(got - truth)) < 0.6 * np.mean(np.abs(logistic - truth))
    right = np.array([r[1] for r in fresh])
    assert expected_calibration_error(got, right) < 0.06


def test_the_bands_come_from_the_settings_clarity():
    clarity = np.array([1.0, 1.0, 0.84, 0.83, 0.85])
    settings = np.array(["gt", "gt", "realistic", "realistic", "realistic"])
    assert calibrate.clarity_starts(clarity, settings) == pytest.approx((0.0, 0.92))
    assert calibrate.clarity_starts(clarity[:2], settings[:2]) == (0.0,)
    assert calibrate.level_count(2500) == 50 and calibrate.level_count(0) == 1
