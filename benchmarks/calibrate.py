"""Fit the shipped confidence calibration (`src/ashita/hierarchy/calibration.json`) on the DEV suite.

    python benchmarks/calibrate.py [--seed 1] [--houses 3] [--features NAMES|legacy]
        [--task-features NAMES|legacy] [--no-second-stage] [--out ...]
    python benchmarks/calibrate.py --kind [--seed 1] [--houses 24] [--out ...]

(shipped: `--houses 96` for both; the default stage's `build_suite(quick=True)` houses are the
full suite's, house for house, so 24 quick houses are the full dev suite's first 24)

Item and task models (default stage): runs the default pipeline in grounding mode (tasks and
subtasks given, items from the offline LLM) on the dev suite (seed 1; the reported suite is seed 0)
in both grounding modes with calibration off, collects each step's target evidence and whether the
step is right (target inside the reference object), fits the item model (logistic on
`calibration.FEATURES`, or the `--features` named; the file records them), then the task model on
the calibrated steps (P(all steps right)). Prints dev ECE per setting in-sample and held out by a
house-level 4-fold cross-validation (both models fitted on the other houses; the fixed partition
and the mean over `REPEATS` partitions), the held-out log-loss, and the noise floor of a 12-house
suite (`noise_floor`: the ECE a perfectly calibrated predictor with the held-out confidences shows
on 12 houses drawn from these, and this model's own). The task model is a logistic on
`calibration.TASK_FEATURES` (the summed log step probability, the scene's clarity and their
product: a slope and level per kind of scene), or the `--task-features` named. Each logistic gets
a second stage (`--no-second-stage`: none): an isotonic map of its log-odds per band of scene
clarity (`calibration.BandedMap`), fitted to log-odds cross-fitted over house folds, so that the
confidences follow a reliability curve a logistic cannot; the task logistic is fitted on those
cross-fitted step probabilities. The held-out figures are printed with the second stages and,
beside them (`..._logistic_only`), without. A file's kind models are kept when the features are
the same, else dropped (refit `--kind`).

Kind models (`--kind`): runs the bench's rows `ashita` (context grounding) and `ashita-paper`
(paper grounding) in task-analysis mode with the calibration in `--out` on the first `--houses`
houses of the dev suite, collects every grounded item's evidence features and whether it lies on an
object of its kind (`report.items_on_their_kind`, the bench report's items criterion), fits the
kind model (logistic on the file's features) and writes it into `--out` beside the item and task
models, which it leaves as they are. Prints dev ECE of the item confidence and of the kind
probability (in-sample, and held out by a house-level 4-fold cross-validation, as above) and the
noise floor of the held-out kind probabilities (floored at the item confidence, as reported).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.eval.cases import SuiteConfig, build_suite, grounding_query
from ashita.eval.metrics import score_grounding_case
from ashita.hierarchy.absence import AbsenceConfig
from ashita.hierarchy.calibration import (
    FEATURES,
    LEGACY_FEATURES,
    LEGACY_TASK_FEATURES,
    TASK_FEATURES,
    BandedMap,
    Calibration,
    Logistic,
    ModePair,
    expected_calibration_error,
    fit_isotonic,
    fit_logistic,
    house_bootstrap_ece,
    load_calibration,
    save_calibration,
    task_vector,
)
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode, PipelineConfig, run_pipeline


def collect(cases, strategy: str, encoder, llm, wordbank):
    """Per step: (features, right, task id, house, setting); features None for a step without a
    target."""
    config = PipelineConfig(
        scene=SceneUpdateConfig(grounding=GroundingStrategy(strategy)),
        absence=AbsenceConfig(calibrate=False),
    )
    rows = []
    for case in cases:
        start = grounding_query(case).hierarchy
        result = run_pipeline(
            case.primitives, start, encoder, llm, config, mode=Mode.GROUNDING, wordbank=wordbank
        )
        right = {
            o.step_id: o.correct for o in score_grounding_case(result.hierarchy, case).outcomes
        }
        evidence = result.assessment.evidence if result.assessment else {}
        where = (case.name.split("-")[0], case.setting.value)
        for task, sub in result.hierarchy.subtasks():
            target = sub.target
            named = sub.target_item
            if target is None:
                rows.append((None, False, f"{case.name}/{task.id}", *where))
                continue
            item = named or max(
                (i for i in sub.items if i.grounding is not None),
                key=lambda i: i.grounding.confidence,
            )
            ev = evidence.get(item.id)
            if ev is None:
                continue
            rows.append(
                (ev.features(), bool(right.get(sub.id, False)), f"{case.name}/{task.id}", *where)
            )
        print(f"  {strategy} {case.name}: {len(rows)} steps so far", flush=True)
    return rows


def _task_rows(rows, p):
    """Per task (sorted keys): its full `TASK_FEATURES` vector (`task_vector`: the summed log step
    probability, an untargeted step counting as 0, the scene's clarity, their product), whether all
    steps are right, its house and setting; `p` the grounded steps' probabilities in row order. The
    scene's clarity is that of any of its case's grounded steps (the same for all of them; the
    median over all rows for a case without one)."""
    by_task: dict[str, list[float]] = {}
    task_right: dict[str, bool] = {}
    where: dict[str, tuple[str, str]] = {}
    clarity: dict[str, float] = {}
    k = 0
    for x_row, y_row, task, house, setting in rows:
        where[task] = (house, setting)
        if x_row is None:
            by_task.setdefault(task, []).append(0.0)
            task_right[task] = False
            continue
        clarity.setdefault(task.split("/")[0], float(x_row[CLARITY]))
        by_task.setdefault(task, []).append(float(p[k]))
        task_right[task] = task_right.get(task, True) and y_row
        k += 1
    tasks = sorted(by_task)
    fallback = float(np.median(list(clarity.values()))) if clarity else 1.0
    x = np.array(
        [task_vector(by_task[t], clarity.get(t.split("/")[0], fallback)) for t in tasks],
        dtype=float,
    ).reshape(len(tasks), len(TASK_FEATURES))
    t_y = np.array([task_right[t] for t in tasks], dtype=float)
    houses = np.array([where[t][0] for t in tasks])
    settings = np.array([where[t][1] for t in tasks])
    return x, t_y, houses, settings


CLARITY = FEATURES.index("scene_clarity")
ITEM_L2 = 1.0
"""L2 penalty of the item and kind models (on standardised features)."""
TASK_L2 = 0.1
"""L2 penalty of the task model (on standardised inputs)."""


def level_count(n: int) -> int:
    """The fewest outcomes behind one level of a second stage's isotonic map fitted to `n`
    outcomes (`fit_isotonic`'s `min_count`): the square root of n, the usual choice of histogram
    bins (on the dev rows, about 50 for a band's steps and 24 for its tasks; the held-out log-loss
    of both is within 0.002 of its best over 1, 25, 50, 75, 100 and 200)."""
    return max(1, int(round(np.sqrt(n))))


SECOND_STAGE_FOLDS = 4
"""House folds of the cross-fitted log-odds the second stages are fitted to."""
REPEATS = 10
"""House partitions of the repeated cross-validation (the first is the fixed one)."""
SUITE_HOUSES = 26
"""Houses of the reported suite: the size the noise floor is estimated for."""


def _partitions(names: list[str], folds: int, repeats: int, seed: int = 0) -> list[list[list[str]]]:
    """House folds: the fixed partition (every `folds`-th house), then `repeats` - 1 random ones."""
    rng = np.random.default_rng(seed)
    out = []
    for r in range(repeats):
        order = names if r == 0 else [names[i] for i in rng.permutation(len(names))]
        out.append([order[f::folds] for f in range(folds)])
    return out


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(np.asarray(p, dtype=np.float64), 1e-12, 1 - 1e-12)
    return np.log(q / (1 - q))


def clarity_starts(clarity: np.ndarray, settings: np.ndarray) -> tuple[float, ...]:
    """The second stage's clarity bands: 0, then the midpoints between consecutive settings' median
    clarity (dev: gt maps at 1.0, realistic ones about 0.84, so bands from 0 and from 0.92)."""
    medians = sorted({float(np.median(clarity[settings == s])) for s in set(settings.tolist())})
    mids = [(a + b) / 2 for a, b in zip(medians, medians[1:], strict=False)]
    return (0.0, *[m for m in mids if m > 0.0])


def fit_banded(z: np.ndarray, y: np.ndarray, clarity: np.ndarray, starts) -> BandedMap:
    """An isotonic map of log-odds `z` to outcomes `y` per clarity band (bands without rows are
    left out; the first kept one also holds below its start)."""
    band = np.maximum(np.searchsorted(np.asarray(starts), clarity, side="right") - 1, 0)
    kept = [k for k in range(len(starts)) if np.any(band == k)]
    maps = tuple(
        fit_isotonic(z[band == k], y[band == k], min_count=level_count(int(np.sum(band == k))))
        for k in kept
    )
    return BandedMap(tuple(float(starts[k]) for k in kept), maps)


class Stages(NamedTuple):
    """The fitted models of one mode: item and task logistics and their second stages (None:
    the logistics alone)."""

    item: Logistic
    task: Logistic
    item_map: BandedMap | None
    task_map: BandedMap | None

    def steps(self, x: np.ndarray, clarity: np.ndarray) -> np.ndarray:
        p = np.array([self.item(v) for v in x])
        if self.item_map is None:
            return p
        return np.array([self.item_map(q, c) for q, c in zip(p, clarity, strict=True)])

    def tasks(self, t_full: np.ndarray, task_cols) -> np.ndarray:
        p = np.array([self.task(v) for v in t_full[:, task_cols]])
        if self.task_map is None:
            return p
        return np.array([self.task_map(q, c) for q, c in zip(p, t_full[:, 1], strict=True)])


def _cross_fitted(model: Logistic, x, y, houses, names: list[str], l2: float) -> np.ndarray:
    """Log-odds of every row: those of the houses `names` cross-fitted over `SECOND_STAGE_FOLDS`
    folds of them (each fold's from a logistic fitted on the other folds' rows), the others'
    (and all, with fewer than two houses) from `model`, fitted on all of them."""
    z = _logit(np.array([model(v) for v in x]))
    k = min(SECOND_STAGE_FOLDS, len(names))
    if k < 2:
        return z
    train = np.isin(houses, names)
    for f in range(k):
        inner = np.isin(houses, names[f::k])
        fold = fit_logistic(x[train & ~inner], y[train & ~inner], l2=l2)
        z[inner] = _logit(np.array([fold(v) for v in x[inner]]))
    return z


def fit_stages(
    rows, x, y, houses, clarity, train, task_cols, starts, second_stage=(True, True)
) -> Stages:
    """Item and task models fitted on the rows of the houses `train` (names).

    `second_stage`: (the item model has one, the task model has one). The item logistic is fitted
    on those rows. With its second stage, its log-odds are cross-fitted
    over `SECOND_STAGE_FOLDS` folds of those houses (each fold's from a logistic fitted on the
    others) and an isotonic map per clarity band (`fit_banded`) is fitted to them. The task
    logistic is fitted on task rows whose step probabilities are those cross-fitted ones (so the
    task model sees steps as uncertain as unseen houses' are), and its second stage likewise."""
    names = sorted(set(train))
    tr = np.isin(houses, names)
    item = fit_logistic(x[tr], y[tr], l2=ITEM_L2)
    z = _cross_fitted(item, x, y, houses, names, ITEM_L2)
    item_stage, task_stage = second_stage
    item_map = fit_banded(z[tr], y[tr], clarity[tr], starts) if item_stage else None
    p = 1 / (1 + np.exp(-z))
    if item_map is not None:
        p = np.array([item_map(q, c) for q, c in zip(p, clarity, strict=True)])
    t_full, t_y, t_houses, _ = _task_rows(rows, p)
    t_tr = np.isin(t_houses, names)
    t_x = t_full[:, task_cols]
    task = fit_logistic(t_x[t_tr], t_y[t_tr], l2=TASK_L2)
    task_map = None
    if task_stage:
        t_z = _cross_fitted(task, t_x, t_y, t_houses, names, TASK_L2)
        task_map = fit_banded(t_z[t_tr], t_y[t_tr], t_full[t_tr, 1], starts)
    return Stages(item, task, item_map, task_map)


def _held_out(rows, x, y, houses, clarity, t_houses, partition, task_cols, starts, second_stage):
    """Held-out step and task probabilities of one house partition (all models fitted on the
    other folds' houses, `fit_stages`; a test task's steps are its held-out step probabilities)."""
    held, t_held = np.zeros(len(y)), np.zeros(len(t_houses))
    everyone = sorted(set(houses.tolist()))
    for test_houses in partition:
        test = np.isin(houses, test_houses)
        train = [h for h in everyone if h not in set(test_houses)]
        stages = fit_stages(rows, x, y, houses, clarity, train, task_cols, starts, second_stage)
        fold_p = stages.steps(x, clarity)  # the task rows sum every step
        t_full = _task_rows(rows, fold_p)[0]
        t_test = np.isin(t_houses, test_houses)
        held[test] = fold_p[test]
        t_held[t_test] = stages.tasks(t_full, task_cols)[t_test]
    return held, t_held


def noise_floor(
    p: np.ndarray, y: np.ndarray, houses: np.ndarray, settings: np.ndarray, n_houses: int
) -> dict[str, dict[str, float]]:
    """Per setting, over suites of `n_houses` houses drawn from these (`house_bootstrap_ece`):
    the ECE of a perfectly calibrated predictor with these confidences (mean, 90th percentile,
    share of suites at <= 0.05) and that of these very predictions against their outcomes."""
    out = {}
    for s in sorted(set(settings.tolist())):
        m = settings == s
        perfect = house_bootstrap_ece(p[m], None, houses[m], n_houses)
        model = house_bootstrap_ece(p[m], y[m], houses[m], n_houses)
        out[s] = {
            "perfect_mean": float(perfect.mean()),
            "perfect_p90": float(np.percentile(perfect, 90)),
            "perfect_share_le_0.05": float(np.mean(perfect <= 0.05)),
            "model_mean": float(model.mean()),
            "model_p90": float(np.percentile(model, 90)),
            "model_share_le_0.05": float(np.mean(model <= 0.05)),
        }
    return out


def _mean_of(dicts: list[dict[str, float | None]]) -> dict[str, float]:
    return {k: float(np.mean([d[k] or 0.0 for d in dicts])) for k in dicts[0]}


VARIANTS = {"": (True, True), "_steps_stage_only": (True, False), "_logistic_only": (False, False)}
"""Second stages (item, task) compared by `fit_mode`, by the suffix of their held-out figures."""


def fit_mode(
    rows,
    columns=None,
    folds: int = 4,
    repeats: int = REPEATS,
    task_columns=None,
    second_stage: bool = True,
):
    """Item model (on `columns` of the features, default all) and task model (on `task_columns` of
    `TASK_FEATURES`, default all) on all rows (`fit_stages`), and dev ECE in-sample and held out
    by a house-level `folds`-fold cross-validation (all models fitted on the other houses' rows),
    per setting and pooled: on the fixed partition, and averaged over `repeats` partitions (the
    fixed one and random ones); the noise floor of a suite of `SUITE_HOUSES` houses from the fixed
    partition's held-out probabilities.

    With `second_stage`, the held-out figures are computed for each of `VARIANTS` (both second
    stages, the item model's alone, none) and each model keeps its second stage only where that
    lowers its held-out log-loss (mean over the partitions, summed over the settings): the item
    model's against none, then the task model's given the item model's choice (no task stage
    without an item stage). The figures of the choice carry no suffix, the others theirs."""
    grounded = [r for r in rows if r[0] is not None]
    cols = list(range(len(grounded[0][0]))) if columns is None else list(columns)
    full = np.stack([r[0] for r in grounded])
    x = full[:, cols]
    clarity = full[:, CLARITY]
    y = np.array([r[1] for r in grounded], dtype=float)
    houses = np.array([r[3] for r in grounded])
    settings = np.array([r[4] for r in grounded])
    raw = 1 / (1 + np.exp(-x[:, 0])) if cols[0] == 0 else np.full(len(y), np.nan)
    names = sorted(set(houses.tolist()))
    starts = clarity_starts(clarity, settings)
    task_cols = list(range(len(TASK_FEATURES))) if task_columns is None else list(task_columns)
    _, t_y, t_houses, t_settings = _task_rows(rows, np.zeros(len(y)))  # outcomes, whatever p
    folds = min(folds, len(names))
    if not second_stage:
        variants = {"": (False, False)}
    elif folds < 2:
        variants = {"": VARIANTS[""]}  # no held-out houses to choose on
    else:
        variants = VARIANTS
    held_out: dict[str, dict[str, object]] = {}
    for suffix, stage in variants.items():
        if folds < 2:
            break
        runs = [
            _held_out(rows, x, y, houses, clarity, t_houses, part, task_cols, starts, stage)
            for part in _partitions(names, folds, max(repeats, 1))
        ]
        held_out[suffix] = _held_out_info(
            runs, folds, y, houses, settings, t_houses, t_settings, t_y
        )
    chosen = _choose(held_out) if len(variants) > 1 else variants[""]
    stages = fit_stages(rows, x, y, houses, clarity, names, task_cols, starts, chosen)
    p = stages.steps(x, clarity)
    t_full = _task_rows(rows, p)[0]
    t_p = stages.tasks(t_full, task_cols)
    info: dict[str, object] = {
        "steps": len(grounded),
        "step_accuracy": float(y.mean()),
        "ece_raw": expected_calibration_error(raw, y) if cols[0] == 0 else None,
        "ece_steps": _ece_by_setting(p, y, settings),
        "tasks": len(t_y),
        "task_features": [TASK_FEATURES[c] for c in task_cols],
        "task_l2": TASK_L2,
        "second_stage": {
            "steps": chosen[0],
            "tasks": chosen[1],
            "clarity_from": list(starts),
            "folds": SECOND_STAGE_FOLDS,
        },
        "ece_tasks_product": expected_calibration_error(np.exp(t_full[:, 0]), t_y),
        "ece_tasks": _ece_by_setting(t_p, t_y, t_settings),
    }
    picked = next((k for k, v in variants.items() if v == chosen), "")
    for suffix, figures in held_out.items():
        out = "" if suffix == picked else (suffix or "_both_stages")
        info.update({k + out: v for k, v in figures.items()})
    pair = ModePair(
        item=stages.item,
        task=stages.task,
        task_columns=tuple(task_cols),
        item_map=stages.item_map,
        task_map=stages.task_map,
    )
    return pair, info


def _held_out_info(runs, folds, y, houses, settings, t_houses, t_settings, t_y):
    """The held-out figures of one variant's runs (one per partition; the first is the fixed)."""
    held, t_held = runs[0]
    info: dict[str, object] = {
        f"ece_steps_{folds}fold_held_out": _ece_by_setting(held, y, settings),
        f"ece_tasks_{folds}fold_held_out": _ece_by_setting(t_held, t_y, t_settings),
        f"log_loss_steps_{folds}fold_held_out": _log_loss_by_setting(held, y, settings),
        f"log_loss_tasks_{folds}fold_held_out": _log_loss_by_setting(t_held, t_y, t_settings),
    }
    if len(runs) > 1:
        tag = f"{folds}fold_held_out_mean_of_{len(runs)}"
        info[f"ece_steps_{tag}"] = _mean_of([_ece_by_setting(h, y, settings) for h, _ in runs])
        info[f"ece_tasks_{tag}"] = _mean_of([_ece_by_setting(t, t_y, t_settings) for _, t in runs])
        info[f"log_loss_steps_{tag}"] = _mean_of(
            [_log_loss_by_setting(h, y, settings) for h, _ in runs]
        )
        info[f"log_loss_tasks_{tag}"] = _mean_of(
            [_log_loss_by_setting(t, t_y, t_settings) for _, t in runs]
        )
    info[f"held_out_log_loss_{len(runs)}"] = {
        level: float(
            np.mean(
                [
                    sum(v for k, v in _log_loss_by_setting(r[i], yy, ss).items() if k != "pooled")
                    for r in runs
                ]
            )
        )
        for level, i, yy, ss in (("steps", 0, y, settings), ("tasks", 1, t_y, t_settings))
    }
    info[f"ece_noise_floor_{SUITE_HOUSES}_houses"] = {
        "steps": noise_floor(held, y, houses, settings, SUITE_HOUSES),
        "tasks": noise_floor(t_held, t_y, t_houses, t_settings, SUITE_HOUSES),
    }
    return info


def _choose(held_out: dict[str, dict[str, object]]) -> tuple[bool, bool]:
    """(item stage, task stage) by held-out log-loss (`fit_mode`)."""

    def loss(suffix: str, level: str) -> float:
        key = next(k for k in held_out[suffix] if k.startswith("held_out_log_loss_"))
        return float(held_out[suffix][key][level])  # type: ignore[index]

    if loss("", "steps") >= loss("_logistic_only", "steps"):
        return (False, False)
    return (True, loss("", "tasks") < loss("_steps_stage_only", "tasks"))


def _log_loss_by_setting(p: np.ndarray, y: np.ndarray, settings: np.ndarray) -> dict[str, float]:
    """Mean negative log-likelihood per setting and pooled (lower: sharper and calibrated)."""

    def nll(q: np.ndarray, t: np.ndarray) -> float:
        q = np.clip(q, 1e-6, 1 - 1e-6)
        return float(-np.mean(t * np.log(q) + (1 - t) * np.log(1 - q)))

    out = {s: nll(p[settings == s], y[settings == s]) for s in sorted(set(settings.tolist()))}
    out["pooled"] = nll(p, y)
    return out


KIND_ROWS = {"context": "ashita", "paper": "ashita-paper"}
"""Grounding mode -> the bench row whose task-analysis items the kind model is fitted on."""


def collect_kind(cases, strategy: str, encoder, llm):
    """Per grounded item of the row's task-analysis output: (features, on its kind, case, setting,
    item confidence)."""
    from ashita.eval.methods import PipelineMethod, get_method
    from ashita.eval.report import items_on_their_kind

    method = get_method(KIND_ROWS[strategy])
    assert isinstance(method.predict, PipelineMethod)
    assert method.predict.config.scene.grounding.value == strategy
    rows = []
    for case in cases:
        result = method.predict.run(case, llm, encoder, Mode.TASK_ANALYSIS)
        evidence = result.assessment.evidence if result.assessment else {}
        predicted = result.hierarchy.without_null_task()
        for item, ok in items_on_their_kind(predicted, case):
            ev = evidence.get(item.id)
            if ev is None:
                continue
            assert item.grounding is not None
            house = case.name.split("-")[0]
            rows.append((ev.features(), ok, house, case.setting.value, item.grounding.confidence))
        print(f"  {strategy} {case.name}: {len(rows)} items so far", flush=True)
    return rows


def _ece_by_setting(p: np.ndarray, y: np.ndarray, settings: np.ndarray) -> dict[str, float | None]:
    out: dict[str, float | None] = {
        s: expected_calibration_error(p[settings == s], y[settings == s])
        for s in sorted(set(settings.tolist()))
    }
    out["pooled"] = expected_calibration_error(p, y)
    return out


def fit_kind(rows, folds: int = 4, repeats: int = REPEATS):
    """The kind model on all rows, and dev ECE: item confidence, kind probability in-sample and
    held out (house-level `folds`-fold cross-validation: fit on the other houses' rows; the fixed
    partition, and the mean over `repeats` partitions), the held-out log-loss, and the noise floor
    of a `SUITE_HOUSES`-house suite of the held-out probabilities floored at the item confidence,
    as the pipeline reports them."""
    x = np.stack([r[0] for r in rows])
    y = np.array([r[1] for r in rows], dtype=float)
    houses = np.array([r[2] for r in rows])
    settings = np.array([r[3] for r in rows])
    before = np.array([r[4] for r in rows], dtype=float)
    kind = fit_logistic(x, y, l2=ITEM_L2)
    p = np.array([kind(v) for v in x])
    names = sorted(set(houses.tolist()))
    folds = min(folds, len(names))
    info: dict[str, object] = {
        "items": len(rows),
        "kind_accuracy": float(y.mean()),
        "mean_item_confidence": float(before.mean()),
        "mean_kind_probability": float(p.mean()),
        "ece_item_confidence": _ece_by_setting(before, y, settings),
        "ece_kind": _ece_by_setting(p, y, settings),
    }
    if folds >= 2:
        runs = []
        for partition in _partitions(names, folds, max(repeats, 1)):
            held = np.zeros(len(y))
            for test_houses in partition:
                test = np.isin(houses, test_houses)
                model = fit_logistic(x[~test], y[~test], l2=ITEM_L2)
                held[test] = [model(v) for v in x[test]]
            runs.append(held)
        held = runs[0]
        info[f"ece_kind_{folds}fold_held_out"] = _ece_by_setting(held, y, settings)
        info[f"log_loss_kind_{folds}fold_held_out"] = _log_loss_by_setting(held, y, settings)
        if len(runs) > 1:
            tag = f"{folds}fold_held_out_mean_of_{len(runs)}"
            info[f"ece_kind_{tag}"] = _mean_of([_ece_by_setting(h, y, settings) for h in runs])
            info[f"log_loss_kind_{tag}"] = _mean_of(
                [_log_loss_by_setting(h, y, settings) for h in runs]
            )
        floored = np.maximum(held, before)
        info[f"ece_kind_{folds}fold_held_out_floored"] = _ece_by_setting(floored, y, settings)
        info[f"ece_noise_floor_{SUITE_HOUSES}_houses"] = noise_floor(
            floored, y, houses, settings, SUITE_HOUSES
        )
    return kind, info


def main_kind(args, argv: list[str] | None) -> int:
    """`--kind`: fit the kind models into the existing calibration file."""
    current = load_calibration(args.out)
    encoder = make_encoder()
    llm = make_llm("offline", encoder_spec=encoder.spec)
    cases = build_suite(
        quick=False,
        encoder_spec=encoder.spec,
        seed=args.seed,
        config=replace(SuiteConfig(), full_houses=args.houses),
    )
    models, infos = dict(current.models), {}
    for strategy in args.modes.split(","):
        pair = models.get(strategy)
        if pair is None:
            raise SystemExit(f"{args.out}: no '{strategy}' models to add a kind model to")
        columns = [FEATURES.index(n) for n in current.features]
        rows = [(r[0][columns], *r[1:]) for r in collect_kind(cases, strategy, encoder, llm)]
        kind, infos[strategy] = fit_kind(rows)
        models[strategy] = replace(pair, kind=kind)
        print(strategy, infos[strategy], flush=True)
    info = dict(current.info)
    info["kind"] = {
        "fitted_on": f"dev suite: build_suite(quick=False, seed={args.seed}), {args.houses} houses "
        "x 2 settings, task-analysis mode of the bench rows "
        + ", ".join(f"{KIND_ROWS[s]} ({s})" for s in args.modes.split(","))
        + ", offline LLM, default encoder, the item and task models of this file",
        "command": "python benchmarks/calibrate.py " + " ".join(argv or sys.argv[1:]),
        "dev": infos,
    }
    save_calibration(
        Calibration(
            models=models,
            info=info,
            features=current.features,
            task_features=current.task_features,
        ),
        args.out,
    )
    print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="dev suite seed (default 1)")
    parser.add_argument("--houses", type=int, default=3)
    parser.add_argument("--modes", default="context,paper")
    parser.add_argument("--out", type=Path, default=Path("src/ashita/hierarchy/calibration.json"))
    parser.add_argument(
        "--kind",
        action="store_true",
        help="fit only the kind models (task-analysis items: P(on an object of its kind)) into "
        "--out, keeping its item and task models",
    )
    parser.add_argument(
        "--features",
        default=",".join(FEATURES),
        help="comma-separated evidence features the item (and later kind) models read "
        "(default all; 'legacy' for the seven of files before the instance features)",
    )
    parser.add_argument(
        "--task-features",
        default=",".join(TASK_FEATURES),
        help="comma-separated inputs of the task model (default all: the summed log step "
        "probability, the scene's clarity and their product; 'legacy' for the summed log alone)",
    )
    parser.add_argument(
        "--no-second-stage",
        action="store_true",
        help="fit the item and task logistics alone, without their isotonic second stages",
    )
    args = parser.parse_args(argv)
    if args.seed == 0:
        parser.error("seed 0 is the reported suite: fit on the dev suite")
    names = list(LEGACY_FEATURES) if args.features == "legacy" else args.features.split(",")
    if not names or len(set(names)) != len(names) or any(n not in FEATURES for n in names):
        parser.error(f"--features: distinct names among {', '.join(FEATURES)}")
    legacy_task = args.task_features == "legacy"
    task_names = list(LEGACY_TASK_FEATURES) if legacy_task else args.task_features.split(",")
    if (
        not task_names
        or len(set(task_names)) != len(task_names)
        or any(n not in TASK_FEATURES for n in task_names)
    ):
        parser.error(f"--task-features: distinct names among {', '.join(TASK_FEATURES)}")
    if args.kind:
        return main_kind(args, argv)
    encoder = make_encoder()
    llm = make_llm("offline", encoder_spec=encoder.spec)
    wordbank = WordBank.build(encoder)
    cases = build_suite(
        quick=True,
        encoder_spec=encoder.spec,
        seed=args.seed,
        config=replace(SuiteConfig(), quick_houses=args.houses),
    )
    # The kind models (`--kind`) of a file being refitted are kept. Their inputs, the evidence
    # features, do not depend on the item and task models, but which items are kept does (the
    # absence decision reads the item probability): refit `--kind` after refitting these.
    previous = load_calibration(args.out) if args.out.is_file() else Calibration()
    models, infos = {}, {}
    for strategy in args.modes.split(","):
        rows = collect(cases, strategy, encoder, llm, wordbank)
        models[strategy], infos[strategy] = fit_mode(
            rows,
            [FEATURES.index(n) for n in names],
            task_columns=[TASK_FEATURES.index(n) for n in task_names],
            second_stage=not args.no_second_stage,
        )
        old = previous.model(strategy)
        if old is not None and old.kind is not None and previous.features == tuple(names):
            models[strategy] = replace(models[strategy], kind=old.kind)
        elif old is not None and old.kind is not None:
            print(f"{strategy}: the file's kind model read other features; refit it with --kind")
        print(strategy, infos[strategy], flush=True)
    info = {
        "fitted_on": f"dev suite: build_suite(quick=True, seed={args.seed}), {args.houses} houses x "
        "2 settings, grounding mode, offline LLM, default encoder",
        "command": "python benchmarks/calibrate.py " + " ".join(argv or sys.argv[1:]),
        "dev": infos,
    }
    if any(m.kind is not None for m in models.values()) and "kind" in previous.info:
        info["kind"] = previous.info["kind"]
    save_calibration(
        Calibration(
            models=models, info=info, features=tuple(names), task_features=tuple(task_names)
        ),
        args.out,
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
