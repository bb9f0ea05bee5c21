"""Calibrated confidence: logistic models from grounding evidence to the probability of being right.

An item's model maps the evidence features of `ashita.hierarchy.absence.Evidence` to
P(the item's grounding lies on the right object); a task's maps the summed log-probability of its
steps, with the scene's clarity in files that name it (`TASK_FEATURES`), to P(all its steps are
right); the optional kind model maps the same features to P(the item's grounding
lies on an object of the item's kind), whichever instance (`Grounding.kind_confidence`). The shipped
parameters (`calibration.json`, one set of models per grounding mode) are fitted on the benchmark's
dev suite by `benchmarks/calibrate.py`. A file may add to the item and task logistics a monotone
second stage per band of scene clarity (`BandedMap`: isotonic maps of the logistic's log-odds,
`fit_isotonic`), which follows a reliability curve that no logistic can (over-confident in one
range, under-confident in the next). `fit_logistic`,
`expected_calibration_error`, `reliability`, `house_bootstrap_ece` (the ECE's spread and noise
floor over suites of a given number of houses) and `ece_if_calibrated` (the noise floor at a given
set of confidences) are the pure pieces it and the bench report use.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ashita.data.io import read_json, require

CALIBRATION_FORMAT = "ashita.calibration/1"
CALIBRATION_RESOURCE = "calibration.json"
FEATURES = (
    "logit_raw",
    "similarity",
    "margin",
    "kind_match",
    "standout",
    "log1p_twins",
    "scene_clarity",
    "log_instances",
    "instance_log_posterior",
    "log_instances_x_clarity",
    "instance_log_posterior_x_clarity",
)
"""Every evidence feature `Evidence.features()` computes, in its order. A calibration file names the
ones its item and kind models read (`Calibration.features`, any distinct subset in any order)."""
CLARITY_COLUMN = FEATURES.index("scene_clarity")
LEGACY_FEATURES = FEATURES[:7]
"""The features of files written before the instance features (still valid files)."""
TASK_FEATURES = ("log_product", "scene_clarity", "log_product_x_clarity")
"""Every input the task model can read: the summed log-probability of the task's steps, the scene's
clarity (`Evidence.clarity`, the same for all its items) and their product. A file names the ones
its task models read (`Calibration.task_features`)."""
LEGACY_TASK_FEATURES = TASK_FEATURES[:1]
"""The task features of files without a `"task_features"` list (the summed log alone)."""


def _sigmoid(z: np.ndarray | float) -> np.ndarray | float:
    return 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))


@dataclass(frozen=True)
class Logistic:
    """p = sigmoid(w . x + b)."""

    weights: tuple[float, ...]
    bias: float

    def __call__(self, x: np.ndarray) -> float:
        return float(_sigmoid(float(np.dot(self.weights, x)) + self.bias))

    def to_json(self) -> dict[str, Any]:
        return {"weights": [float(w) for w in self.weights], "bias": float(self.bias)}


@dataclass(frozen=True)
class Monotone:
    """A non-decreasing map from a first stage's log-odds to a probability: linear interpolation
    between knots (the form `fit_isotonic` returns). Beyond the first and last knot, where the fit
    saw no data, the first stage's own log-odds shifted to meet the end knot's level: the map stays
    continuous and increasing there instead of flat (dev: a noisy map's task with two steps at 0.9,
    beyond its band's last knot, gets 0.31 instead of the last level's 0.10)."""

    logits: tuple[float, ...]
    probabilities: tuple[float, ...]

    def __call__(self, p: float) -> float:
        q = min(max(float(p), 1e-12), 1 - 1e-12)
        z = float(np.log(q / (1 - q)))
        if z < self.logits[0] or z > self.logits[-1]:
            end = 0 if z < self.logits[0] else -1
            level = min(max(self.probabilities[end], 1e-6), 1 - 1e-6)
            return float(_sigmoid(z - self.logits[end] + np.log(level / (1 - level))))
        return float(np.interp(z, self.logits, self.probabilities))

    def to_json(self) -> dict[str, Any]:
        return {"logits": list(self.logits), "probabilities": list(self.probabilities)}


@dataclass(frozen=True)
class BandedMap:
    """A `Monotone` map per band of scene clarity: band k holds for clarity >= `starts[k]` (and
    below the next band's start); the first band also holds below its start. A clean map (clarity
    near 1) and a noisy one err in different ways, so each band has its own map."""

    starts: tuple[float, ...]
    maps: tuple[Monotone, ...]

    def __call__(self, p: float, clarity: float) -> float:
        k = int(np.searchsorted(np.asarray(self.starts), clarity, side="right")) - 1
        return self.maps[max(k, 0)](p)

    def to_json(self) -> list[dict[str, Any]]:
        return [
            {"clarity_from": s, **m.to_json()} for s, m in zip(self.starts, self.maps, strict=True)
        ]


def fit_isotonic(
    logits: np.ndarray, y: np.ndarray, floor: float = 1e-3, min_count: int = 1, max_knots: int = 64
) -> Monotone:
    """The isotonic regression of 0/1 outcomes `y` on `logits` (pool-adjacent-violators), as a
    `Monotone`: each pooled block gives knots at its lowest and highest logit with the block's mean
    outcome (clipped to [floor, 1 - floor]). The smallest block is then merged with its smaller
    neighbour (weighted means, which keeps the map monotone) while one holds fewer than
    `min_count` outcomes or there are more than `max_knots` knots: a floor on each level's sample
    size, against the variance of levels fitted to a handful of outcomes."""
    z = np.asarray(logits, dtype=np.float64)
    t = np.asarray(y, dtype=np.float64)
    if z.size == 0:
        raise ValueError("fit_isotonic needs at least one outcome")
    order = np.argsort(z, kind="stable")
    z, t = z[order], t[order]
    # Tied logits form one point (their mean outcome): the map is a function of the logit.
    values, start = np.unique(z, return_index=True)
    counts = np.diff(np.append(start, z.size)).astype(np.float64)
    sums = np.add.reduceat(t, start)
    blocks: list[list[float]] = []  # [sum, count, lowest logit, highest logit]
    for v, n, total in zip(values, counts, sums, strict=True):
        blocks.append([float(total), float(n), float(v), float(v)])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] >= blocks[-1][0] / blocks[-1][1]:
            last = blocks.pop()
            a = blocks[-1]
            blocks[-1] = [a[0] + last[0], a[1] + last[1], a[2], last[3]]
    while len(blocks) > 1:
        sizes = [b[1] for b in blocks]
        i = int(np.argmin(sizes))
        if sizes[i] >= min_count and 2 * len(blocks) <= max_knots:
            break
        if i == 0 or (i < len(blocks) - 1 and sizes[i + 1] < sizes[i - 1]):
            j = i  # merge with the right neighbour
        else:
            j = i - 1  # with the left one
        a, b = blocks[j], blocks.pop(j + 1)
        blocks[j] = [a[0] + b[0], a[1] + b[1], a[2], b[3]]
    knots_z: list[float] = []
    knots_p: list[float] = []
    for total, n, lo, hi in blocks:
        p = float(np.clip(total / n, floor, 1 - floor))
        for v in (lo, hi) if hi > lo else (lo,):
            knots_z.append(v)
            knots_p.append(p)
    return Monotone(tuple(knots_z), tuple(knots_p))


@dataclass(frozen=True)
class ModePair:
    """The item and task models of one grounding mode, and optionally its item-kind model."""

    item: Logistic
    task: Logistic
    kind: Logistic | None = None
    """P(an item's grounding is on an object of its kind) from the item's features (None: not
    fitted; files without it stay valid)."""
    columns: tuple[int, ...] | None = None
    """Positions in `Evidence.features()` (the full `FEATURES` vector) of the item and kind models'
    inputs, in weight order (None: all of `FEATURES`)."""
    task_columns: tuple[int, ...] = (0,)
    """Positions in the full `TASK_FEATURES` vector (`task_vector`) of the task model's inputs, in
    weight order (default: the summed log alone)."""
    item_map: BandedMap | None = None
    """The item model's second stage (None: the logistic alone); the kind model has none."""
    task_map: BandedMap | None = None
    """The task model's second stage (None: the logistic alone)."""

    def inputs(self, features: np.ndarray) -> np.ndarray:
        """The models' inputs from a full `FEATURES` vector."""
        x = np.asarray(features, dtype=np.float64)
        return x if self.columns is None else x[list(self.columns)]

    def item_probability(self, features: np.ndarray) -> float:
        """P(right object) from a full `FEATURES` vector (the logistic, then its second stage at
        the vector's scene clarity)."""
        p = self.item(self.inputs(features))
        if self.item_map is None:
            return p
        return self.item_map(p, float(np.asarray(features)[CLARITY_COLUMN]))

    def kind_probability(self, features: np.ndarray) -> float | None:
        """P(on an object of the item's kind), None without a kind model."""
        return None if self.kind is None else self.kind(self.inputs(features))

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"item": self.item.to_json(), "task": self.task.to_json()}
        if self.kind is not None:
            out["kind"] = self.kind.to_json()
        if self.item_map is not None:
            out["item_map"] = self.item_map.to_json()
        if self.task_map is not None:
            out["task_map"] = self.task_map.to_json()
        return out

    def task_probability(
        self, step_probabilities: Sequence[float], clarity: float | None = None
    ) -> float:
        """P(all steps right) from the steps' probabilities and the scene's clarity (needed only by
        a task model that reads it)."""
        if not step_probabilities:
            return 0.0
        reads_clarity = any(c != 0 for c in self.task_columns) or self.task_map is not None
        if clarity is None and reads_clarity:
            raise ValueError("this task model reads the scene's clarity: pass it")
        full = task_vector(step_probabilities, 1.0 if clarity is None else clarity)
        p = self.task(full[list(self.task_columns)])
        if self.task_map is None:
            return p
        assert clarity is not None
        return self.task_map(p, float(clarity))


