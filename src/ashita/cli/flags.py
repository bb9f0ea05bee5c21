"""Command-line flags generated from the config dataclasses; presets; `--config FILE`.

Every leaf of the settings tree (`Settings`: the pipeline's `PipelineConfig` at the root, the word
bank's and the offline reasoner's configs beside it) is one flag with a dotted name, its field's
docstring as help: `--iterations`, `--scene.bottom-up.hib.beta`, `--scene.context.sigma`,
`--refine.item-threshold`, `--wordbank.names-path`, `--offline.embedding-weight`. Booleans come as
`--NAME` / `--no-NAME` pairs (`--no-spatial-update`, `--no-refinement` are the paper's ablation
switches as generated); a setting that may be None takes the word `none`. The paper's and the older
short flags are aliases (`ALIASES`). A field added to any of these dataclasses becomes a flag, a key
of `config.json` and a setting `--config FILE` restores, with no edit here. See
docs/configuration.md.

Precedence: defaults < `--preset NAME` or `--config FILE` < explicit flags.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any

from ashita import checks
from ashita.backends.llm.offline import OfflineConfig
from ashita.config_tree import (
    Leaf,
    coerce,
    field_types,
    from_json,
    leaves,
    optional_inner,
    subtree_docs,
    to_json,
    with_overrides,
)
from ashita.data.io import read_json
from ashita.errors import AshitaError, ConfigError
from ashita.hierarchy.wordbank import WordBankConfig
from ashita.pipeline import PipelineConfig

_DEST = "cfg:"


@dataclass(frozen=True)
class ModelsConfig:
    """The models a run uses (the short flags `--encoder`, `--llm`, ... set these)."""

    encoder: str | None = None
    """Text encoder spec; none uses the scene's own encoder."""
    force_encoder: bool = False
    """Use `encoder` even if the scene's features were made by another encoder."""
    llm: str = "offline"
    """offline, openai:MODEL, ollama:MODEL, llamacpp:smollm2, llamacpp:PATH.gguf, replay[:SPEC]."""
    llm_base_url: str | None = None
    """OpenAI-compatible server (vLLM, llama.cpp, LM Studio); none: the backend's default."""
    llm_cache: Path | None = None
    """SQLite answer cache; none: ~/.cache/ashita/llm.sqlite for network LLMs, no cache for offline."""
    llm_timeout: float = 60.0
    """Seconds per LLM request."""

    def __post_init__(self) -> None:
        checks.positive("llm_timeout", self.llm_timeout, 86_400.0)
        if self.encoder is not None:
            from ashita.backends.embedding import check_spec

            try:
                check_spec(self.encoder)
            except AshitaError as exc:
                raise ConfigError(f"encoder: {exc}") from None


@dataclass(frozen=True)
class Settings:
    """Everything a run of `ashita run`, `ground` or `demo` is configured by, besides its inputs."""

    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """The alternating loop (its fields are flags without a prefix: `--iterations`, `--scene.*`)."""
    models: ModelsConfig = field(default_factory=ModelsConfig)
    """Text encoder and LLM (`--models.*`, or the short flags `--encoder`, `--llm`, ...)."""
    wordbank: WordBankConfig = field(default_factory=WordBankConfig)
    """The word bank of the task update (`--wordbank.*`)."""
    offline: OfflineConfig = field(default_factory=OfflineConfig)
    """The offline reasoner, used with `--llm offline` (`--offline.*`)."""


ROOT = "pipeline"
"""The subtree whose fields are flags without a prefix."""


def flag_path(path: tuple[str, ...]) -> tuple[str, ...]:
    """Settings path -> the path its flag names (the pipeline's fields sit at the root)."""
    return path[1:] if path[0] == ROOT else path


def flag_name(path: tuple[str, ...], negative: bool = False) -> str:
    """`--scene.bottom-up.hib.beta` for ("pipeline", "scene", "bottom_up", "hib", "beta")."""
    parts = [p.replace("_", "-") for p in flag_path(path)]
    if negative:
        parts[-1] = "no-" + parts[-1]
    return "--" + ".".join(parts)


@dataclass(frozen=True)
class Alias:
    """A flag kept from the paper's switches or older versions: sets one setting."""

    flag: str
    path: tuple[str, ...]
    help: str
    value: Any = None
    """For a switch: the value it sets (None: the flag takes an argument)."""
    parse: Callable[[str], Any] | None = None
    """Turns the argument into the setting's value (None: as the setting's own flag does)."""


def _negative_disables(text: str) -> float | None:
    number = float(text)
    return None if number < 0 else number


