"""Benchmark reports: per setting and method, micro-averaged scores as Markdown, JSON and a bar chart.

Grounding table: s-acc, t-acc, s-acc on steps whose target has a twin in another room and on the
others. Task-analysis table: s-rec, s-prec, t-acc. Scores are summed over the cases of a setting
(`GroundingScores.combine`, `TaskAnalysisScores.combine`) before the rates are taken, as in the paper.
A failed cell scores as an empty prediction (every step wrong, every task a failure).

What a row cost: its method seconds, seconds per task in each mode, and for an LLM that keeps usage
(a llama.cpp model, an OpenAI-compatible server) its requests, answers from the answer cache,
questions handed to the offline fallback and tokens per second (`cost_summary`). Rows skipped because
this machine lacks what they need, and opt-in rows not named, are listed with the reason.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ashita.data import Item, TaskHierarchy
from ashita.data.io import atomic_write_bytes, atomic_write_json, atomic_write_text
from ashita.eval.cases import BenchmarkCase
from ashita.eval.methods import Method, PipelineMethod
from ashita.eval.metrics import (
    GroundingScores,
    TaskAnalysisScores,
    score_grounding_case,
    score_task_analysis_case,
)
from ashita.eval.runner import GridResult
from ashita.pipeline import Mode

REPORT_FORMAT = "ashita.bench_results/1"
GROUNDING_COLUMNS = (
    ("s-acc", "s_acc"),
    ("t-acc", "t_acc"),
    ("s-acc twin", "s_acc_twin"),
    ("s-acc non-twin", "s_acc_unique"),
    ("relational steps", "s_acc_relational"),
)
TASK_ANALYSIS_COLUMNS = (("s-rec", "s_rec"), ("s-prec", "s_prec"), ("t-acc", "t_acc"))


@dataclass(frozen=True)
class Row:
    """One method in one setting: its combined scores and what it cost."""

    setting: str
    method: str
    grounding: GroundingScores | None
    task_analysis: TaskAnalysisScores | None
    cases: int
    failures: int
    seconds: float
    """Summed method wall time over the setting's cases and both modes."""
    task_analysis_target: TaskAnalysisScores | None = None
    """Task analysis under the target-based criterion (a subtask grounds to its target's object)."""
    calibration: dict[str, Any] | None = None
    """Confidence vs correctness of steps, tasks and items (`confidence_records`)."""
    tasks: int = 0
    """Tasks over the setting's cases (for seconds per task)."""
    seconds_by_mode: dict[str, float] = field(default_factory=dict)
    """Summed method wall time per mode (`Mode.value`)."""
    llm_usage: dict[str, float] | None = None
    """What the row's LLM did over its cells (`sum_usage`), None for an LLM that reports nothing."""


@dataclass(frozen=True)
class BenchReport:
    rows: tuple[Row, ...]
    per_case: tuple[dict[str, Any], ...]
    errors: tuple[dict[str, Any], ...]
    meta: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        def scored(field: str) -> list[dict[str, Any]]:
            return [
                {
                    "setting": r.setting,
                    "method": r.method,
                    "cases": r.cases,
                    **getattr(r, field).to_json(),
                }
                for r in self.rows
                if getattr(r, field) is not None
            ]

        return {
            "format": REPORT_FORMAT,
            **self.meta,
            "grounding": scored("grounding"),
            "task_analysis": scored("task_analysis"),
            "task_analysis_target": scored("task_analysis_target"),
            "calibration": [
                {"setting": r.setting, "method": r.method, **calibration_summary(r.calibration)}
                for r in self.rows
                if r.calibration is not None
            ],
            "timing": [
                {
                    "setting": r.setting,
                    "method": r.method,
                    "seconds": r.seconds,
                    "cases": r.cases,
                    **cost_summary(r),
                }
                for r in self.rows
            ],
            "per_case": list(self.per_case),
            "errors": list(self.errors),
        }


