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
from ashita.cli.flags import (
    Settings,
    add_config_options,
    read_saved,
    resolve_settings,
    settings_json,
)
from ashita.data import PrimitiveSet, TaskHierarchy, outputs, save_scene, save_scene_graph
from ashita.data.io import atomic_write_json
from ashita.errors import AshitaError
from ashita.hierarchy.wordbank import WordBank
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
    """Every setting as a flag (generated from the config dataclasses), presets and --config."""
    add_config_options(parser)
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def load_settings(args: argparse.Namespace, command: str) -> dict[str, Any] | None:
    """Resolve `args.settings` (defaults < --preset / --config FILE < flags); the saved config or None."""
    if getattr(args, "_saved_config", False) is not False:  # resolved already (check_options)
        return args._saved_config
    saved = read_saved(args.config, command) if args.config is not None else None
    args.settings = resolve_settings(args, saved)
    args._saved_config = saved
    return saved


def saved_input(args: argparse.Namespace, saved: dict[str, Any] | None, key: str) -> Any:
    """An input the command line left out, from the saved config (paths relative to its folder)."""
    if saved is None or key not in saved:
        return None
    value = saved[key]
    if key in ("scene_dir", "hierarchy"):
        if not isinstance(value, str):
            raise AshitaError(f"{args.config}: '{key}' must be a path")
        return args.config.parent / value
    if key == "tasks":
        if not isinstance(value, list) or not all(isinstance(t, str) for t in value):
            raise AshitaError(f"{args.config}: 'tasks' must be a list of texts")
    return value


def _settings(args: argparse.Namespace) -> Settings:
    if getattr(args, "settings", None) is None:
        args.settings = resolve_settings(args, None)
    return args.settings


def pipeline_config(args: argparse.Namespace) -> PipelineConfig:
    return _settings(args).pipeline


def run_info(args: argparse.Namespace, info: dict[str, Any]) -> dict[str, Any]:
    """What `config.json` records besides the pipeline: the inputs, models and other settings."""
    sections = settings_json(_settings(args))
    sections.pop("pipeline")
    return {**info, **sections}


def build_wordbank(args: argparse.Namespace, encoder: TextEncoder) -> WordBank | None:
    """The word bank the settings name (None when refinement is off: nothing uses it)."""
    settings = _settings(args)
    if not settings.pipeline.refinement:
        return None
    return WordBank.build(encoder, settings.wordbank)


def resolve_encoder(args: argparse.Namespace, prims: PrimitiveSet) -> TextEncoder:
    models = _settings(args).models
    spec = models.encoder or prims.encoder
    check_encoder_match(prims.encoder, spec, force=models.force_encoder)
    return make_encoder(spec)


def resolve_llm(args: argparse.Namespace, encoder_spec: str) -> LLM:
    settings = _settings(args)
    models = settings.models
    cache = models.llm_cache
    if cache is None and models.llm != "offline":
        cache = (
            Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ashita" / "llm.sqlite"
        )
    return make_llm(
        models.llm,
        base_url=models.llm_base_url,
        cache_path=cache,
        timeout_s=models.llm_timeout,
        encoder_spec=encoder_spec,
        offline=settings.offline,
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
    text = f"[green]{prefix}@ ({x:.2f}, {y:.2f}, {z:.2f})[/] conf {grounding.confidence:.2f}"
    kind = grounding.kind_confidence
    return text if kind is None else f"{text} kind {kind:.2f}"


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