ALIASES: tuple[Alias, ...] = (
    Alias("--encoder", ("models", "encoder"), "text encoder (default: the scene's own encoder)"),
    Alias(
        "--force-encoder",
        ("models", "force_encoder"),
        "use --encoder even if the scene was made by another",
        value=True,
    ),
    Alias("--llm", ("models", "llm"), "offline (default), openai:MODEL, llamacpp:NAME, ..."),
    Alias("--llm-base-url", ("models", "llm_base_url"), "OpenAI-compatible server URL"),
    Alias("--llm-cache", ("models", "llm_cache"), "SQLite answer cache file"),
    Alias("--llm-timeout", ("models", "llm_timeout"), "seconds per LLM request"),
    Alias("--beta", ("pipeline", "scene", "bottom_up", "hib", "beta"), "H-IB beta"),
    Alias(
        "--solver", ("pipeline", "scene", "bottom_up", "solver"), "H-IB, or recursive IB (ablation)"
    ),
    Alias(
        "--similarity-threshold",
        ("pipeline", "scene", "bottom_up", "similarity_threshold"),
        "min-max normalised similarity filter; negative disables",
        parse=_negative_disables,
    ),
    Alias(
        "--temperature",
        ("pipeline", "scene", "bottom_up", "temperature"),
        "softmax temperature of p(item|primitive)",
    ),
    Alias(
        "--item-threshold",
        ("pipeline", "refine", "item_threshold"),
        "r_s: LLM score to add an item",
    ),
    Alias(
        "--task-threshold",
        ("pipeline", "refine", "task_threshold"),
        "r_t: LLM score to offer an item for a new subtask",
    ),
    Alias(
        "--grounding",
        ("pipeline", "scene", "grounding"),
        "context: each task's items choose their instances jointly (default); paper: the paper's "
        "top-down pruning",
    ),
    Alias(
        "--no-top-down",
        ("pipeline", "scene", "top_down"),
        "the paper's ablation without top-down pruning; only with --grounding paper (context "
        "grounding has no top-down pruning to skip: refused there)",
        value=False,
    ),
)
"""Short flags: the paper's ablation switches and the flags of earlier versions."""


def settings_leaves(settings: Settings | None = None) -> list[Leaf]:
    return leaves(settings or Settings())


def _scalar_parser(tp: Any) -> tuple[Callable[[str], Any], str | None, list[str] | None]:
    """(argument converter, metavar, choices) of a leaf type."""
    inner = optional_inner(tp)
    if inner is not None:
        parse, metavar, choices = _scalar_parser(inner)

        def maybe(text: str) -> Any:
            return None if text.strip().lower() == "none" else parse(text)

        return maybe, metavar, None if choices is None else [*choices, "none"]
    if isinstance(tp, type) and issubclass(tp, Enum):
        return str, None, [str(m.value) for m in tp]
    if tp is int:
        return int, "N", None
    if tp is float:
        return float, "X", None
    if tp is str:
        return str, "TEXT", None
    if tp is Path:
        return Path, "PATH", None
    return json.loads, "JSON", None