def summarise(
    grid: GridResult,
    cases: Sequence[BenchmarkCase],
    methods: Sequence[Method],
    meta: dict[str, Any] | None = None,
) -> BenchReport:
    """Score every cell and combine per (setting, method), settings in suite order."""
    by_name = {c.name: c for c in cases}
    settings = list(dict.fromkeys(c.setting.value for c in cases))
    cells = {(c.case, c.method, c.mode): c for c in grid.cells}
    present = {c.mode for c in grid.cells}
    modes = [mode for mode in Mode if mode in present]
    rows, per_case, errors = [], [], []
    for setting in settings:
        names = [c.name for c in cases if c.setting.value == setting]
        for method in methods:
            g_scores, t_scores, tt_scores = [], [], []
            records = _empty_records()
            failures = 0
            seconds = 0.0
            by_mode: dict[str, float] = {}
            usages: list[dict[str, float] | None] = []
            for name in names:
                case = by_name[name]
                entry: dict[str, Any] = {"case": name, "setting": setting, "method": method.name}
                for mode in modes:
                    cell = cells.get((name, method.name, mode))
                    if cell is None:
                        continue
                    seconds += cell.seconds
                    by_mode[mode.value] = by_mode.get(mode.value, 0.0) + cell.seconds
                    usages.append(cell.llm_usage)
                    predicted = cell.hierarchy if cell.hierarchy is not None else TaskHierarchy()
                    if cell.error is not None:
                        failures += 1
                        errors.append(
                            {
                                "case": name,
                                "method": method.name,
                                "mode": mode.value,
                                "error": cell.error,
                                "crashed": cell.crashed,
                                "traceback": cell.traceback,
                            }
                        )
                    if mode is Mode.GROUNDING:
                        g_score = score_grounding_case(predicted, case)
                        g_scores.append(g_score)
                        entry["grounding"] = g_score.to_json()
                    else:
                        t_score = score_task_analysis_case(predicted, case)
                        t_scores.append(t_score)
                        entry["task_analysis"] = t_score.to_json()
                        target = score_task_analysis_case(predicted, case, use_target_only=True)
                        tt_scores.append(target)
                        entry["task_analysis_target"] = target.to_json()
                    if cell.error is None and isinstance(method.predict, PipelineMethod):
                        _add_records(records, confidence_records(predicted, case, mode))
                    entry[f"seconds_{mode.value}"] = cell.seconds
                per_case.append(entry)
            rows.append(
                Row(
                    setting=setting,
                    method=method.name,
                    grounding=GroundingScores.combine(g_scores) if g_scores else None,
                    task_analysis=TaskAnalysisScores.combine(t_scores) if t_scores else None,
                    cases=len(names),
                    failures=failures,
                    seconds=seconds,
                    task_analysis_target=(
                        TaskAnalysisScores.combine(tt_scores) if tt_scores else None
                    ),
                    calibration=records if any(records.values()) else None,
                    tasks=sum(len(by_name[name].tasks) for name in names),
                    seconds_by_mode=by_mode,
                    llm_usage=sum_usage(usages),
                )
            )
    info = {
        "cells": len(grid.cells),
        "computed": grid.computed,
        "cached": grid.cached,
        "wall_seconds": grid.wall_seconds,
        "methods": [
            {"name": m.name, "kind": m.kind, "description": m.description} for m in methods
        ],
        **(meta or {}),
    }
    return BenchReport(tuple(rows), tuple(per_case), tuple(errors), info)


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def _table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return "\n".join(out)


