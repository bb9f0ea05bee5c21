"""`ashita ground SCENE_DIR HIERARCHY.json --out DIR`: ground a given task hierarchy in a scene."""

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
from ashita.data import load_hierarchy, load_scene
from ashita.errors import AshitaError
from ashita.pipeline import Mode, run_pipeline


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "ground",
        help="ground a given task hierarchy (tasks, subtasks, optional items) in a scene",
        description=(
            "Runs the alternating loop in grounding mode: subtasks without items get their item from the "
            "LLM, then scene hierarchy update, spatial update and item refinement (no new subtasks). "
            "Writes DIR/hierarchy.json (grounded, with each subtask's target), DIR/scene_graph.json, "
            "DIR/scene_graph.sparkdsg (with spark-dsg installed), DIR/viewer.html and a per-iteration log."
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
        "hierarchy",
        type=Path,
        nargs="?",
        metavar="HIERARCHY.json",
        help="an ashita.hierarchy/1 file (with --config: the saved run's)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_method_options(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    saved = load_settings(args, "ground")
    scene_dir = args.scene_dir or saved_input(args, saved, "scene_dir")
    hierarchy_path = args.hierarchy or saved_input(args, saved, "hierarchy")
    if scene_dir is None or hierarchy_path is None:
        raise AshitaError("give SCENE_DIR and HIERARCHY.json (or --config FILE of a ground run)")
    check_out_dir(args.out)
    prims = load_scene(scene_dir)
    hierarchy = load_hierarchy(hierarchy_path)
    if not hierarchy.tasks:
        raise AshitaError(f"{hierarchy_path}: the hierarchy has no tasks")
    encoder = resolve_encoder(args, prims)
    llm = resolve_llm(args, encoder.spec)
    config = pipeline_config(args)
    with scene_context(llm, prims, encoder):
        result = run_pipeline(
            prims,
            hierarchy,
            encoder,
            llm,
            config,
            mode=Mode.GROUNDING,
            wordbank=build_wordbank(args, encoder),
            progress=Progress(args.quiet),
        )
    info = {
        "command": "ground",
        "scene_dir": str(Path(scene_dir).resolve()),
        "hierarchy": str(Path(hierarchy_path).resolve()),
        "encoder": encoder.spec,
        "llm": llm.spec,
    }
    return finish(args, result, prims, run_info(args, info), llm)
