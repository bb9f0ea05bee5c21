"""Value checks for settings: one-line `ConfigError`s naming the setting, used by every config
dataclass's `__post_init__` (so the CLI, `--config FILE` and library callers get the same checks)."""

from __future__ import annotations

import math
from numbers import Integral, Real

from ashita.errors import ConfigError

#: Largest magnitude accepted for a coordinate or length in metres (a city is 1e4 m; beyond 1e6 m
#: squared distances lose all precision and products overflow).
MAX_METRES = 1e6


def _is_number(value: object) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def finite(name: str, value: object, low: float | None = None, high: float | None = None) -> None:
    """`value` is a finite number in [low, high] (either bound may be None)."""
    if not _is_number(value) or not math.isfinite(float(value)):  # type: ignore[arg-type]
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    number = float(value)  # type: ignore[arg-type]
    if low is not None and number < low:
        raise ConfigError(f"{name} must be at least {low:g}, got {value!r}")
    if high is not None and number > high:
        raise ConfigError(f"{name} must be at most {high:g}, got {value!r}")


def positive(name: str, value: object, high: float | None = None) -> None:
    """`value` is a finite number > 0 (and <= high)."""
    finite(name, value, high=high)
    if float(value) <= 0:  # type: ignore[arg-type]
        raise ConfigError(f"{name} must be positive, got {value!r}")


def unit_interval(name: str, value: object) -> None:
    finite(name, value, 0.0, 1.0)


def integer(name: str, value: object, low: int | None = None, high: int | None = None) -> None:
    """`value` is an int (not a bool) in [low, high]."""
    if not isinstance(value, Integral) or isinstance(value, bool):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if low is not None and value < low:
        raise ConfigError(f"{name} must be at least {low}, got {value}")
    if high is not None and value > high:
        raise ConfigError(f"{name} must be at most {high}, got {value}")


def optional(check, name: str, value: object, *args) -> None:
    """Apply `check` unless `value` is None."""
    if value is not None:
        check(name, value, *args)