def markdown(report: BenchReport) -> str:
    """Both tables (and a timing table) as Markdown."""
    parts = []
    g_rows = [r for r in report.rows if r.grounding is not None]
    if g_rows:
        parts.append("## Grounding (tasks and subtasks given)\n")
        parts.append(
            _table(
                ["setting", "method", *(c for c, _ in GROUNDING_COLUMNS), "steps", "tasks"],
                [
                    [
                        r.setting,
                        r.method,
                        *(_pct(getattr(r.grounding, attr)) for _, attr in GROUNDING_COLUMNS),
                        str(r.grounding.steps),  # type: ignore[union-attr]  # rows filtered on it
                        str(r.grounding.tasks),  # type: ignore[union-attr]  # rows filtered on it
                    ]
                    for r in g_rows
                ],
            )
        )
    t_rows = [r for r in report.rows if r.task_analysis is not None]
    if t_rows:
        parts.append("\n## Hierarchical task analysis (task texts only)\n")
        parts.append(
            _table(
                [
                    "setting",
                    "method",
                    *(f"{c} strict" for c, _ in TASK_ANALYSIS_COLUMNS),
                    *(f"{c} target" for c, _ in TASK_ANALYSIS_COLUMNS),
                    "C",
                    "I",
                    "M",
                ],
                [
                    [
                        r.setting,
                        r.method,
                        *(
                            _pct(getattr(r.task_analysis, attr))
                            for _, attr in TASK_ANALYSIS_COLUMNS
                        ),
                        *(
                            _pct(getattr(r.task_analysis_target, attr))
                            if r.task_analysis_target is not None
                            else "–"
                            for _, attr in TASK_ANALYSIS_COLUMNS
                        ),
                        str(r.task_analysis.correct),  # type: ignore[union-attr]  # rows filtered on it
                        str(r.task_analysis.incorrect),  # type: ignore[union-attr]  # rows filtered on it
                        str(r.task_analysis.missed),  # type: ignore[union-attr]  # rows filtered on it
                    ]
                    for r in t_rows
                ],
            )
        )
        parts.append(
            "\nstrict: a subtask is correct when the objects under all its grounded items are "
            "exactly a reference step's (the paper's criterion); target: when its target item's "
            "object is (INTERFACES item 1). C/I/M: strict counts."
        )
    parts.extend(calibration_markdown(report))
    parts.extend(cost_markdown(report))
    parts.extend(skipped_markdown(report.meta))
    meta = report.meta
    parts.append(
        f"\nRates in %, micro-averaged over cases. {meta['cells']} cells "
        f"({meta['computed']} computed, {meta['cached']} cached), wall {meta['wall_seconds']:.1f} s."
    )
    return "\n".join(parts) + "\n"


def sum_usage(usages: Sequence[dict[str, float] | None]) -> dict[str, float] | None:
    """The cells' LLM usage added up (None when no cell's LLM reported any)."""
    known = [u for u in usages if u is not None]
    if not known:
        return None
    names = dict.fromkeys(name for u in known for name in u)
    return {name: float(sum(u.get(name, 0.0) for u in known)) for name in names}


def _rate(tokens: float, seconds: float) -> float | None:
    return round(tokens / seconds, 2) if seconds > 0 and tokens > 0 else None


def cost_summary(row: Row) -> dict[str, Any]:
    """Seconds per task in each mode and, for an LLM that reports usage, requests and tokens/s.

    Tokens per second are llama.cpp's own generation and prompt-processing rates where the model
    reports them, else completion tokens over the seconds in the model (a server's whole requests).
    Answers served by the answer cache cost no model time and are counted apart (`cache_hits`).
    """
    out: dict[str, Any] = {
        "tasks": row.tasks,
        "seconds_per_task": {
            mode: (value / row.tasks if row.tasks else None)
            for mode, value in row.seconds_by_mode.items()
        },
    }
    u = row.llm_usage
    if u is None:
        return out
    generation = _rate(u.get("generated_tokens", 0.0), u.get("generation_seconds", 0.0))
    if generation is None:
        generation = _rate(u.get("completion_tokens", 0.0), u.get("seconds", 0.0))
    out["llm"] = {
        "requests": int(u.get("requests", 0)),
        "cache_hits": int(u.get("cache_hits", 0)),
        "fallbacks": int(u.get("fallbacks", 0)),
        "prompt_tokens": int(u.get("prompt_tokens", 0)),
        "completion_tokens": int(u.get("completion_tokens", 0)),
        "seconds": round(u.get("seconds", 0.0), 3),
        "generation_tokens_per_s": generation,
        "prompt_tokens_per_s": _rate(
            u.get("prompt_eval_tokens", 0.0), u.get("prompt_eval_seconds", 0.0)
        ),
    }
    return out


