"""Configuration dataclasses as one tree: dotted names, field docstrings, JSON round trip, overrides.

Every setting of ashita is a field of a frozen config dataclass (`PipelineConfig` and the classes it
nests, `WordBankConfig`, `OfflineConfig`, ...), documented by the string literal that follows the
field. This module walks such a tree generically, so that a field added to any of these classes is
at once a command-line flag (`ashita.cli.flags`), a key of the saved `config.json` and a setting
that `--config FILE` restores; nothing restates a default by hand. See docs/configuration.md.
"""

from __future__ import annotations

import ast
import functools
import inspect
import json
import textwrap
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from ashita.errors import ConfigError


@dataclass(frozen=True)
class Leaf:
    """One setting of a config tree: where it sits, its type, its value in the walked tree, its doc."""

    path: tuple[str, ...]
    """Field names from the root ("scene", "bottom_up", "temperature")."""
    type: Any
    """The field's resolved annotation."""
    value: Any
    """Its value in the walked instance (the default when walking defaults)."""
    doc: str
    """The field's docstring (empty when it has none)."""

    @property
    def dotted(self) -> str:
        return ".".join(self.path)


def is_config_class(tp: Any) -> bool:
    """Whether an annotation is a (nested) config dataclass rather than a setting."""
    return isinstance(tp, type) and is_dataclass(tp)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> the docstring written under it (in the class or one of its dataclass bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # classes made at run time have no source
            continue
        body = ast.parse(source).body[0]
        if not isinstance(body, ast.ClassDef):
            continue
        statements = body.body
        for node, after in zip(statements, statements[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """Field name -> resolved annotation (string annotations evaluated in the class's module)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls) if f.init}


def leaves(config: Any, prefix: tuple[str, ...] = ()) -> list[Leaf]:
    """Every setting of a config instance, depth first in field order; nested configs recurse."""
    if not is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"leaves() needs a config dataclass instance, got {config!r}")
    out: list[Leaf] = []
    docs = field_docs(type(config))
    for name, tp in field_types(type(config)).items():
        value = getattr(config, name)
        if is_config_class(tp) and is_dataclass(value):
            out += leaves(value, (*prefix, name))
        else:
            out.append(Leaf((*prefix, name), tp, value, docs.get(name, "")))
    return out


def subtree_docs(config_cls: type, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], str]:
    """Path -> docstring of every nested config field (the groups of the tree)."""
    out: dict[tuple[str, ...], str] = {}
    docs = field_docs(config_cls)
    for name, tp in field_types(config_cls).items():
        if is_config_class(tp):
            out[prefix + (name,)] = docs.get(name, "")
            out.update(subtree_docs(tp, prefix + (name,)))
    return out


def to_json(value: Any) -> Any:
    """A config (or any value in one) as plain JSON: enums by value, tuples as lists, paths as text."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_json(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def optional_inner(tp: Any) -> Any | None:
    """X for an annotation `X | None`, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def coerce(tp: Any, value: Any, where: str) -> Any:
    """`value` (parsed JSON or a CLI value) as the annotation `tp` asks; ConfigError if it cannot be."""
    inner = optional_inner(tp)
    if inner is not None:
        return None if value is None else coerce(inner, value, where)
    if tp is Any:
        return value
    if is_config_class(tp):
        return from_json(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, Enum):
        if isinstance(value, tp):
            return value
        try:
            return tp(value)
        except ValueError:
            known = ", ".join(str(m.value) for m in tp)
            raise ConfigError(f"{where}: '{value}' is not one of {known}") from None
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected text, got {value!r}")
    if tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
        raise ConfigError(f"{where}: expected a path, got {value!r}")
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v, f"{where}[{k}]") for k, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            coerce(a, v, f"{where}[{k}]") for k, (a, v) in enumerate(zip(args, value, strict=True))
        )
    return value  # an annotation this walker does not know: passed through as given


def from_json(cls: type, obj: Any, where: str = "config") -> Any:
    """The config `cls` from its JSON form; absent keys keep their defaults, unknown keys are errors."""
    if not isinstance(obj, Mapping):
        raise ConfigError(f"{where}: expected an object of settings, got {obj!r}")
    types_ = field_types(cls)
    unknown = sorted(set(obj) - set(types_))
    if unknown:
        raise ConfigError(
            f"{where}: unknown setting{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
            f"(known: {', '.join(types_)})"
        )
    values = {name: coerce(types_[name], obj[name], f"{where}.{name}") for name in obj}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def with_overrides(config: Any, overrides: Mapping[tuple[str, ...], Any]) -> Any:
    """A copy of `config` with the settings at the given paths replaced (values already typed)."""
    direct: dict[str, Any] = {}
    nested: dict[str, dict[tuple[str, ...], Any]] = {}
    for path, value in overrides.items():
        if len(path) == 1:
            direct[path[0]] = value
        else:
            nested.setdefault(path[0], {})[path[1:]] = value
    for name, sub in nested.items():
        direct[name] = with_overrides(getattr(config, name), sub)
    unknown = sorted(set(direct) - {f.name for f in fields(config)})
    if unknown:
        raise ConfigError(f"unknown setting {', '.join(unknown)} of {type(config).__name__}")
    return replace(config, **direct) if direct else config


def get_path(config: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        config = getattr(config, name)
    return config


def dumps(value: Any) -> str:
    """Canonical JSON text of a config (sorted keys), e.g. for comparing two trees."""
    return json.dumps(to_json(value), sort_keys=True)


__all__ = [
    "Leaf",
    "coerce",
    "dumps",
    "field_docs",
    "field_types",
    "from_json",
    "get_path",
    "is_config_class",
    "leaves",
    "optional_inner",
    "subtree_docs",
    "to_json",
    "with_overrides",
]
