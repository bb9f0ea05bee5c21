"""Fit the shipped confidence calibration (`src/ashita/hierarchy/calibration.json`) on the DEV suite.

    python benchmarks/calibrate.py [--seed 1] [--houses 3] [--out src/ashita/hierarchy/calibration.json]

Runs the default pipeline in grounding mode (tasks and subtasks given, items from the offline LLM)
on the dev suite (seed 1; the reported suite is seed 0) in both grounding modes with calibration off,
collects each step's target evidence and whether the step is right (target inside the reference
object), fits the item model (logistic on `calibration.FEATURES`), then the task model on the
calibrated steps (P(all steps right)). Prints dev ECE before and after.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.eval.cases import SuiteConfig, build_suite, grounding_query
from ashita.eval.metrics import score_grounding_case
from ashita.hierarchy.absence import AbsenceConfig
from ashita.hierarchy.calibration import (
    Calibration,
    ModePair,
    expected_calibration_error,
    fit_logistic,
    save_calibration,
)
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode, PipelineConfig, run_pipeline


def collect(cases, strategy: str, encoder, llm, wordbank):
    """Per step: (features, right, task id); tasks: task key -> list of step rows."""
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
        for task, sub in result.hierarchy.subtasks():
            target = sub.target
            named = sub.target_item
            if target is None:
                rows.append((None, False, f"{case.name}/{task.id}"))
                continue
            item = named or max(
                (i for i in sub.items if i.grounding is not None),
                key=lambda i: i.grounding.confidence,
            )
            ev = evidence.get(item.id)
            if ev is None:
                continue
            rows.append((ev.features(), bool(right.get(sub.id, False)), f"{case.name}/{task.id}"))
        print(f"  {strategy} {case.name}: {len(rows)} steps so far", flush=True)
    return rows


def fit_mode(rows):
    grounded = [(x, y) for x, y, _ in rows if x is not None]
    x = np.stack([x for x, _ in grounded])
    y = np.array([y for _, y in grounded], dtype=float)
    raw = 1 / (1 + np.exp(-x[:, 0]))
    item = fit_logistic(x, y, l2=1.0)
    p = np.array([item(v) for v in x])
    by_task: dict[str, list[float]] = {}
    task_right: dict[str, bool] = {}
    k = 0
    for x_row, y_row, task in rows:
        if x_row is None:
            by_task.setdefault(task, []).append(0.0)
            task_right[task] = False
            continue
        by_task.setdefault(task, []).append(float(p[k]))
        task_right[task] = task_right.get(task, True) and y_row
        k += 1
    tasks = sorted(by_task)
    log_all = np.array(
        [[np.sum(np.log(np.clip(by_task[t], 1e-4, 1.0)))] for t in tasks], dtype=float
    )
    t_y = np.array([task_right[t] for t in tasks], dtype=float)
    task = fit_logistic(log_all, t_y, l2=1.0)
    t_p = np.array([task(v) for v in log_all])
    info = {
        "steps": len(grounded),
        "step_accuracy": float(y.mean()),
        "ece_raw": expected_calibration_error(raw, y),
        "ece_steps": expected_calibration_error(p, y),
        "tasks": len(tasks),
        "ece_tasks_product": expected_calibration_error(np.exp(log_all[:, 0]), t_y),
        "ece_tasks": expected_calibration_error(t_p, t_y),
    }
    return ModePair(item=item, task=task), info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="dev suite seed (default 1)")
    parser.add_argument("--houses", type=int, default=3)
    parser.add_argument("--modes", default="context,paper")
    parser.add_argument("--out", type=Path, default=Path("src/ashita/hierarchy/calibration.json"))
    args = parser.parse_args(argv)
    if args.seed == 0:
        parser.error("seed 0 is the reported suite: fit on the dev suite")
    encoder = make_encoder()
    llm = make_llm("offline", encoder_spec=encoder.spec)
    wordbank = WordBank.build(encoder)
    cases = build_suite(
        quick=True,
        encoder_spec=encoder.spec,
        seed=args.seed,
        config=replace(SuiteConfig(), quick_houses=args.houses),
    )
    models, infos = {}, {}
    for strategy in args.modes.split(","):
        rows = collect(cases, strategy, encoder, llm, wordbank)
        models[strategy], infos[strategy] = fit_mode(rows)
        print(strategy, infos[strategy], flush=True)
    info = {
        "fitted_on": f"dev suite: build_suite(quick=True, seed={args.seed}), {args.houses} houses x "
        "2 settings, grounding mode, offline LLM, default encoder",
        "command": "python benchmarks/calibrate.py " + " ".join(argv or sys.argv[1:]),
        "dev": infos,
    }
    save_calibration(Calibration(models=models, info=info), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