def task_vector(step_probabilities: Sequence[float], clarity: float) -> np.ndarray:
    """The full `TASK_FEATURES` vector of a task: the summed log of its steps' probabilities
    (each floored at 1e-4; an ungrounded step counts as 0), the scene's clarity, their product."""
    log_all = float(np.sum(np.log(np.clip(np.asarray(step_probabilities, float), 1e-4, 1.0))))
    return np.array([log_all, float(clarity), log_all * float(clarity)])


def _banded_map(obj: Any, path, key: str) -> BandedMap:
    """A file's second stage: a non-empty list of bands, clarity starts increasing, each with knots
    of increasing logits and non-decreasing probabilities in [0, 1] (one error line)."""
    require(
        isinstance(obj, list) and len(obj) > 0, path, f"{key} must be a non-empty list of bands"
    )
    starts, maps = [], []
    for band in obj:
        require(isinstance(band, dict), path, f"{key}: every band must be an object")
        start, zs, ps = band.get("clarity_from"), band.get("logits"), band.get("probabilities")
        good = (
            isinstance(start, (int, float))
            and bool(np.isfinite(start))
            and isinstance(zs, list)
            and isinstance(ps, list)
            and len(zs) == len(ps) > 0
            and all(isinstance(v, (int, float)) and np.isfinite(v) for v in zs + ps)
        )
        require(
            good,
            path,
            f"{key}: a band needs a finite clarity_from and equal, non-empty, finite logits "
            "and probabilities",
        )
        z, p = np.asarray(zs, float), np.asarray(ps, float)
        require(
            bool(np.all(np.diff(z) >= 0) and np.all(np.diff(p) >= 0))
            and bool(np.all((p >= 0) & (p <= 1))),
            path,
            f"{key}: logits and probabilities must be non-decreasing, probabilities in [0, 1]",
        )
        starts.append(float(start))
        maps.append(Monotone(tuple(float(v) for v in zs), tuple(float(v) for v in ps)))
    require(
        all(b > a for a, b in zip(starts, starts[1:], strict=False)),
        path,
        f"{key}: clarity_from must increase",
    )
    return BandedMap(tuple(starts), tuple(maps))


