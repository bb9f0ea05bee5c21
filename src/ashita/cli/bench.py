"""`ashita bench [--quick] [--out DIR]`: the benchmark tables (method, ablations, baselines)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ashita.backends.embedding import DEFAULT_ENCODER
from ashita.data.io import atomic_write_json
from ashita.data.outputs import MANIFEST, write_manifest
from ashita.errors import AshitaError
from ashita.pipeline import Mode
from ashita.text.terminal import say

#: The report files of one bench run.
REPORT_FILES = ("results.md", "results.json", "results.png")

_MODES = {"grounding": Mode.GROUNDING, "task-analysis": Mode.TASK_ANALYSIS}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "bench",
        help="benchmark tables: the method, its ablations and the baselines on the procedural suite",
        description=(
            "Runs cases x methods x {grounding, task analysis} on the procedural benchmark suite and "
            "writes OUT/results.md, OUT/results.json, OUT/results.png, the suite's cases (OUT/cases/) "
            "and a per-cell cache (OUT/cache/) from which an interrupted run resumes."
        ),
    )
    parser.add_argument(
        "--quick", action="store_true", help="the quick suite (3 houses x 2 settings)"
    )
    parser.add_argument(
        "--houses",
        type=int,
        metavar="N",
        help="houses of the standard suite (default 26, or 3 with --quick; a suite's first N houses "
        "are the same at any N)",
    )
    parser.add_argument(
        "--suite",
        choices=["standard", "relational", "relational-dev"],
        default="standard",
        help="standard procedural suite (default), or the relational tasks (docs/grounding-relations.md): "
        "'relational' (reported houses) or 'relational-dev' (dev houses, the only ones to tune on); "
        "--quick applies to the standard suite only",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("bench-out"), metavar="DIR", help="default ./bench-out"
    )
    parser.add_argument(
        "--workers", type=int, default=1, metavar="N", help="parallel workers (default 1)"
    )
    parser.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local process pool (default) or Ray tasks",
    )
    parser.add_argument(
        "--ray-address", metavar="ADDR", help="an existing Ray cluster (default: start a local one)"
    )
    parser.add_argument(
        "--methods",
        metavar="A,B,...",
        help="rows to run (default: all but the opt-in ones, such as ashita-smollm2; "
        "see --list-methods)",
    )
    parser.add_argument(
        "--tasks-per-case",
        type=int,
        metavar="N",
        help="only the first N tasks of every case, for every row (a documented subset for slow "
        "rows such as ashita-smollm2; default all)",
    )
    parser.add_argument(
        "--modes",
        default="grounding,task-analysis",
        metavar="M,...",
        help="grounding and/or task-analysis (default both)",
    )
    parser.add_argument("--list-methods", action="store_true", help="print the rows and exit")
    parser.add_argument(
        "--llm", default="offline", metavar="SPEC", help="offline (default), openai:MODEL, ..."
    )
    parser.add_argument(
        "--llm-base-url", metavar="URL", help="OpenAI-compatible server for openai: specs"
    )
    parser.add_argument(
        "--llm-cache",
        type=Path,
        metavar="FILE",
        help="SQLite LLM answer cache (default for network LLMs and rows with their own model: "
        "OUT/llm-cache.sqlite)",
    )
    parser.add_argument(
        "--encoder",
        default=DEFAULT_ENCODER,
        metavar="SPEC",
        help=f"text encoder; the suite's features are made with it (default {DEFAULT_ENCODER})",
    )
    parser.add_argument("--seed", type=int, default=0, help="suite seed (default 0)")
    parser.add_argument(
        "--fresh", action="store_true", help="ignore cached cells and recompute them"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or tables")
    _add_rgbd_arguments(parser)
    return parser


def _add_rgbd_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rgbd",
        action="store_true",
        help="add the rgbd setting: the first --rgbd-houses houses rendered to RGB-D, rebuilt by "
        "the frontend and grounded (cached in OUT/rgbd-cache; writes OUT/frontend.md, .json)",
    )
    parser.add_argument(
        "--rgbd-houses", type=int, default=3, metavar="N", help="houses of the rgbd setting (3)"
    )
    parser.add_argument(
        "--rgbd-segmenter",
        choices=["gt", "graph"],
        default="gt",
        help="segmenter of the rgbd setting (default gt masks)",
    )
    parser.add_argument(
        "--rgbd-survey",
        choices=["open", "closed"],
        default="open",
        help="open (default): the survey opens containers, so objects in cabinets, showers and "
        "shelves are seen; closed: solid boxes, their contents are never in view",
    )


def _rgbd_config(args: argparse.Namespace, out: Path):
    """The rgbd setting's config (None without --rgbd), checked before any work."""
    if not args.rgbd:
        return None
    from ashita.eval.rgbd import RGBDConfig, cache_dir_default

    if getattr(args, "suite", "standard") != "standard":
        raise AshitaError("--rgbd renders the standard suite's houses; drop --suite or --rgbd")
    return RGBDConfig(
        max_houses=args.rgbd_houses,
        segmenter=args.rgbd_segmenter,
        survey=args.rgbd_survey,
        cache_dir=cache_dir_default(out),
    )


