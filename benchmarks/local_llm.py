"""Local model vs the offline reasoner: HTA and grounding scores, seconds per task, tokens per second.

    python benchmarks/local_llm.py --out bench-local [--llm llamacpp:smollm2] [--seed 1]
        [--houses 1] [--settings gt] [--tasks 4] [--methods ashita]

Runs the benchmark grid (`ashita.eval.runner.run_grid`, in this process, one worker) on a documented
subset of the procedural suite: the first `--houses` houses of the quick suite of `--seed`, the
`--settings` perception settings, the first `--tasks` tasks of each case, both modes, once with the
offline reasoner and once with `--llm`. A 135M model on two CPU cores answers a question in seconds,
so the full grid (24 cases x 8 tasks) would take many hours: the subset is the point, and the report
says which one it was. Seed 1 is the dev suite for choosing the default (the reported suite is seed
0). Cells and LLM answers are cached under OUT, so a rerun resumes. Writes OUT/local-llm.md and
OUT/local-llm.json.

The benchmark table itself has the bundled model's row too: `ashita bench --quick --methods
ashita,ashita-smollm2 --tasks-per-case N` (the same pipeline and model, with seconds per task and
tokens/s in its method-time table); this script remains for any `--llm` and for its subset of houses.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from dataclasses import replace
from pathlib import Path

from ashita.data.io import atomic_write_json, atomic_write_text
from ashita.eval.cases import Setting, build_suite
from ashita.eval.methods import select_methods
from ashita.eval.report import summarise
from ashita.eval.runner import ModelSpec, _models, run_grid
from ashita.pipeline import Mode


def subset(seed: int, houses: int, settings: list[str], tasks: int):
    cases = build_suite(quick=True, seed=seed)
    wanted = {Setting(s) for s in settings}
    names = list(dict.fromkeys(c.house for c in cases))[:houses]
    chosen = [c for c in cases if c.house in names and c.setting in wanted]
    return [replace(c, tasks=c.tasks[:tasks]) for c in chosen]


def run_one(llm: str, cases, methods, out: Path) -> dict:
    models = ModelSpec(
        llm=llm, llm_cache=None if llm == "offline" else str(out / "llm-cache.sqlite")
    )
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    start = time.perf_counter()
    grid = run_grid(
        cases, methods, (Mode.GROUNDING, Mode.TASK_ANALYSIS), models=models, cache_dir=out / "cache"
    )
    wall = time.perf_counter() - start
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    report = summarise(grid, cases, methods, {"llm": llm})
    model, _ = _models(models)
    log = model.report() if hasattr(model, "report") else None
    setting_of = {c.name: c.setting.value for c in cases}
    rows = []
    for row in report.rows:
        n_tasks = sum(len(c.tasks) for c in cases if c.setting.value == row.setting)
        cells = [
            c for c in grid.cells if c.method == row.method and setting_of[c.case] == row.setting
        ]
        per_mode = {
            mode.value: sum(c.seconds for c in cells if c.mode is mode) / max(1, n_tasks)
            for mode in (Mode.GROUNDING, Mode.TASK_ANALYSIS)
        }
        rows.append(
            {
                "llm": llm,
                "setting": row.setting,
                "method": row.method,
                "grounding": None if row.grounding is None else row.grounding.to_json(),
                "task_analysis": None if row.task_analysis is None else row.task_analysis.to_json(),
                "failed_cells": row.failures,
                "seconds_per_task": per_mode,
            }
        )
    return {
        "llm": llm,
        "rows": rows,
        "computed": grid.computed,
        "cached": grid.cached,
        "wall_seconds": wall,
        "cpu_seconds": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
        "llm_log": log,
        "errors": list(report.errors),
    }


def _pct(x):
    return "–" if x is None else f"{100 * x:.1f}"


def markdown(result: dict) -> str:
    meta = result["meta"]
    lines = [
        "# Local model vs offline reasoner",
        "",
        f"Subset: seed {meta['seed']} quick suite, houses {meta['houses']}, settings "
        f"{', '.join(meta['settings'])}, first {meta['tasks']} tasks per case "
        f"({meta['n_cases']} cases, {meta['n_tasks']} tasks); methods {', '.join(meta['methods'])}; "
        f"{meta['cpus']} CPUs, load average at start {meta['load_start']}.",
        "",
        "| llm | setting | method | HTA s-rec | HTA s-prec | HTA t-acc | grounding s-acc | "
        "grounding t-acc | s/task HTA | s/task grounding | tokens/s | fallbacks | failed cells |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in result["runs"]:
        log = run["llm_log"] or {}
        usage = log.get("usage") or {}
        # llama.cpp's generation rate (prompt processing is reported below the table).
        rate = usage.get("generation_tokens_per_s", usage.get("completion_tokens_per_s"))
        fallbacks = len(log.get("fallbacks", [])) if log else "–"
        for row in run["rows"]:
            t = row["task_analysis"] or {}
            g = row["grounding"] or {}
            sec = row["seconds_per_task"]
            lines.append(
                f"| {run['llm']} | {row['setting']} | {row['method']} | {_pct(t.get('s_rec'))} | "
                f"{_pct(t.get('s_prec'))} | {_pct(t.get('t_acc'))} | {_pct(g.get('s_acc'))} | "
                f"{_pct(g.get('t_acc'))} | {sec['task-analysis']:.2f} | {sec['grounding']:.2f} | "
                f"{'–' if rate is None else f'{rate:.1f}'} | {fallbacks} | {row['failed_cells']} |"
            )
    lines.append("")
    for run in result["runs"]:
        log = run["llm_log"]
        extra = ""
        if log and log.get("usage"):
            u = log["usage"]
            extra = (
                f"; {u['requests']} model requests, {u['prompt_tokens']} prompt and "
                f"{u['completion_tokens']} completion tokens in {u['seconds']:.1f} s "
                f"(prompt processing {u.get('prompt_eval_tokens_per_s')} tokens/s, generation "
                f"{u.get('generation_tokens_per_s')} tokens/s, whole requests "
                f"{u.get('completion_tokens_per_s')} completion tokens/s)"
            )
        lines.append(
            f"- {run['llm']}: {run['computed']} cells computed, {run['cached']} cached, wall "
            f"{run['wall_seconds']:.1f} s, CPU {run['cpu_seconds']:.1f} s{extra}."
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-local"))
    parser.add_argument("--llm", default="llamacpp:smollm2")
    parser.add_argument("--seed", type=int, default=1, help="suite seed (1: dev, 0: reported)")
    parser.add_argument("--houses", type=int, default=1)
    parser.add_argument("--settings", default="gt", help="comma-separated: gt, realistic")
    parser.add_argument("--tasks", type=int, default=4, help="first N tasks of each case")
    parser.add_argument("--methods", default="ashita")
    args = parser.parse_args(argv)
    settings = [s.strip() for s in args.settings.split(",") if s.strip()]
    cases = subset(args.seed, args.houses, settings, args.tasks)
    methods = select_methods(args.methods)
    load = os.getloadavg()[0]
    runs = [run_one(llm, cases, methods, args.out) for llm in ("offline", args.llm)]
    result = {
        "meta": {
            "seed": args.seed,
            "houses": args.houses,
            "settings": settings,
            "tasks": args.tasks,
            "methods": [m.name for m in methods],
            "n_cases": len(cases),
            "n_tasks": sum(len(c.tasks) for c in cases),
            "cpus": os.cpu_count(),
            "load_start": round(load, 2),
        },
        "runs": runs,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out / "local-llm.json", result)
    text = markdown(result)
    atomic_write_text(args.out / "local-llm.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
