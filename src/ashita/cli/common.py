"""Options and output writing shared by `ashita ground`, `ashita run` and `ashita demo`."""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

from ashita.backends.embedding import TextEncoder, check_encoder_match, make_encoder
from ashita.backends.llm import LLM, make_llm
from ashita.data import PrimitiveSet, TaskHierarchy, outputs, save_scene, save_scene_graph
from ashita.data.io import atomic_write_json
from ashita.hierarchy.bottom_up import BottomUpConfig, Solver
from ashita.hierarchy.refine import RefineConfig
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from ashita.ib.hib import HIBConfig
from ashita.pipeline import PipelineConfig, PipelineResult
from ashita.text.terminal import say, terminal_safe

OUTPUT_FILES = (
    "hierarchy.json",
    "scene_graph.json",
    "viewer.html",
    "iterations.json",
    "config.json",
)


def add_method_options(parser: argparse.ArgumentParser) -> None:
    """Encoder, LLM and method switches (the ablations of the paper included)."""
    group = parser.add_argument_group("models")
    group.add_argument(
        "--encoder", metavar="SPEC", help="text encoder (default: the scene's own encoder)"
    )
    group.add_argument(
        "--force-encoder",
        action="store_true",
        help="use --encoder even if the scene was made by another",
    )
    group.add_argument(
        "--llm",
        default="offline",
        metavar="SPEC",
        help="offline (default), openai:MODEL, ollama:MODEL, replay",
    )
    group.add_argument(
        "--llm-base-url",
        metavar="URL",
        help="OpenAI-compatible server (vLLM, llama.cpp, LM Studio)",
    )
    group.add_argument(
        "--llm-cache",
        metavar="FILE",
        help="SQLite answer cache (default for network LLMs: ~/.cache/ashita/llm.sqlite; none for offline)",
    )
    group.add_argument(
        "--llm-timeout", type=float, default=60.0, metavar="S", help="seconds per LLM request"
    )
    method = parser.add_argument_group("method")
    method.add_argument(
        "--iterations", type=int, default=3, metavar="N", help="alternating rounds (default 3)"
    )
    method.add_argument("--beta", type=float, default=10.0, help="H-IB beta (default 10)")
    method.add_argument(
        "--solver",
        choices=[s.value for s in Solver],
        default=Solver.HIB.value,
        help="H-IB, or recursive IB (ablation)",
    )
    method.add_argument(
        "--similarity-threshold",
        type=float,
        default=0.8,
        metavar="X",
        help="min-max normalised similarity filter; negative disables",
    )
    method.add_argument(
        "--temperature", type=float, default=0.1, help="softmax temperature of p(item|primitive)"
    )
    method.add_argument(
        "--item-threshold",
        type=float,
        default=0.8,
        metavar="R_S",
        help="LLM score to add an item to a subtask",
    )
    method.add_argument(
        "--task-threshold",
        type=float,
        default=0.8,
        metavar="R_T",
        help="LLM score to offer an item for a new subtask",
    )
    method.add_argument(
        "--grounding",
        choices=[g.value for g in GroundingStrategy],
        default=GroundingStrategy.CONTEXT.value,
        help="context: each task's items choose their instances jointly (default); "
        "paper: the paper's top-down pruning",
    )
    method.add_argument(
        "--no-top-down",
        action="store_true",
        help="skip top-down pruning (ablation of the paper grounding)",
    )
    method.add_argument(
        "--no-spatial-update",
        action="store_true",
        help="no spatial priors between rounds (ablation)",
    )
    method.add_argument(
        "--no-refinement", action="store_true", help="no hierarchy refinement (ablation)"
    )
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def pipeline_config(args: argparse.Namespace) -> PipelineConfig:
    threshold = None if args.similarity_threshold < 0 else args.similarity_threshold
    return PipelineConfig(
        iterations=args.iterations,
        scene=SceneUpdateConfig(
            bottom_up=BottomUpConfig(
                similarity_threshold=threshold,
                temperature=args.temperature,
                solver=Solver(args.solver),
                hib=HIBConfig(beta=args.beta),
            ),
            top_down=not args.no_top_down,
            grounding=GroundingStrategy(args.grounding),
        ),
        refine=RefineConfig(item_threshold=args.item_threshold, task_threshold=args.task_threshold),
        spatial_update=not args.no_spatial_update,
        refinement=not args.no_refinement,
    )


def resolve_encoder(args: argparse.Namespace, prims: PrimitiveSet) -> TextEncoder:
    spec = args.encoder or prims.encoder
    check_encoder_match(prims.encoder, spec, force=args.force_encoder)
    return make_encoder(spec)


def resolve_llm(args: argparse.Namespace, encoder_spec: str) -> LLM:
    cache = args.llm_cache
    if cache is None and args.llm != "offline":
        cache = (
            Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ashita" / "llm.sqlite"
        )
    return make_llm(
        args.llm,
        base_url=args.llm_base_url,
        cache_path=cache,
        timeout_s=args.llm_timeout,
        encoder_spec=encoder_spec,
    )


#: Everything an output folder of run/ground/demo may hold (an earlier set is replaced whole).
KNOWN_OUTPUTS = (*OUTPUT_FILES, "scene_graph.sparkdsg", "scene")


