"""Synthetic rows of `benchmarks/calibrate.collect`'s shape for the calibration fit's tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ashita.hierarchy.calibration import FEATURES

CLARITY = FEATURES.index("scene_clarity")
SETTINGS = (("gt", 1.0), ("realistic", 0.84))


def synthetic_rows(
    houses: int,
    seed: int,
    log_odds: Callable[[np.random.Generator, str], float],
    truth: Callable[[float, float], float],
    tasks: int = 12,
    steps: int = 3,
) -> list[tuple]:
    """Per house, setting (gt at clarity 1.0, realistic at 0.84), task and step: a row whose
    logit_raw is drawn by `log_odds(rng, setting)`, other features noise, right with probability
    `truth(logit_raw, clarity)`; steps independent (a task is right when all its steps are)."""
    rng = np.random.default_rng(seed)
    rows = []
    for h in range(houses):
        for setting, clarity in SETTINGS:
            for t in range(tasks):
                for _ in range(steps):
                    x = rng.normal(0.0, 0.3, len(FEATURES))
                    x[0] = log_odds(rng, setting)
                    x[CLARITY] = clarity
                    right = bool(rng.random() < truth(x[0], clarity))
                    rows.append((x, right, f"house{h}-{setting}/t{t}", f"house{h}", setting))
    return rows
