"""`ashita ground SCENE_DIR HIERARCHY.json --out DIR`: ground a given task hierarchy in a scene."""

from __future__ import annotations

import argparse
from pathlib import Path

from ashita.backends.llm.guided import scene_context
from ashita.cli.common import (
    Progress,
    add_method_options,
    check_out_dir,
    finish,
    pipeline_config,
    resolve_encoder,
    resolve_llm,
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
        "scene_dir", type=Path, metavar="SCENE_DIR", help="an ashita.scene/1 directory"
    )
    parser.add_argument(
        "hierarchy", type=Path, metavar="HIERARCHY.json", help="an ashita.hierarchy/1 file"
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_method_options(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    check_out_dir(args.out)
    prims = load_scene(args.scene_dir)
    hierarchy = load_hierarchy(args.hierarchy)
    if not hierarchy.tasks:
        raise AshitaError(f"{args.hierarchy}: the hierarchy has no tasks")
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
            progress=Progress(args.quiet),
        )
    info = {
        "command": "ground",
        "scene_dir": str(args.scene_dir.resolve()),
        "hierarchy": str(args.hierarchy.resolve()),
        "encoder": encoder.spec,
        "llm": llm.spec,
    }
    return finish(args, result, prims, info, llm)
