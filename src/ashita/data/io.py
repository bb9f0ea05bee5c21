"""Atomic file writes and JSON reading with one-line errors."""

from __future__ import annotations

import errno
import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ashita.errors import FormatError


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        set_output_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def set_output_mode(path: str | os.PathLike, folder: bool = False) -> None:
    """Give a file made by mkstemp (0600) or a folder made by mkdtemp (0700) the mode that the
    umask gives ordinary outputs."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if folder else 0o666) & ~umask)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    atomic_write_bytes(path, buffer.getvalue())


#: Largest JSON file read (a scene of a million primitives is ~150 MB).
MAX_JSON_BYTES = 512 * 1024 * 1024
#: Deepest nesting of arrays and objects accepted in a JSON file (ashita's formats need < 12).
MAX_JSON_DEPTH = 64


def describe_unusable(path: str | os.PathLike, what: str = "file") -> str | None:
    """Why `path` cannot be read as a regular file (None when it can): missing, a folder, a
    device or FIFO, a broken symlink, a symlink loop."""
    path = Path(path)
    try:
        info = path.stat()
    except RuntimeError:  # pragma: no cover - Python < 3.13 on some loops
        return f"{path}: symlink loop"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return f"{path}: symlink loop"
        if path.is_symlink():
            return f"{path}: symlink to a missing {what} ({os.readlink(path)})"
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            return f"{path}: {what} not found"
        return f"{path}: {exc.strerror or exc}"
    if stat.S_ISDIR(info.st_mode):
        return f"{path}: is a folder, expected a {what}"
    if not stat.S_ISREG(info.st_mode):
        kind = (
            "device"
            if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode)
            else "FIFO or socket"
        )
        return f"{path}: is a {kind}, not a {what}"
    return None


def check_regular_file(path: str | os.PathLike, what: str = "file") -> None:
    """Raise a FormatError unless `path` is a regular file (or a symlink to one)."""
    problem = describe_unusable(path, what)
    if problem is not None:
        raise FormatError(problem)


def read_bytes_capped(path: str | os.PathLike, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most `limit` bytes; anything else is a FormatError."""
    check_regular_file(path, what)
    size = os.path.getsize(path)
    if size > limit:
        raise FormatError(f"{path}: {size} bytes, more than the {limit} bytes a {what} may have")
    with open(path, "rb") as handle:
        data = handle.read(limit + 1)
    if len(data) > limit:  # grew while being read
        raise FormatError(f"{path}: more than the {limit} bytes a {what} may have")
    return data


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def parse_json(text: str | bytes, path: str | os.PathLike, allow_nan: bool = False) -> Any:
    """Parse strict JSON (no NaN/Infinity unless `allow_nan`, for other programs' files that
    Python's json wrote) of bounded depth; errors are FormatErrors naming `path`."""
    try:
        obj = json.loads(text, parse_constant=None if allow_nan else _refuse_constant)
    except RecursionError:
        raise FormatError(f"{path}: JSON nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError, huge ints, NaN
        reason = " ".join(str(exc).split())[:200]
        raise FormatError(f"{path}: not valid JSON ({reason})") from None
    depth = json_depth(obj)
    if depth > MAX_JSON_DEPTH:
        raise FormatError(f"{path}: JSON nested {depth} levels deep (at most {MAX_JSON_DEPTH})")
    return obj


def json_depth(obj: Any) -> int:
    """Nesting depth of arrays and objects (0 for a scalar), without recursion."""
    deepest = 0
    stack = [(obj, 1)]
    while stack:
        value, depth = stack.pop()
        children: Any
        if isinstance(value, dict):
            children = value.values()
        elif isinstance(value, list):
            children = value
        else:
            continue
        deepest = max(deepest, depth)
        if depth <= MAX_JSON_DEPTH:
            stack.extend((child, depth + 1) for child in children)
    return deepest


def read_json(path: str | os.PathLike, limit: int = MAX_JSON_BYTES, allow_nan: bool = False) -> Any:
    """Read a JSON file; a missing, oversized, malformed or too deep file is a FormatError naming it."""
    data = read_bytes_capped(path, limit, "file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not valid JSON (not UTF-8: {exc.reason})") from None
    return parse_json(text, path, allow_nan)


def require(condition: object, path: str | os.PathLike, message: str) -> None:
    """Raise a FormatError `path: message` unless `condition` holds."""
    if not condition:
        raise FormatError(f"{path}: {message}")


def as_vector3(value: Any, path: str | os.PathLike, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: {what} is not a list of 3 numbers") from None
    require(array.shape == (3,), path, f"{what} must have 3 numbers, got shape {array.shape}")
    require(bool(np.all(np.isfinite(array))), path, f"{what} has a non-finite value")
    return array