def _require_names(names, allowed: Sequence[str], key: str, path) -> None:
    """`names` must be a non-empty list of distinct names among `allowed` (one error line)."""
    require(
        isinstance(names, list)
        and len(names) > 0
        and all(isinstance(n, str) and n in allowed for n in names)
        and len(set(names)) == len(names),
        path,
        f"{key} must be a non-empty list of distinct names among {list(allowed)}",
    )


@dataclass(frozen=True)
class Calibration:
    """Per grounding mode ("context", "paper"), its fitted models; `info` records how."""

    models: dict[str, ModePair] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    features: tuple[str, ...] = FEATURES
    """The names of the item and kind models' inputs, in weight order (a subset of `FEATURES`)."""
    task_features: tuple[str, ...] = LEGACY_TASK_FEATURES
    """The names of the task models' inputs, in weight order (a subset of `TASK_FEATURES`)."""

    def __post_init__(self) -> None:
        # Every mode's models read the file's features.
        columns = tuple(FEATURES.index(n) for n in self.features)
        columns_or_all = None if columns == tuple(range(len(FEATURES))) else columns
        task_columns = tuple(TASK_FEATURES.index(n) for n in self.task_features)
        models = {
            k: replace(m, columns=columns_or_all, task_columns=task_columns)
            for k, m in self.models.items()
        }
        object.__setattr__(self, "models", models)

    def model(self, strategy: str) -> ModePair | None:
        return self.models.get(strategy)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "features": list(self.features),
            "task_features": list(self.task_features),
            "models": {k: m.to_json() for k, m in sorted(self.models.items())},
            "info": self.info,
        }

    @classmethod
    def from_json(cls, obj: Any, path: str | os.PathLike) -> Calibration:
        require(isinstance(obj, dict), path, "calibration must be a JSON object")
        require(
            obj.get("format") == CALIBRATION_FORMAT, path, f"format must be '{CALIBRATION_FORMAT}'"
        )
        names = obj.get("features")
        _require_names(names, FEATURES, "features", path)
        task_names = obj.get("task_features", list(LEGACY_TASK_FEATURES))
        _require_names(task_names, TASK_FEATURES, "task_features", path)
        models = {}
        require(isinstance(obj.get("models"), dict), path, "'models' must be an object")
        for name, pair in obj["models"].items():
            require(isinstance(pair, dict), path, f"models.{name} must be an object")
            parts: dict[str, Logistic] = {}
            sizes = (("item", len(names)), ("task", len(task_names)), ("kind", len(names)))
            for part, size in sizes:
                m = pair.get(part)
                if part == "kind" and m is None:
                    continue  # optional (files before the kind model)
                require(isinstance(m, dict), path, f"models.{name}.{part} must be an object")
                w, b = m.get("weights"), m.get("bias")
                require(
                    isinstance(w, list)
                    and len(w) == size
                    and all(isinstance(v, (int, float)) and np.isfinite(v) for v in w)
                    and isinstance(b, (int, float))
                    and bool(np.isfinite(b)),
                    path,
                    f"models.{name}.{part} needs {size} finite weights and a finite bias",
                )
                parts[part] = Logistic(tuple(float(v) for v in w), float(b))
            maps = {
                key: _banded_map(pair[key], path, f"models.{name}.{key}")
                for key in ("item_map", "task_map")
                if pair.get(key) is not None
            }
            models[str(name)] = ModePair(
                item=parts["item"],
                task=parts["task"],
                kind=parts.get("kind"),
                item_map=maps.get("item_map"),
                task_map=maps.get("task_map"),
            )
        info = obj.get("info", {})
        return cls(
            models=models,
            info=info if isinstance(info, dict) else {},
            features=tuple(names),
            task_features=tuple(task_names),
        )


