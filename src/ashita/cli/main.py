"""Entry point of the `ashita` command: dispatches to one module per command."""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence

from ashita.errors import AshitaError

# command name -> module under ashita.cli; each module has `add_parser(subparsers)` and `run(args) -> int`.
COMMANDS = {
    "hib": "hib",
    "ground": "ground",
    "run": "run",
    "demo": "demo",
    "bench": "bench",
    "view": "view",
    "frontend": "frontend",
    "render": "render",
    "import": "import_",
}


def build_parser() -> argparse.ArgumentParser:
    from ashita import __version__

    parser = argparse.ArgumentParser(
        prog="ashita",
        description="Scene-grounded hierarchical task analysis: task hierarchies and task-driven 3D scene graphs.",
    )
    parser.add_argument("--version", action="version", version=f"ashita {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(f"ashita.cli.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"ashita.cli.{module_name}":
                continue
            raise
        sub = module.add_parser(subparsers)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; every failure ends as one terminal-safe line on stderr and a non-zero exit."""
    restore = _terminate_as_exit()
    try:
        return _main(argv)
    except BrokenPipeError:
        # `ashita ... | head`: the reader left; say nothing (stdout is gone) and stop quietly.
        _silence_stdout()
        return 141
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM while starting up (imports, parsing)
        print("ashita: interrupted", file=sys.stderr)
        return 130
    finally:
        restore()


def _main(argv: Sequence[str] | None) -> int:
    from ashita.cli.options import check_options

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        check_options(args)
        return int(args._run(args) or 0)
    except BrokenPipeError:
        raise
    except AshitaError as exc:
        return _error(str(exc))
    except OSError as exc:  # unreadable input, unwritable output, a file where a folder goes
        return _error(_os_error_text(exc))
    except RecursionError:
        return _error("input nested too deeply")
    except MemoryError:
        return _error("out of memory (the input is too large)")
    except KeyboardInterrupt:
        print("ashita: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line, with the traceback on request
        if os.environ.get("ASHITA_DEBUG"):
            raise
        return _error(
            f"internal error {type(exc).__name__}: {exc} (a bug; rerun with ASHITA_DEBUG=1 for "
            "the traceback)",
            code=70,
        )


def _error(message: str, code: int = 2) -> int:
    from ashita.text.terminal import terminal_safe

    print(f"ashita: error: {terminal_safe(message, newlines=False)}", file=sys.stderr)
    return code


def _os_error_text(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def _terminate_as_exit():
    """SIGTERM (kill, timeout) unwinds like Ctrl-C, so temporary files and folders are removed."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    return lambda: signal.signal(signal.SIGTERM, previous)


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # not a real file (tests): nothing to flush
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
