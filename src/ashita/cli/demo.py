"""`ashita demo [--out DIR]`: the whole method, offline, on the bundled demo house."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ashita.cli.common import (
    add_method_options,
    check_out_dir,
    llm_log,
    load_settings,
    print_hierarchy,
    resolve_encoder,
    resolve_llm,
    run_info,
    saved_input,
    write_outputs,
)
from ashita.cli.run import run_task_analysis
from ashita.demo import DEMO_TASKS, demo_scene
from ashita.text.terminal import say


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "demo",
        help="run the whole method offline on the bundled demo house",
        description=(
            "Builds the demo house (kitchen, dining room, living room, bathroom; ~170 part-level "
            "primitives with twins and clutter), writes it to DIR/scene, and runs `ashita run` on it "
            f"with the tasks {', '.join(repr(t) for t in DEMO_TASKS)} and the offline defaults."
        ),
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("ashita-demo"),
        metavar="DIR",
        help="output folder (default ./ashita-demo)",
    )
    parser.add_argument(
        "--task", action="append", metavar="TEXT", help="replace the demo's tasks (repeatable)"
    )
    add_method_options(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    saved = load_settings(args, "demo")
    tasks = list(args.task or saved_input(args, saved, "tasks") or DEMO_TASKS)
    check_out_dir(args.out)
    prims = demo_scene()
    encoder = resolve_encoder(args, prims)
    llm = resolve_llm(args, encoder.spec)
    result = run_task_analysis(prims, tasks, encoder, llm, args)
    info = {
        "command": "demo",
        "scene_dir": "scene",  # inside the output folder, where `ashita view` looks first
        "tasks": tasks,
        "encoder": encoder.spec,
        "llm": llm.spec,
    }
    write_outputs(
        args.out, result, prims, run_info(args, info), include_scene=True, llm_log=llm_log(llm)
    )
    if not args.quiet:
        print_hierarchy(result.hierarchy, prims)
        say(
            f"demo: {len(prims)} primitives, {len(result.log)} iterations, {time.perf_counter() - start:.1f} s; "
            f"open {args.out / 'viewer.html'} in a browser"
        )
    return 0