def cost_markdown(report: BenchReport) -> list[str]:
    """The method time table: seconds, seconds per task per mode, the LLM's requests and tokens/s."""
    lines = []
    for r in report.rows:
        cost = cost_summary(r)
        per_task = cost["seconds_per_task"]
        llm = cost.get("llm")

        def sec(mode: Mode, per_task: dict = per_task) -> str:
            value = per_task.get(mode.value)
            return "–" if value is None else f"{value:.2f}"

        def num(value: Any) -> str:
            return "–" if value is None else f"{value:.1f}"

        lines.append(
            [
                r.setting,
                r.method,
                f"{r.seconds:.1f}",
                sec(Mode.GROUNDING),
                sec(Mode.TASK_ANALYSIS),
                "–" if llm is None else f"{llm['requests']} ({llm['cache_hits']} cached)",
                "–" if llm is None else num(llm["generation_tokens_per_s"]),
                "–" if llm is None else num(llm["prompt_tokens_per_s"]),
                "–" if llm is None else str(llm["fallbacks"]),
                str(r.failures),
            ]
        )
    header = [
        "setting",
        "method",
        "seconds",
        "s/task grounding",
        "s/task HTA",
        "LLM requests",
        "gen tokens/s",
        "prompt tokens/s",
        "fallbacks",
        "failed cells",
    ]
    return [
        "\n## Method time (s, summed over cases and modes; per task: over the setting's tasks)\n",
        _table(header, lines),
        "\nLLM columns for models that report usage (llama.cpp, OpenAI-compatible servers): "
        "requests to the model (answers served by the answer cache in brackets, which cost no "
        "model time), generation and prompt-processing tokens/s, questions answered by the "
        "offline fallback. Seconds are as measured when a cell was computed (cached cells keep "
        "theirs).",
    ]


def skipped_markdown(meta: dict[str, Any]) -> list[str]:
    """Rows named but skipped on this machine (with why), and opt-in rows this run did not name."""
    parts = []
    skipped = meta.get("skipped") or []
    if skipped:
        parts.append("\n## Rows skipped\n")
        parts.extend(f"- {s['method']}: {s['reason']}" for s in skipped)
    opt_in = meta.get("opt_in_not_run") or []
    if opt_in:
        parts.append(
            "\nOpt-in rows not in this run (name them in --methods): "
            + "; ".join(f"{o['method']} ({o['note']})" for o in opt_in)
            + "."
        )
    return parts