def _rgbd_cases(args: argparse.Namespace, config) -> list:
    """The rgbd setting's cases and what the frontend built ([] without --rgbd)."""
    if config is None:
        return []
    from ashita.eval.rgbd import build_rgbd_cases

    return build_rgbd_cases(
        quick=args.quick, encoder_spec=args.encoder, seed=args.seed, config=config
    )


def _write_frontend_report(
    built: list, grid, cases, methods, out: Path, args: argparse.Namespace
) -> None:
    if not built:
        return
    from ashita.data.io import atomic_write_text
    from ashita.eval.rgbd import frontend_markdown, frontend_report

    report = frontend_report(built, grid, cases, methods, survey=args.rgbd_survey)
    atomic_write_json(out / "frontend.json", report)
    text = frontend_markdown(report)
    atomic_write_text(out / "frontend.md", text)
    if not args.quiet:
        say(text)


def _modes(text: str) -> tuple[Mode, ...]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in _MODES]
    if unknown or not names:
        raise AshitaError(
            f"--modes: unknown mode(s) {unknown or text!r} (known: {', '.join(_MODES)})"
        )
    return tuple(dict.fromkeys(_MODES[n] for n in names))


def run(args: argparse.Namespace) -> int:
    from ashita.eval.cases import SuiteConfig, build_relational_suite, build_suite, write_suite
    from ashita.eval.methods import METHODS, describe, select_methods, split_available
    from ashita.eval.report import markdown, summarise, write_report
    from ashita.eval.runner import Executor, ModelSpec, run_grid

    if args.list_methods:
        for method in METHODS.values():
            say(describe(method))
        return 0
    if args.workers < 1:
        raise AshitaError(f"--workers must be at least 1, got {args.workers}")
    tasks_per_case = getattr(args, "tasks_per_case", None)
    if tasks_per_case is not None and tasks_per_case < 1:
        raise AshitaError(f"--tasks-per-case must be at least 1, got {tasks_per_case}")
    if tasks_per_case is not None and args.rgbd:
        raise AshitaError("--tasks-per-case applies to the procedural suite; drop it or --rgbd")
    methods, skipped = split_available(select_methods(args.methods))
    if not methods:
        raise AshitaError(
            "no row of --methods can run here: "
            + "; ".join(f"{m.name}: {why}" for m, why in skipped)
        )
    for method, why in skipped:
        say(f"ashita: note: skipping row {method.name}: {why}", file=sys.stderr)
    modes = _modes(args.modes)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise AshitaError(f"{out}: exists and is not a directory")
    rgbd = _rgbd_config(args, out)
    # the cache stays (resume state); the report is a new set: its manifest goes first, comes last
    (out / MANIFEST).unlink(missing_ok=True)
    start = time.perf_counter()
    suite = getattr(args, "suite", "standard")
    houses = getattr(args, "houses", None)
    if houses is not None and houses < 1:
        raise AshitaError(f"--houses must be at least 1, got {houses}")
    if houses is not None and suite != "standard":
        raise AshitaError("--houses sizes the standard suite; drop it or --suite")
    if suite == "standard":
        config = SuiteConfig()
        if houses is not None:
            config = replace(config, **{"quick_houses" if args.quick else "full_houses": houses})
        cases = build_suite(
            quick=args.quick, encoder_spec=args.encoder, seed=args.seed, config=config
        )
    else:
        cases = build_relational_suite(
            dev=suite == "relational-dev", encoder_spec=args.encoder, seed=args.seed
        )
    built = _rgbd_cases(args, rgbd)
    cases += [case for case, _ in built]
    if tasks_per_case is not None:
        cases = [replace(case, tasks=case.tasks[:tasks_per_case]) for case in cases]
    write_suite(cases, out / "cases")
    llm_cache = args.llm_cache
    if llm_cache is None and args.llm != "offline":
        llm_cache = out / "llm-cache.sqlite"
    row_cache = args.llm_cache or out / "llm-cache.sqlite"
    models = ModelSpec(
        llm=args.llm,
        encoder=args.encoder,
        llm_cache=None if llm_cache is None else str(llm_cache),
        llm_base_url=args.llm_base_url,
        row_llm_cache=str(row_cache) if any(m.llm is not None for m in methods) else None,
    )
    grid = run_grid(
        cases,
        methods,
        modes,
        models=models,
        cache_dir=out / "cache",
        workers=args.workers,
        executor=Executor(args.executor),
        ray_address=args.ray_address,
        fresh=args.fresh,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    meta = {
        "suite": ("quick" if args.quick else "full") if suite == "standard" else suite,
        "seed": args.seed,
        "cases": [c.name for c in cases],
        "llm": args.llm,
        "encoder": args.encoder,
        "executor": args.executor,
        "workers": args.workers,
        "cpus": os.cpu_count(),
        "total_seconds": time.perf_counter() - start,
        "tasks_per_case": tasks_per_case,
        "skipped": [{"method": m.name, "reason": why} for m, why in skipped],
        "opt_in_not_run": _opt_in_not_run(METHODS.values(), methods, skipped),
    }
    report = summarise(grid, cases, methods, meta)
    write_report(report, out)
    _write_frontend_report(built, grid, cases, methods, out, args)
    atomic_write_json(
        out / "config.json",
        {
            "command": "bench",
            **meta,
            "methods": {m.name: {"kind": m.kind, "config": dict(m.config)} for m in methods},
            "modes": [m.value for m in modes],
        },
    )
    if not args.quiet:
        say(markdown(report))
        say(
            f"wrote {out}/results.md, results.json, results.png ({time.perf_counter() - start:.1f} s)"
        )
    # last: the report files above are one set (the cell cache is resume state, not listed)
    frontend_files = ["frontend.md", "frontend.json"] if built else []
    write_manifest(
        out, {"command": "bench"}, [*REPORT_FILES, *frontend_files, "config.json", "cases"]
    )
    return failure_exit(report.errors, out)


def _opt_in_not_run(registered, methods, skipped) -> list[dict[str, str]]:
    """Opt-in rows this run neither ran nor skipped, with what they use (and why not here)."""
    named = {m.name for m in methods} | {m.name for m, _ in skipped}
    out = []
    for method in registered:
        if method.default or method.name in named:
            continue
        notes = [] if method.llm is None else [f"llm {method.llm}"]
        reason = method.skip_reason()
        if reason is not None:
            notes.append(f"skipped here: {reason}")
        out.append({"method": method.name, "note": "; ".join(notes) or method.description})
    return out


def failure_exit(errors: Sequence[dict], out: Path) -> int:
    """0 when every cell ran; else 1, naming the failed cells (a few) and why on stderr."""
    if not errors:
        return 0
    crashed = [e for e in errors if e["crashed"]]
    shown = "; ".join(
        f"{e['method']} on {e['case']} ({e['mode']}): {' '.join(str(e['error']).split())[:160]}"
        for e in (crashed or errors)[:3]
    )
    more = f" and {len(errors) - 3} more" if len(errors) > 3 else ""
    kind = f"{len(crashed)} crashed (a bug, not cached), " if crashed else ""
    say(
        f"ashita: error: {len(errors)} cell(s) failed ({kind}see {out}/results.json 'errors'): "
        f"{shown}{more}",
        file=sys.stderr,
    )
    return 1
