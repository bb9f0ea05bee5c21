"""Text that is safe to print to a terminal: control characters shown, never obeyed."""

from __future__ import annotations

import re
import sys
from typing import Any, TextIO

# C0 controls except tab and newline, DEL, C1 controls, and the bidirectional overrides and
# isolates (text that reads differently from how it is stored).
_UNSAFE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def _escape(match: re.Match[str]) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def terminal_safe(text: Any, newlines: bool = True) -> str:
    """`str(text)` with every control character (ESC, CR, BEL, ...) written as a visible escape
    such as `\\x1b`; newlines (and tabs) stay unless `newlines` is False."""
    safe = _UNSAFE.sub(_escape, str(text))
    if not newlines:
        safe = safe.replace("\n", "\\n").replace("\t", "\\t")
    return safe


def say(*parts: Any, file: TextIO | None = None, flush: bool = False) -> None:
    """`print` of terminal-safe text (stdout by default)."""
    print(*(terminal_safe(p) for p in parts), file=file or sys.stdout, flush=flush)