def llm_log(llm: LLM | None) -> dict[str, Any] | None:
    """A guided local model's record of the run (fallbacks, token usage); None for other LLMs."""
    report = getattr(llm, "report", None)
    return report() if callable(report) else None


def check_out_dir(out_dir: Path) -> None:
    """Refuse an --out that cannot become the output folder, before any work is done."""
    outputs.check_out_dir(out_dir, KNOWN_OUTPUTS)


def write_outputs(
    out_dir: Path,
    result: PipelineResult,
    prims: PrimitiveSet,
    run_info: dict[str, Any],
    include_scene: bool = False,
    llm_log: dict[str, Any] | None = None,
) -> list[Path]:
    """Write the run's files as one output set (see `ashita.data.outputs`): they appear in
    `out_dir` together, replacing an earlier run's set, or not at all. Returns the final paths.

    `llm_log` (a guided local model's fallbacks and token usage) goes into iterations.json as "llm".
    """
    from ashita.viz.page import write_page

    names = list(OUTPUT_FILES)
    with outputs.output_set(out_dir, KNOWN_OUTPUTS, {"command": run_info.get("command")}) as tmp:
        if include_scene:
            save_scene(prims, tmp / "scene")
            names.append("scene")
        atomic_write_json(tmp / "hierarchy.json", result.hierarchy.to_json(grounded=True))
        save_scene_graph(result.scene.graph, tmp / "scene_graph.json")
        iterations: dict[str, Any] = {"iterations": [entry.to_json() for entry in result.log]}
        if llm_log is not None:
            iterations["llm"] = llm_log
        atomic_write_json(tmp / "iterations.json", iterations)
        atomic_write_json(
            tmp / "config.json",
            {**run_info, "mode": result.mode.value, "pipeline": result.config.to_json()},
        )
        write_page(
            tmp / "viewer.html",
            result.scene.graph,
            result.hierarchy,
            prims,
            f"ashita: {prims.name}",
        )
        if importlib.util.find_spec("spark_dsg") is not None:  # the [sparkdsg] extra
            from ashita.adapters.spark_dsg import save_dsg

            save_dsg(result.scene.graph, prims, tmp / "scene_graph.sparkdsg")
            names.append("scene_graph.sparkdsg")
    return [out_dir / name for name in names] + [out_dir / outputs.MANIFEST]


def print_hierarchy(hierarchy: TaskHierarchy, prims: PrimitiveSet) -> None:
    """The grounded hierarchy as a tree in the terminal."""
    from rich.console import Console
    from rich.tree import Tree

    labels = {}
    if prims.labels is not None:
        labels = {
            int(pid): lab for pid, lab in zip(prims.ids.tolist(), prims.labels, strict=True) if lab
        }
    console = Console(file=sys.stdout, highlight=False, width=None if sys.stdout.isatty() else 160)
    for task in hierarchy.tasks:
        tree = Tree(f"[bold blue]{_safe(task.description)}[/]  {_where(task.grounding)}")
        for sub in task.subtasks:
            branch = tree.add(
                f"[magenta]{_safe(sub.description)}[/]  {_where(sub.target, 'target ')}"
            )
            for item in sub.items:
                seen = ""
                if item.grounding is not None and labels:
                    names = sorted({labels.get(p, "?") for p in item.grounding.primitives})
                    seen = f" [dim]({_safe(', '.join(names))})[/]"
                where = _where(item.grounding) if item.absent is None else _absent(item.absent)
                branch.add(f"[red]{_safe(item.name)}[/]  {where}{seen}")
        console.print(tree)


def _safe(text: str) -> str:
    """Rich markup of a text shown verbatim, control characters (escape sequences) neutralised."""
    from rich.markup import escape

    return escape(terminal_safe(text, newlines=False))


def _where(grounding, prefix: str = "") -> str:
    if grounding is None:
        return "[dim]ungrounded[/]"
    x, y, z = grounding.center
    return f"[green]{prefix}@ ({x:.2f}, {y:.2f}, {z:.2f})[/] conf {grounding.confidence:.2f}"


def _absent(record) -> str:
    text = f"[yellow]absent[/] [dim](nearest: {_safe(record.nearest)} {record.similarity:.2f}"
    if record.substitute:
        text += f"; substitute: {_safe(record.substitute)}"
    return text + ")[/]"


class Progress:
    """Iteration progress on stderr (silent when quiet)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def __call__(self, iteration: int, total: int, stage: str) -> None:
        if not self.quiet:
            print(f"[{iteration}/{total}] {stage}", file=sys.stderr, flush=True)


def finish(
    args: argparse.Namespace,
    result: PipelineResult,
    prims: PrimitiveSet,
    info: dict[str, Any],
    llm: LLM | None = None,
) -> int:
    """Write a run's outputs to `args.out` and print the grounded hierarchy (unless quiet)."""
    write_outputs(args.out, result, prims, info, llm_log=llm_log(llm))
    if not args.quiet:
        print_hierarchy(result.hierarchy, prims)
        say(f"wrote {args.out}/hierarchy.json, scene_graph.json, viewer.html")
    return 0