_SHIPPED: Calibration | None = None


def load_calibration(path: str | os.PathLike | None = None) -> Calibration:
    """A calibration file, or the shipped one (empty, i.e. raw confidences, if none is shipped)."""
    global _SHIPPED
    if path is not None:
        return Calibration.from_json(read_json(path), path)
    if _SHIPPED is None:
        resource = resources.files("ashita.hierarchy") / CALIBRATION_RESOURCE
        if resource.is_file():
            _SHIPPED = Calibration.from_json(
                json.loads(resource.read_text(encoding="utf-8")), CALIBRATION_RESOURCE
            )
        else:
            _SHIPPED = Calibration()
    return _SHIPPED


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-2, iters: int = 100) -> Logistic:
    """Maximum-likelihood logistic regression with a small L2 penalty (Newton's method).

    x: (n, d) features, y: (n,) 0/1 outcomes. Features are standardised inside and the weights
    mapped back, so the penalty treats them alike.
    """
    x = np.asarray(x, dtype=np.float64).reshape(len(y), -1)
    y = np.asarray(y, dtype=np.float64)
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std > 1e-9, std, 1.0)
    z = np.hstack([(x - mean) / std, np.ones((len(y), 1))])
    w = np.zeros(z.shape[1])
    penalty = np.full(z.shape[1], l2)
    penalty[-1] = 0.0
    for _ in range(iters):
        p = np.asarray(_sigmoid(z @ w))
        grad = z.T @ (p - y) + penalty * w
        hess = (z * (p * (1 - p))[:, None]).T @ z + np.diag(penalty + 1e-9)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    weights = w[:-1] / std
    bias = float(w[-1] - np.sum(w[:-1] * mean / std))
    return Logistic(tuple(float(v) for v in weights), bias)


