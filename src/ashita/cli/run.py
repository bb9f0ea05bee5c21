"""`ashita run SCENE_DIR --task TEXT [--task TEXT ...] --out DIR`: the full method from task texts."""

from __future__ import annotations

import argparse
from pathlib import Path

from ashita.backends.llm.guided import scene_context
from ashita.cli.common import (
    Progress,
    add_method_options,
    build_wordbank,
    check_out_dir,
    finish,
    load_settings,
    pipeline_config,
    resolve_encoder,
    resolve_llm,
    run_info,
    saved_input,
)
from ashita.data import load_scene
from ashita.errors import AshitaError
from ashita.hierarchy.refine import initial_hierarchy, scene_vocabulary
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode, run_pipeline


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "run",
        help="hierarchical task analysis: task texts -> grounded task hierarchy + scene graph",
        description=(
            "The full ASHiTA loop: the LLM proposes an initial hierarchy for each task, then scene "
            "hierarchy update and task update alternate. Writes DIR/hierarchy.json (every task), "
            "DIR/scene_graph.json, DIR/scene_graph.sparkdsg (with spark-dsg), DIR/viewer.html, "
            "DIR/iterations.json and DIR/config.json."
        ),
    )
    parser.add_argument(
        "scene_dir",
        type=Path,
        nargs="?",
        metavar="SCENE_DIR",
        help="an ashita.scene/1 directory (with --config: the saved run's)",
    )
    parser.add_argument(
        "--task",
        action="append",
        metavar="TEXT",
        help="a high-level task (repeatable; with --config: the saved run's)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_method_options(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    saved = load_settings(args, "run")
    scene_dir = args.scene_dir or saved_input(args, saved, "scene_dir")
    raw_tasks = args.task or saved_input(args, saved, "tasks")
    if scene_dir is None or not raw_tasks:
        raise AshitaError("give SCENE_DIR and at least one --task (or --config FILE of a run)")
    tasks = [t.strip() for t in raw_tasks]
    if any(not t for t in tasks):
        raise AshitaError("--task must not be empty")
    check_out_dir(args.out)
    prims = load_scene(scene_dir)
    encoder = resolve_encoder(args, prims)
    llm = resolve_llm(args, encoder.spec)
    result = run_task_analysis(prims, tasks, encoder, llm, args)
    info = {
        "command": "run",
        "scene_dir": str(Path(scene_dir).resolve()),
        "tasks": tasks,
        "encoder": encoder.spec,
        "llm": llm.spec,
    }
    return finish(args, result, prims, run_info(args, info), llm)


def run_task_analysis(prims, tasks, encoder, llm, args):
    progress = Progress(args.quiet)
    config = pipeline_config(args)
    progress(0, config.iterations, "initial hierarchy from the LLM")
    wordbank = build_wordbank(args, encoder)
    scene = None
    if config.plan_with_scene:
        scene = scene_vocabulary(prims, wordbank or WordBank.build(encoder))
    with scene_context(llm, prims, encoder):
        hierarchy = initial_hierarchy(tasks, llm, scene)
        return run_pipeline(
            prims,
            hierarchy,
            encoder,
            llm,
            config,
            mode=Mode.TASK_ANALYSIS,
            wordbank=wordbank,
            progress=progress,
        )
