"""`ashita view DIR [--serve] [--port P]`: rebuild DIR/viewer.html, optionally serve the graph with viser."""

from __future__ import annotations

import argparse
from pathlib import Path

from ashita.data import PrimitiveSet, TaskHierarchy, load_hierarchy, load_scene, load_scene_graph
from ashita.data.io import read_json, require
from ashita.data.outputs import MANIFEST, check_manifest, write_manifest
from ashita.errors import FormatError
from ashita.text.terminal import say
from ashita.viz.layout import ARRANGEMENTS, DEFAULT_LAYOUT, LayoutConfig

PAGE_NAME = "viewer.html"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "view",
        help="write the viewer page of an output folder (and optionally serve it with viser)",
        description=(
            "Rebuild DIR/viewer.html, a standalone offline page drawing the task-driven scene graph in 3D, "
            "from DIR/scene_graph.json, DIR/hierarchy.json and the scene (DIR/scene/ or the 'scene_dir' of "
            "DIR/config.json). With --serve, also show it interactively with viser."
        ),
    )
    parser.add_argument(
        "dir", metavar="DIR", type=Path, help="output folder of ashita run, ground or demo"
    )
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve the scene graph with viser until Ctrl-C (needs ashita[viewer])",
    )
    parser.add_argument(
        "--arrange",
        choices=ARRANGEMENTS,
        default=DEFAULT_LAYOUT.arrange,
        help="where item, subtask and task nodes sit: 'tree' (default; the hierarchy's edges do "
        "not cross) or 'centres' (each above its primitives); docs/viewer.md",
    )
    parser.add_argument(
        "--port", type=int, default=8080, help="port of the viser server (default 8080)"
    )
    parser.add_argument(
        "--host", default="0.0.0.0", help="address the viser server listens on (default 0.0.0.0)"
    )
    return parser


def find_scene_dir(folder: Path) -> Path | None:
    """DIR/scene if it is a folder, else the 'scene_dir' of DIR/config.json (relative to DIR), else None."""
    if (folder / "scene").is_dir():
        return folder / "scene"
    config_path = folder / "config.json"
    if not config_path.is_file():
        return None
    config = read_json(config_path)
    require(isinstance(config, dict), config_path, "config must be a JSON object")
    scene_dir = config.get("scene_dir")
    if scene_dir is None:
        return None
    require(
        isinstance(scene_dir, str) and scene_dir != "",
        config_path,
        "'scene_dir' must be a non-empty string",
    )
    path = Path(scene_dir)
    path = path if path.is_absolute() else folder / path
    require(path.is_dir(), config_path, f"scene_dir '{scene_dir}' is not a folder ({path})")
    return path


#: Seconds allowed for resolving --host (a name server that never answers must not hang us).
RESOLVE_TIMEOUT_S = 5.0


def check_listen_address(host: str, port: int) -> None:
    """Fail fast, with one line, if the viewer could not listen on host:port: an address that is
    not one (999.1.1.1), a name that does not resolve within seconds, a port in use or reserved."""
    import ipaddress
    import socket
    import threading

    looks_numeric = all(part.isdigit() for part in host.split(".")) or ":" in host
    if looks_numeric:
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise FormatError(f"--host {host}: not an IP address") from None
    answer: list = []

    def resolve() -> None:
        try:
            answer.append(
                socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
            )
        except (OSError, UnicodeError) as exc:
            answer.append(exc)

    # a daemon thread: one stuck in a resolver that never answers does not keep the process alive
    worker = threading.Thread(target=resolve, daemon=True)
    worker.start()
    worker.join(RESOLVE_TIMEOUT_S)
    if not answer:
        raise FormatError(f"--host {host}: no answer resolving it in {RESOLVE_TIMEOUT_S:g} s")
    if isinstance(answer[0], BaseException):
        raise FormatError(f"--host {host}: cannot resolve it ({answer[0]})")
    infos = answer[0]
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            raise FormatError(
                f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc})"
            ) from None


def run(args: argparse.Namespace) -> int:
    from ashita.viz.page import write_page

    folder: Path = args.dir
    if not folder.is_dir():
        raise FormatError(f"{folder}: output folder not found")
    if not 0 <= args.port <= 65535:
        raise FormatError(f"--port {args.port}: not a port number (0-65535)")
    if args.serve:
        check_listen_address(args.host, args.port)
    check_manifest(folder, ["scene_graph.json", "hierarchy.json", "config.json"])
    graph = load_scene_graph(folder / "scene_graph.json")
    hierarchy: TaskHierarchy | None = None
    if (folder / "hierarchy.json").is_file():
        hierarchy = load_hierarchy(folder / "hierarchy.json")
    scene_dir = find_scene_dir(folder)
    primitives: PrimitiveSet | None = load_scene(scene_dir) if scene_dir is not None else None
    title = f"ashita · {graph.scene}"
    page = folder / PAGE_NAME
    layout = LayoutConfig(arrange=args.arrange)
    write_page(page, graph, hierarchy, primitives, title, layout)
    if (folder / MANIFEST).is_file():  # the page was rebuilt: the set's manifest follows it
        write_manifest(folder, {"command": "view"})
    say(page, flush=True)
    if args.serve:
        from ashita.viz.serve import serve

        serve(
            graph, hierarchy, primitives, title=title, host=args.host, port=args.port, config=layout
        )
    return 0
