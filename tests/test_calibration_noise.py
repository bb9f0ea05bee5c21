"""The ECE's noise floor over suites of whole houses (`house_bootstrap_ece`), and the fit of
`benchmarks/calibrate.py` (item and task models, repeated house-level cross-validation, noise
floor) on synthetic rows whose probabilities are known."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from ashita.hierarchy.calibration import expected_calibration_error, house_bootstrap_ece
from calibration_rows import synthetic_rows

_SPEC = importlib.util.spec_from_file_location(
    "calibrate", Path(__file__).parents[1] / "benchmarks" / "calibrate.py"
)
calibrate = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(calibrate)


def test_bootstrap_draws_whole_houses():
    # House a: confident and right, house b: confident and wrong. A one-house suite is one or the
    # other, never a mix (ECE exactly 0.1 or 0.9); two-house suites also give 0.4.
    conf = [0.9] * 10 + [0.9] * 10
    right = [True] * 10 + [False] * 10
    houses = ["a"] * 10 + ["b"] * 10
    one = house_bootstrap_ece(conf, right, houses, n_houses=1, draws=200)
    assert set(np.round(one, 6).tolist()) == {0.1, 0.9}
    two = house_bootstrap_ece(conf, right, houses, n_houses=2, draws=200)
    assert set(np.round(two, 6).tolist()) == {0.1, 0.4, 0.9}
    again = house_bootstrap_ece(conf, right, houses, n_houses=2, draws=200)
    assert np.array_equal(two, again)  # seeded


def test_noise_floor_of_a_calibrated_predictor_shrinks_with_the_suite():
    rng = np.random.default_rng(3)
    conf = rng.uniform(0.2, 0.9, 40 * 30)
    houses = np.repeat([f"h{i}" for i in range(40)], 30)
    small = house_bootstrap_ece(conf, None, houses, n_houses=4, draws=300)
    large = house_bootstrap_ece(conf, None, houses, n_houses=40, draws=300)
    # Binned ECE of a perfectly calibrated predictor is biased upwards, more so on fewer rows.
    assert 0.0 < large.mean() < small.mean()
    assert small.mean() > 0.05 > large.mean()
    # A miscalibrated predictor's own ECE stays far above that floor.
    wrong = rng.random(len(conf)) < conf - 0.2
    own = house_bootstrap_ece(conf, wrong, houses, n_houses=40, draws=100)
    assert own.mean() > 0.15 > large.mean() + 0.1


def _rows(houses: int = 24, tasks: int = 12, steps: int = 3, seed: int = 0):
    """Steps whose logit_raw is their true log-odds, the other features noise, independent steps
    (a task is right when all its steps are)."""
    return synthetic_rows(
        houses,
        seed,
        lambda rng, setting: rng.normal(0.5 if setting == "gt" else -0.5, 1.5),
        lambda z, clarity: 1 / (1 + np.exp(-z)),
        tasks,
        steps,
    )


@pytest.fixture(scope="module")
def fitted():
    # The logistics alone: in this world they are the true model (the second stages are tested in
    # test_calibration_second_stage.py, on a world no logistic can follow).
    return calibrate.fit_mode(_rows(), repeats=3, second_stage=False)


def test_fit_mode_recovers_independent_steps(fitted):
    pair, info = fitted
    # The item model finds the log-odds feature; the task model, on the summed log step
    # probability, follows the product of the steps' true probabilities.
    assert pair.item.weights[0] == pytest.approx(1.0, abs=0.15)
    rows = _rows(houses=4, seed=1)
    truth: dict[str, list[float]] = {}
    steps: dict[str, list[float]] = {}
    for x, _, task, _, _ in rows:
        truth.setdefault(task, []).append(1 / (1 + np.exp(-x[0])))
        steps.setdefault(task, []).append(pair.item_probability(x))
    clarity = {t: 1.0 if "-gt/" in t else 0.84 for t in truth}
    gap = [abs(pair.task_probability(steps[t], clarity[t]) - np.prod(truth[t])) for t in truth]
    assert np.mean(gap) < 0.03  # a heavily shrunk slope (L2 100) is 0.051 off
    assert info["task_l2"] == calibrate.TASK_L2
    held = info["ece_tasks_4fold_held_out_mean_of_3"]
    assert held["gt"] < 0.05 and held["realistic"] < 0.05
    assert info["log_loss_tasks_4fold_held_out"]["pooled"] < 0.6


def test_fit_mode_reports_the_noise_floor(fitted):
    _, info = fitted
    floor = info[f"ece_noise_floor_{calibrate.SUITE_HOUSES}_houses"]
    for level in ("steps", "tasks"):
        for setting in ("gt", "realistic"):
            f = floor[level][setting]
            assert 0.0 < f["perfect_mean"] < f["perfect_p90"] < 0.2
            assert 0.0 <= f["perfect_share_le_0.05"] <= 1.0
    # On calibrated synthetic rows the model's own ECE at the reported suite's size is about the floor.
    steps = floor["steps"]["gt"]
    assert steps["perfect_mean"] - 0.01 < steps["model_mean"] < steps["perfect_mean"] + 0.03
    assert set(info["ece_steps_4fold_held_out_mean_of_3"]) == {"gt", "realistic", "pooled"}


def test_expected_calibration_error_is_the_bootstrap_unit():
    # One house drawn once is that house's own ECE.
    conf = [0.2, 0.4, 0.6, 0.8]
    right = [False, True, True, True]
    out = house_bootstrap_ece(conf, right, ["a"] * 4, n_houses=1, draws=3)
    assert np.allclose(out, expected_calibration_error(conf, right))


def test_ece_if_calibrated_draws_outcomes_from_the_confidences():
    from ashita.hierarchy.calibration import ece_if_calibrated

    rng = np.random.default_rng(1)
    conf = rng.uniform(0.3, 0.9, 330)
    floor = ece_if_calibrated(conf, draws=200, seed=4)
    # The same draws scored one by one with the report's own ECE.
    hits = np.random.default_rng(4).random((200, conf.size)) < conf
    assert np.allclose(floor, [expected_calibration_error(conf, h) for h in hits])
    # Certain confidences leave nothing to chance; more rows, a lower floor.
    assert np.all(ece_if_calibrated([0.0, 1.0, 1.0], draws=20) == 0.0)
    big = ece_if_calibrated(rng.uniform(0.3, 0.9, 3300), draws=200)
    assert big.mean() < floor.mean() / 2
    assert ece_if_calibrated([]).size == 0


def test_the_bench_report_prints_the_floor_beside_the_ece():
    from ashita.eval.report import calibration_summary

    rng = np.random.default_rng(2)
    conf = rng.uniform(0.3, 0.9, 300)
    records = {"steps": [(float(c), bool(rng.random() < c)) for c in conf], "tasks": []}
    s = calibration_summary(records)
    assert 0.02 < s["steps"]["ece_if_calibrated"] < s["steps"]["ece_if_calibrated_p90"] < 0.1
    assert s["tasks"]["ece_if_calibrated"] is None and s["tasks"]["ece"] is None