def plot(report: BenchReport, path: str | os.PathLike) -> None:
    """Grouped bar chart: rows grounding / task analysis, columns settings, bars methods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    settings = list(dict.fromkeys(r.setting for r in report.rows))
    methods = list(dict.fromkeys(r.method for r in report.rows))
    panels = [("grounding", GROUNDING_COLUMNS), ("task_analysis", TASK_ANALYSIS_COLUMNS)]
    panels = [
        (k, cols) for k, cols in panels if any(getattr(r, k) is not None for r in report.rows)
    ]
    fig, axes = plt.subplots(
        len(panels), len(settings), figsize=(5.5 * len(settings), 3.6 * len(panels)), squeeze=False
    )
    colours = plt.get_cmap("tab10")
    width = 0.8 / max(1, len(methods))
    for i, (kind, columns) in enumerate(panels):
        for j, setting in enumerate(settings):
            ax = axes[i][j]
            x = np.arange(len(columns))
            for m, method in enumerate(methods):
                row = next(r for r in report.rows if r.setting == setting and r.method == method)
                scores = getattr(row, kind)
                values = [
                    0.0
                    if scores is None or getattr(scores, a) is None
                    else 100 * getattr(scores, a)
                    for _, a in columns
                ]
                ax.bar(
                    x + (m - (len(methods) - 1) / 2) * width,
                    values,
                    width,
                    label=method,
                    color=colours(m % 10),
                )
            ax.set_xticks(x, [c for c, _ in columns])
            ax.set_ylim(0, 100)
            ax.set_ylabel("%")
            ax.set_title(f"{'grounding' if kind == 'grounding' else 'task analysis'} ({setting})")
            ax.grid(axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="upper right")
    _save_png(fig, path, dpi=110)


def _save_png(fig: Any, path: str | os.PathLike, dpi: int) -> None:
    """Write a matplotlib figure as PNG atomically, and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def write_report(report: BenchReport, out_dir: str | os.PathLike) -> list[Path]:
    """`results.md`, `results.json` and `results.png` in `out_dir` (each atomically)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "results.md", "# ashita bench\n\n" + markdown(report))
    atomic_write_json(out_dir / "results.json", report.to_json())
    plot(report, out_dir / "results.png")
    written = [out_dir / "results.md", out_dir / "results.json", out_dir / "results.png"]
    if any(r.calibration is not None for r in report.rows):
        plot_reliability(report, out_dir / "reliability.png")
        written.append(out_dir / "reliability.png")
    return written


# --------------------------------------------------------------------------------------------------
# Calibration (docs/absence-and-confidence.md): confidence vs correctness of steps, tasks and items

CALIBRATION_LEVELS = ("steps", "tasks", "items")


def _empty_records() -> dict[str, list[tuple[float, bool]]]:
    return {level: [] for level in CALIBRATION_LEVELS}


def _add_records(into: dict[str, list], more: dict[str, list]) -> None:
    for level, values in more.items():
        into[level].extend(values)


def items_on_their_kind(predicted: TaskHierarchy, case: BenchmarkCase) -> list[tuple[Item, bool]]:
    """Every grounded item of `predicted` (null task excluded, file order) and whether its grounding
    lies on an object of its kind: its centre inside the box of a perceived object of the case
    whose label is of the item's kind (`same_kind`) or a compound relation of it (`head_related`).
    The items level of the calibration report, and what `benchmarks/calibrate.py` fits the kind
    model to."""
    from ashita.eval.metrics import points_in_boxes
    from ashita.hierarchy.absence import head_related, same_kind

    perceived = set(case.primitive_to_object.tolist())
    objects = [o for o in case.objects if o.id in perceived]
    out = []
    for _, _, item in predicted.without_null_task().items():
        g = item.grounding
        if g is None:
            continue
        kind = [
            o for o in objects if same_kind(o.label, item.name) or head_related(item.name, o.label)
        ]
        ok = False
        if kind:
            mins = np.stack([o.mins for o in kind])
            maxs = np.stack([o.maxs for o in kind])
            ok = bool(points_in_boxes(np.asarray(g.center), mins, maxs).any())
        out.append((item, ok))
    return out


def confidence_records(
    predicted: TaskHierarchy, case: BenchmarkCase, mode: Mode
) -> dict[str, list[tuple[float, bool]]]:
    """(confidence, right) pairs. Grounding mode: each step's target (right: inside the step's
    object) and each task (right: all its steps right, confidence its grounding's). Task analysis:
    each grounded item (right: on an object of its kind, `items_on_their_kind`; confidence its
    grounding's `kind_confidence`, P(an object of its kind), where the calibration has a kind model,
    else its `confidence`, P(the right object)). Ungrounded entities say nothing."""
    out = _empty_records()
    if mode is Mode.GROUNDING:
        score = score_grounding_case(predicted, case)
        right = {o.step_id: o.correct for o in score.outcomes}
        subs = {sub.id: (task, sub) for task, sub in predicted.subtasks()}
        for ref in case.tasks:
            for step in ref.steps:
                pair = subs.get(step.id)
                target = None if pair is None else pair[1].target
                if target is not None:
                    out["steps"].append((float(target.confidence), bool(right[step.id])))
            pred = next((t for t in predicted.tasks if t.id == ref.id), None)
            if pred is not None and pred.grounding is not None:
                ok = all(right[s.id] for s in ref.steps)
                out["tasks"].append((float(pred.grounding.confidence), bool(ok)))
        return out
    for item, ok in items_on_their_kind(predicted, case):
        g = item.grounding
        assert g is not None  # items_on_their_kind lists grounded items only
        conf = g.kind_confidence if g.kind_confidence is not None else g.confidence
        out["items"].append((float(conf), ok))
    return out


def calibration_summary(records: dict[str, list[tuple[float, bool]]] | None) -> dict[str, Any]:
    """Per level: count, accuracy, mean confidence, ECE (10 bins), the reliability bins, and the ECE a
    perfectly calibrated predictor with the same confidences would show (`ece_if_calibrated`: mean
    and 90th percentile over outcomes drawn from the confidences; the ECE's noise floor at this
    count)."""
    from ashita.hierarchy.calibration import (
        ece_if_calibrated,
        expected_calibration_error,
        reliability,
    )

    out: dict[str, Any] = {}
    for level in CALIBRATION_LEVELS:
        pairs = (records or {}).get(level, [])
        conf = [c for c, _ in pairs]
        hit = [h for _, h in pairs]
        floor = ece_if_calibrated(conf)
        out[level] = {
            "count": len(pairs),
            "accuracy": float(np.mean(hit)) if pairs else None,
            "confidence": float(np.mean(conf)) if pairs else None,
            "ece": expected_calibration_error(conf, hit),
            "ece_if_calibrated": float(floor.mean()) if pairs else None,
            "ece_if_calibrated_p90": float(np.percentile(floor, 90)) if pairs else None,
            "bins": reliability(conf, hit),
        }
    return out


def calibration_markdown(report: BenchReport) -> list[str]:
    rows = [r for r in report.rows if r.calibration is not None]
    if not rows:
        return []
    lines = []
    for r in rows:
        summary = calibration_summary(r.calibration)
        cells = []
        for level in CALIBRATION_LEVELS:
            s = summary[level]
            cells += [
                str(s["count"]),
                _pct(s["accuracy"]),
                _pct(s["confidence"]),
                "–" if s["ece"] is None else f"{s['ece']:.3f}",
                "–"
                if s["ece_if_calibrated"] is None
                else f"{s['ece_if_calibrated']:.3f} ({s['ece_if_calibrated_p90']:.3f})",
            ]
        lines.append([r.setting, r.method, *cells])
    header = ["setting", "method"]
    for level in CALIBRATION_LEVELS:
        header += [
            f"{level} n",
            f"{level} acc",
            f"{level} conf",
            f"{level} ECE",
            f"{level} ECE if calibrated",
        ]
    return [
        "\n## Confidence calibration (ECE, 10 bins; reliability diagram: reliability.png)\n",
        _table(header, lines),
        "\nsteps and tasks: grounding mode (right = the step's target object / all steps of the "
        "task; confidence = P(right object) / P(all steps right)); items: task analysis (right = "
        "on an object of the item's kind; confidence = the grounding's kind_confidence, P(an "
        "object of the item's kind), where the calibration has a kind model, else its confidence, "
        "P(the right object)). ECE if calibrated: the mean (90th percentile) ECE of a perfectly "
        "calibrated predictor with the same confidences (outcomes drawn from them, 500 draws): the "
        "noise floor of the binned ECE at this count.",
    ]


def plot_reliability(report: BenchReport, path: str | os.PathLike) -> None:
    """Reliability diagrams: per setting (columns) and level (rows), accuracy vs confidence per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report.rows if r.calibration is not None]
    settings = list(dict.fromkeys(r.setting for r in rows))
    fig, axes = plt.subplots(
        len(CALIBRATION_LEVELS),
        len(settings),
        figsize=(4.2 * len(settings), 3.6 * len(CALIBRATION_LEVELS)),
        squeeze=False,
    )
    colours = plt.get_cmap("tab10")
    methods = list(dict.fromkeys(r.method for r in rows))
    for i, level in enumerate(CALIBRATION_LEVELS):
        for j, setting in enumerate(settings):
            ax = axes[i][j]
            ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
            for r in rows:
                if r.setting != setting:
                    continue
                s = calibration_summary(r.calibration)[level]
                if not s["bins"]:
                    continue
                ece = s["ece"]
                ax.plot(
                    [b["confidence"] for b in s["bins"]],
                    [b["accuracy"] for b in s["bins"]],
                    marker="o",
                    ms=3,
                    color=colours(methods.index(r.method) % 10),
                    label=f"{r.method} (ECE {ece:.3f}, n={s['count']})",
                )
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.set_xlabel("confidence")
            ax.set_ylabel("accuracy")
            ax.set_title(f"{level} ({setting})")
            if ax.get_legend_handles_labels()[1]:
                ax.legend(fontsize=6, loc="upper left")
            else:
                ax.text(0.5, 0.5, "no records", ha="center", va="center", fontsize=8)
    _save_png(fig, path, dpi=100)