def reliability(
    confidence: Sequence[float], correct: Sequence[bool], bins: int = 10
) -> list[dict[str, float]]:
    """Equal-width bins of confidence: per non-empty bin its count, mean confidence and accuracy."""
    conf = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    hit = np.asarray(correct, dtype=np.float64)
    which = np.minimum((conf * bins).astype(int), bins - 1)
    out = []
    for b in range(bins):
        mask = which == b
        if mask.any():
            out.append(
                {
                    "lo": b / bins,
                    "hi": (b + 1) / bins,
                    "count": int(mask.sum()),
                    "confidence": float(conf[mask].mean()),
                    "accuracy": float(hit[mask].mean()),
                }
            )
    return out


def expected_calibration_error(
    confidence: Sequence[float], correct: Sequence[bool], bins: int = 10
) -> float | None:
    """ECE: the count-weighted mean |accuracy - confidence| over equal-width bins (None if empty)."""
    rows = reliability(confidence, correct, bins)
    total = sum(r["count"] for r in rows)
    if total == 0:
        return None
    return float(sum(r["count"] * abs(r["accuracy"] - r["confidence"]) for r in rows) / total)


def house_bootstrap_ece(
    confidence: Sequence[float],
    correct: Sequence[bool] | None,
    houses: Sequence[str],
    n_houses: int,
    draws: int = 2000,
    seed: int = 0,
    bins: int = 10,
) -> np.ndarray:
    """ECE of `draws` suites of `n_houses` houses drawn with replacement from `houses` (each
    confidence's house), every house with all its confidences.

    `correct` None: the outcomes are drawn from the confidences themselves (Bernoulli), i.e. the ECE
    a perfectly calibrated predictor with this confidence histogram and suite size would show (the
    noise floor of the binned ECE). Otherwise the given outcomes: the spread of this predictor's ECE
    over suites of that size."""
    conf = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    hit = None if correct is None else np.asarray(correct, dtype=np.float64)
    where = np.asarray(houses)
    names = sorted(set(where.tolist()))
    if not names or n_houses < 1:
        return np.zeros(0)
    rows = [np.flatnonzero(where == h) for h in names]
    rng = np.random.default_rng(seed)
    out = np.empty(draws)
    for d in range(draws):
        pick = np.concatenate([rows[i] for i in rng.integers(0, len(names), n_houses)])
        c = conf[pick]
        y = rng.random(len(c)) < c if hit is None else hit[pick]
        out[d] = expected_calibration_error(c, y, bins) or 0.0
    return out


def ece_if_calibrated(
    confidence: Sequence[float], draws: int = 500, seed: int = 0, bins: int = 10
) -> np.ndarray:
    """ECE of `draws` outcome sets drawn from these very confidences (each right with probability
    its confidence): what a perfectly calibrated predictor with exactly these confidences shows,
    the binned ECE's noise floor at this sample size (empty for no confidences). The bins are
    `expected_calibration_error`'s."""
    conf = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    if conf.size == 0:
        return np.zeros(0)
    rng = np.random.default_rng(seed)
    hits = rng.random((draws, conf.size)) < conf  # (draws, n)
    which = np.minimum((conf * bins).astype(int), bins - 1)
    total = np.zeros(draws)
    for b in np.unique(which):
        mask = which == b
        total += mask.sum() * np.abs(hits[:, mask].mean(axis=1) - conf[mask].mean())
    return total / conf.size


def save_calibration(calibration: Calibration, path: str | os.PathLike) -> None:
    from ashita.data.io import atomic_write_json

    atomic_write_json(Path(path), calibration.to_json())