def _help(leaf: Leaf) -> str:
    doc = " ".join(leaf.doc.split("\n\n")[0].split()) or leaf.dotted
    default = to_json(leaf.value)
    if isinstance(default, list):
        default = " ".join(map(str, default))
    doc = doc.replace("%", "%%")
    return f"{doc} (default: {'none' if default is None else default})"


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Every setting as a flag, grouped by config class, plus the aliases, --preset and --config."""
    # The usage line names the command's own arguments, not the ~60 setting flags (see --help).
    usage = parser.format_usage().removeprefix("usage: ").strip()
    parser.usage = " ".join(usage.split()) + " [--preset NAME | --config FILE] [SETTING ...]"
    parser.add_argument(
        "--preset",
        metavar="NAME",
        help="start from a registered benchmark method's settings: "
        "ashita (the defaults), ashita-paper, recursive-ib, no-top-down, no-spatial-update, "
        "no-refinement, or any other registered pipeline variant",
    )
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="rerun a saved DIR/config.json: its inputs, models and settings (flags given beside "
        "it override them)",
    )
    aliases = parser.add_argument_group(
        "short flags (the paper's ablation switches, earlier flags)"
    )
    by_path = {leaf.path: leaf for leaf in settings_leaves()}
    for alias in ALIASES:
        leaf = by_path[alias.path]
        dest = _DEST + ".".join(alias.path)
        if alias.value is not None:
            aliases.add_argument(
                alias.flag,
                dest=dest,
                action="store_const",
                const=alias.value,
                default=argparse.SUPPRESS,
                help=f"{alias.help} (= {flag_name(alias.path, negative=alias.value is False)})",
            )
            continue
        parse, metavar, choices = _scalar_parser(leaf.type)
        aliases.add_argument(
            alias.flag,
            dest=dest,
            type=alias.parse or parse,
            metavar=metavar if choices is None else None,
            choices=None if alias.parse else choices,
            default=argparse.SUPPRESS,
            help=f"{alias.help} (= {flag_name(alias.path)})",
        )
    groups: dict[tuple[str, ...], argparse._ArgumentGroup] = {}
    group_docs = subtree_docs(Settings)
    for leaf in settings_leaves():
        where = leaf.path[:-1]
        if where not in groups:
            title = ".".join(p.replace("_", "-") for p in flag_path(where)) or "pipeline"
            doc = " ".join(group_docs.get(where, "").split())
            groups[where] = parser.add_argument_group(f"settings: {title}", doc or None)
        _add_leaf(groups[where], leaf)


def _add_leaf(group: argparse._ArgumentGroup, leaf: Leaf) -> None:
    dest = _DEST + leaf.dotted
    if leaf.type is bool:
        # Both forms work; help shows the one that changes the default.
        for value in (True, False):
            shown = value != bool(leaf.value)
            group.add_argument(
                flag_name(leaf.path, negative=not value),
                dest=dest,
                action="store_const",
                const=value,
                default=argparse.SUPPRESS,
                help=_help(leaf) if shown else argparse.SUPPRESS,
            )
        return
    parse, metavar, choices = _scalar_parser(leaf.type)
    nargs: int | str | None = None
    args: tuple[Any, ...] = getattr(leaf.type, "__args__", ())
    if getattr(leaf.type, "__origin__", None) is tuple:
        nargs = "*" if len(args) == 2 and args[1] is Ellipsis else len(args)
        parse, metavar, choices = _scalar_parser(args[0])
    group.add_argument(
        flag_name(leaf.path),
        dest=dest,
        type=parse,
        nargs=nargs,
        metavar=metavar if choices is None else None,
        choices=choices,
        default=argparse.SUPPRESS,
        help=_help(leaf),
    )


def explicit_settings(args: argparse.Namespace) -> dict[tuple[str, ...], Any]:
    """Settings path -> typed value, for the setting flags given on the command line."""
    types = {leaf.path: leaf.type for leaf in settings_leaves()}
    out: dict[tuple[str, ...], Any] = {}
    for key, value in vars(args).items():
        if key.startswith(_DEST):
            path = tuple(key[len(_DEST) :].split("."))
            out[path] = coerce(types[path], value, flag_name(path))
    return out


def preset_settings(name: str) -> PipelineConfig:
    """The pipeline settings of a registered benchmark method (`ashita bench --list-methods`)."""
    from ashita.eval.methods import METHODS, PipelineMethod

    method = METHODS.get(name)
    if method is not None and method.llm is not None:
        # a row with its own model: its settings are another preset's, its LLM is --llm's business
        raise ConfigError(
            f"preset '{name}' is a benchmark row with its own LLM: use --llm {method.llm} "
            "(and the default settings)"
        )
    if method is None or not isinstance(method.predict, PipelineMethod):
        known = [
            n for n, m in METHODS.items() if isinstance(m.predict, PipelineMethod) and m.llm is None
        ]
        raise ConfigError(f"unknown preset '{name}' (known: {', '.join(known)})")
    return method.predict.config


SAVED_SECTIONS = tuple(f.name for f in fields(Settings))
"""The keys of `config.json` that hold settings (the rest are the run's inputs and models)."""


def settings_from_saved(saved: dict[str, Any], where: str) -> Settings:
    """The settings a `config.json` records (sections it lacks keep their defaults)."""
    types = field_types(Settings)
    parts = {
        name: from_json(tp, saved[name], f"{where}: {name}")
        for name, tp in types.items()
        if name in saved
    }
    return Settings(**parts)


def read_saved(path: Path, command: str) -> dict[str, Any]:
    """A saved `config.json`, checked to be one of this command's runs."""
    saved = read_json(path)
    if not isinstance(saved, dict) or "pipeline" not in saved:
        raise ConfigError(f"{path}: not an ashita run's config.json (no 'pipeline' settings)")
    if saved.get("command") != command:
        raise ConfigError(
            f"{path}: a config of `ashita {saved.get('command')}`, not of `ashita {command}`"
        )
    return saved


def resolve_settings(args: argparse.Namespace, saved: dict[str, Any] | None) -> Settings:
    """Defaults, then the preset or the saved config, then the explicit flags."""
    explicit = explicit_settings(args)
    if saved is not None and args.preset:
        raise ConfigError("--preset and --config both name the settings: give one")
    if saved is not None:
        base = settings_from_saved(saved, str(args.config))
    elif args.preset:
        base = Settings(pipeline=preset_settings(args.preset))
    else:
        base = Settings()
    try:
        return with_overrides(base, explicit)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None


def settings_json(settings: Settings) -> dict[str, Any]:
    """The settings sections of `config.json`."""
    return {f.name: to_json(getattr(settings, f.name)) for f in fields(Settings)}
