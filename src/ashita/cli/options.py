"""Checks of command-line options that are not config-dataclass fields (those check themselves in
`__post_init__`): run once on the parsed arguments, before a command reads or computes anything."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from ashita import checks
from ashita.errors import ConfigError

#: Longest task text or name accepted on the command line.
MAX_TEXT = 10_000


def _text(name: str, value: Any) -> None:
    values = value if isinstance(value, list) else [value]
    for text in values:
        if not isinstance(text, str) or not text.strip():
            raise ConfigError(f"{name} must not be empty or blank")
        if len(text) > MAX_TEXT:
            raise ConfigError(f"{name} is {len(text)} characters long (at most {MAX_TEXT})")
        if "\x00" in text:
            raise ConfigError(f"{name} contains a NUL character")


def _spec(name: str, value: Any) -> None:
    from ashita.backends.embedding import check_spec

    _text(name, value)
    try:
        check_spec(value)
    except Exception as exc:  # BackendError: a malformed spec is a bad option here
        raise ConfigError(f"{name}: {exc}") from None


def _host(name: str, value: Any) -> None:
    _text(name, value)
    if any(c.isspace() for c in value) or "/" in value:
        raise ConfigError(f"{name} '{value}' is not a host name or address")


# argparse dest -> check(flag, value); absent or None values are not checked.
OPTION_CHECKS: dict[str, Callable[[str, Any], None]] = {
    "llm_timeout": lambda n, v: checks.positive(n, v, 86_400.0),
    "seed": lambda n, v: checks.integer(n, v, 0, 2**32 - 1),
    "workers": lambda n, v: checks.integer(n, v, 1, 1024),
    "port": lambda n, v: checks.integer(n, v, 0, 65535),
    "host": _host,
    "drift": lambda n, v: checks.finite(n, v, 0.0, 10.0),
    "feature_noise": lambda n, v: checks.finite(n, v, 0.0, 100.0),
    "optimise_every": lambda n, v: checks.integer(n, v, 0, 1_000_000),
    "stride": lambda n, v: checks.integer(n, v, 1, 1_000_000),
    "min_observations": lambda n, v: checks.integer(n, v, 1, 1_000_000),
    "preset": _text,
    "task": _text,
    "name": _text,
    "encoder": _spec,
}


def check_options(args: argparse.Namespace) -> None:
    """Raise a ConfigError naming the first out-of-range option; also build the method config
    of commands that have one, so that its `__post_init__` checks run before any work."""
    for dest, check in OPTION_CHECKS.items():
        value = getattr(args, dest, None)
        if value is not None:
            check("--" + dest.replace("_", "-"), value)
    if hasattr(args, "preset"):  # run, ground, demo: the settings tree, --preset, --config FILE
        from ashita.cli.common import load_settings

        load_settings(args, args.command)
    if getattr(args, "command", None) == "render":
        from ashita.frontend.synthetic import SurveyConfig

        SurveyConfig(
            width=args.width, height=args.height, spacing=args.spacing, spin_frames=args.spin_frames
        )
    beta = getattr(args, "beta", None)
    if getattr(args, "command", None) == "hib" and beta is not None:
        from ashita.ib.hib import HIBConfig

        try:
            HIBConfig(beta=beta)
        except ConfigError as exc:
            raise ConfigError(f"--beta {beta}: {exc}") from None
