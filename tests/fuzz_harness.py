"""Fuzzing every loader and command-line option (issue 14): valid base documents of each file
format, mutations that are invalid by construction or arbitrary, and one oracle.

Oracle, per generated input:
- no exception other than ashita's own errors escapes a loader (a traceback), and `main` never
  raises or answers "internal error" (exit 70);
- nothing runs longer than `TIMEOUT_S` (a hang);
- an input invalid by construction is refused: the loader raises an AshitaError, the command
  exits non-zero with one `ashita: error:` line (or argparse's usage error).

Used by tests/test_fuzz.py (a fast subset) and benchmarks/fuzz.py (the long run with counts).
"""

from __future__ import annotations

import contextlib
import copy
import gzip
import io
import json
import os
import pickle
import signal
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ashita.errors import AshitaError

TIMEOUT_S = 20.0
ENCODER = "wordllama:l2_supercat_256"


class Hang(BaseException):
    """Raised by the alarm when one input runs past TIMEOUT_S."""


@dataclass
class Stats:
    """Counts of inputs and outcomes, per target; failures kept for the report."""

    inputs: Counter = field(default_factory=Counter)
    outcomes: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    strict: bool = True  # raise at the first failure (tests); else collect (the long run)

    def fail(self, target: str, what: str) -> None:
        self.outcomes[(target, "FAILURE")] += 1
        self.failures.append(f"{target}: {what}")
        if self.strict:
            raise AssertionError(f"{target}: {what}")

    def total(self) -> int:
        return sum(self.inputs.values())


STATS = Stats()


@contextlib.contextmanager
def time_limit(seconds: float = TIMEOUT_S):
    def on_alarm(signum, frame):
        raise Hang

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def accepted(target: str, label: str, call, stats: Stats) -> bool:
    """Run one input under the time limit: count a refusal, record a hang or a crash; True if accepted."""
    try:
        with time_limit():
            call()
    except AshitaError:
        stats.outcomes[(target, "refused")] += 1
        return False
    except Hang:
        stats.fail(target, f"hang on {label}")
        return False
    except Exception as exc:  # a traceback for the user
        stats.fail(target, f"{type(exc).__name__}: {exc!s:.200} on {label}")
        return False
    return True


# ----------------------------------------------------------------------------- base documents


def base_scene() -> dict[str, Any]:
    return {
        "format": "ashita.scene/1",
        "name": "fuzz",
        "encoder": ENCODER,
        "features": "features.npy",
        "primitives": [
            {"id": k, "center": [0.5 * k, 1.0, 0.4], "extent": [0.3, 0.3, 0.3], "label": lab}
            for k, lab in enumerate(["sink", "plate", "fork", "towel"])
        ],
    }


def base_features(n: int = 4, dim: int = 8) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(n, dim)).astype(np.float32)


def _grounding(k: int) -> dict[str, Any]:
    return {"center": [k, 1.0, 0.5], "extent": [0.3, 0.3, 0.3], "radius": 0.2,
            "confidence": 0.7, "primitives": [k]}  # fmt: skip


def base_hierarchy() -> dict[str, Any]:
    return {
        "format": "ashita.hierarchy/1",
        "tasks": [
            {
                "id": "dinner",
                "description": "prepare for dinner",
                "grounding": _grounding(0),
                "subtasks": [
                    {
                        "id": "dinner.s0",
                        "description": "set the table",
                        "grounding": _grounding(1),
                        "target": _grounding(1),
                        "items": [
                            {
                                "id": "dinner.s0.i0",
                                "name": "plate",
                                "role": "target",
                                "grounding": _grounding(1),
                            },
                            {
                                "id": "dinner.s0.i1",
                                "name": "fork",
                                "role": "support",
                                "grounding": None,
                                "absent": {"nearest": "spoon", "similarity": 0.4},
                            },
                        ],  # fmt: skip
                    }
                ],
            }
        ],
    }


def base_scene_graph() -> dict[str, Any]:
    def node(node_id, layer, entity=None, **extra):
        return {"id": node_id, "layer": layer, "name": node_id, "entity": entity,
                "center": [1.0, 1.0, 0.5], "extent": [0.3, 0.3, 0.3], "confidence": 0.8, **extra}  # fmt: skip

    return {
        "format": "ashita.scene_graph/1",
        "scene": "fuzz",
        "encoder": ENCODER,
        "layers": ["primitives", "items", "subtasks", "tasks"],
        "nodes": [
            node("p0", "primitives", primitive_id=0),
            node("i0", "items", "dinner.s0.i0"),
            node("s0", "subtasks", "dinner.s0"),
            node("t0", "tasks", "dinner"),
        ],
        "edges": [["p0", "i0"], ["i0", "s0"], ["s0", "t0"]],
    }


def base_problem() -> dict[str, Any]:
    return {
        "relevance": [[0.9, 0.1], [0.8, 0.2], [0.1, 0.9], [0.2, 0.8]],
        "chain": [[[1.0], [1.0]]],
        "beta": 5.0,
        "max_iters": 50,
        "description": "fuzz",
    }


def base_knowledge() -> dict[str, Any]:
    return {
        "format": "ashita.knowledge/1",
        "items": {"plate": ["dish"], "fork": [], "sink": ["basin"]},
        "activities": [
            {
                "name": "prepare for dinner",
                "aliases": ["make dinner"],
                "subtasks": [{"description": "set the table", "items": ["plate", "fork"]}],
            },
            {
                "name": "wash up",
                "subtasks": [{"description": "wash the plates", "items": ["sink"]}],
            },
        ],
        "relevance": {"plate": {"prepare for dinner": 0.9}},
        "places": ["sink"],
    }


def base_case_tasks() -> dict[str, Any]:
    return {
        "format": "ashita.bench_tasks/1",
        "name": "fuzz-case",
        "house": "fuzz",
        "setting": "gt",
        "source": "procedural",
        "twin_heavy": False,
        "encoder": ENCODER,
        "rooms": [
            {
                "id": "kitchen_0",
                "kind": "kitchen",
                "name": "kitchen",
                "min": [0, 0, 0],
                "max": [4, 4, 3],
            }
        ],
        "objects": [
            {
                "id": k,
                "label": lab,
                "room": "kitchen_0",
                "center": [0.5 * k, 1.0, 0.4],
                "extent": [0.3, 0.3, 0.3],
                "support": None,
                "relation": None,
            }
            for k, lab in enumerate(["sink", "plate", "fork", "towel"])
        ],  # fmt: skip
        "primitive_to_object": [[k, k] for k in range(4)],
        "missing_object_ids": [],
        "tasks": [
            {
                "id": "t0",
                "text": "wash the dishes",
                "activity": "wash up",
                "room": "kitchen_0",
                "steps": [
                    {
                        "id": "t0.s0",
                        "text": "go to the sink",
                        "target_object_id": 0,
                        "target_label": "sink",
                        "has_twin": False,
                    }
                ],  # fmt: skip
            }
        ],
    }


def base_conceptgraphs() -> dict[str, Any]:
    rng = np.random.default_rng(1)
    return {
        "objects": [
            {
                "clip_ft": rng.normal(size=8).astype(np.float32),
                "pcd_np": rng.uniform(0, 1, (20, 3)) + k,
                "bbox_np": rng.uniform(0, 1, (8, 3)) + k,
                "class_name": [lab],
            }
            for k, lab in enumerate(["chair", "table", "lamp"])
        ],
        "class_names": ["chair", "table", "lamp"],
    }


BASES: dict[str, Callable[[], dict[str, Any]]] = {
    "scene": base_scene,
    "hierarchy": base_hierarchy,
    "scene_graph": base_scene_graph,
    "hib_problem": base_problem,
    "knowledge": base_knowledge,
    "bench_tasks": base_case_tasks,
}


# ----------------------------------------------------------------------------- mutations


def json_paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path to a value inside a JSON document (the root excluded)."""
    out = []
    if isinstance(doc, dict):
        for key, value in doc.items():
            out.append((*prefix, key))
            out.extend(json_paths(value, (*prefix, key)))
    elif isinstance(doc, list):
        for k, value in enumerate(doc):
            out.append((*prefix, k))
            out.extend(json_paths(value, (*prefix, k)))
    return out


def get_at(doc: Any, path: tuple) -> Any:
    for part in path:
        doc = doc[part]
    return doc


def set_at(doc: Any, path: tuple, value: Any) -> None:
    get_at(doc, path[:-1])[path[-1]] = value


def delete_at(doc: Any, path: tuple) -> None:
    holder = get_at(doc, path[:-1])
    del holder[path[-1]]


class Raw:
    """A JSON token written verbatim (NaN, Infinity, a 5000-digit integer)."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return f"Raw({self.text[:20]!r})"


def dump(doc: Any) -> str:
    """JSON text of a document that may hold Raw tokens."""
    tokens: dict[str, str] = {}

    def swap(value):
        if isinstance(value, Raw):
            key = f"@@raw{len(tokens)}@@"
            tokens[key] = value.text
            return key
        if isinstance(value, dict):
            return {k: swap(v) for k, v in value.items()}
        if isinstance(value, list):
            return [swap(v) for v in value]
        return value

    text = json.dumps(swap(doc))
    for key, raw in tokens.items():
        text = text.replace(json.dumps(key), raw)
    return text


NON_FINITE = [Raw("NaN"), Raw("Infinity"), Raw("-Infinity")]
HUGE = [1e300, -1e300, 1e7, -1e7, 2**70, -(2**70), Raw("1" * 400), Raw("1" * 5000)]
NOT_NUMBERS = ["1", "", None, True, [], {}, [1, 2]]
BLANKS = ["", " ", "\t\n", "   \u00a0 "]


def deep(depth: int) -> Raw:
    """`depth` nested arrays, as a raw token (building them as lists would recurse here too)."""
    return Raw("[" * depth + "0" + "]" * depth)


def arbitrary_json() -> st.SearchStrategy:
    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False, allow_infinity=False),
        st.text(max_size=20), st.sampled_from(NON_FINITE + HUGE + BLANKS),
    )  # fmt: skip
    return st.recursive(
        scalars,
        lambda inner: st.one_of(
            st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
        ),
        max_leaves=12,
    )


def _matching(paths: list[tuple], test: Callable[[tuple], bool]) -> list[tuple]:
    return [p for p in paths if test(p)]


def _last(*names: str) -> Callable[[tuple], bool]:
    return lambda p: bool(p) and p[-1] in names


def _under(name: str, index: int | None = None) -> Callable[[tuple], bool]:
    """Elements of a list field `name` (e.g. the 3 numbers of every 'center')."""
    return lambda p: len(p) >= 2 and p[-2] == name and isinstance(p[-1], int)


# (format, label) -> (which paths, the invalid values one of them takes)
INVALID_VALUES: dict[str, list[tuple[str, Callable[[tuple], bool], list[Any]]]] = {
    "scene": [
        ("coordinate", _under("center"), NON_FINITE + HUGE[:4] + NOT_NUMBERS),
        ("extent", _under("extent"), NON_FINITE + HUGE[:4] + [-1, -1e-9] + NOT_NUMBERS),
        ("vector", _last("center", "extent"), [[0, 0], [0, 0, 0, 0], "0 0 0", None, 5, {}]),
        ("id", _last("id"), [2**70, -(2**70), 1.5, "3", None, True, [], Raw("1" * 400)]),
        ("name", _last("name"), BLANKS + [5, None, [], {}]),
        ("encoder", _last("encoder"), ["", "nokind", "a b:c", 5, None, ":x", "x:"]),
        (
            "features",
            _last("features"),
            [
                "/etc/passwd",
                "../features.npy",
                "missing.npy",
                "",
                "  ",
                7,
                None,
                "./../x/../../features.npy",
            ],
        ),  # fmt: skip
        ("primitives", _last("primitives"), [{}, "x", 5, None, [5], [[]], [None]]),
        ("label", _last("label"), [5, [], {}, True]),
        ("format", _last("format"), ["ashita.scene/2", "", None, 1, "ashita.hierarchy/1"]),
    ],
    "hierarchy": [
        ("text", _last("name", "description"), BLANKS + [5, None, [], {}, True]),
        ("id", _last("id"), BLANKS + [5, None, [], {}, True]),
        ("coordinate", _under("center"), NON_FINITE + HUGE[:4] + NOT_NUMBERS),
        ("extent", _under("extent"), NON_FINITE + HUGE[:4] + [-1] + NOT_NUMBERS),
        ("confidence", _last("confidence"), NON_FINITE + [1.5, -0.1, 1e300, "0.5", None, []]),
        ("radius", _last("radius"), NON_FINITE + [-1, 1e300, "1", None]),
        ("role", _last("role"), ["boss", "", 5, [], "TARGET"]),
        (
            "absent",
            _last("absent"),
            [
                5,
                "x",
                [],
                {"nearest": "x"},
                {"similarity": 0.1},
                {"nearest": "x", "similarity": 7},
                {"nearest": 5, "similarity": 0.1},
            ],
        ),  # fmt: skip
        ("grounding", _last("grounding", "target"), [5, "x", [], {}, {"center": [0, 0, 0]}]),
        ("list", _last("tasks", "subtasks", "items"), [{}, "x", 5, [5], [None], [[]]]),
        ("primitives", _last("primitives"), [[2**70], ["a"], [1.5], "x", 5]),
        ("format", _last("format"), ["ashita.hierarchy/2", "", None, 1]),
    ],
    "scene_graph": [
        ("layer", _last("layer"), ["pixels", "", 5, None, "Items"]),
        ("coordinate", _under("center"), NON_FINITE + HUGE[:4] + NOT_NUMBERS),
        ("extent", _under("extent"), NON_FINITE + HUGE[:4] + [-1] + NOT_NUMBERS),
        ("confidence", _last("confidence"), NON_FINITE + [1.5, -0.1, "0.5", []]),
        ("edge", _under("edges"), [["p0"], ["p0", "nowhere"], "p0", 5, [5, 6], ["a", "b", "c"]]),
        ("nodes", _last("nodes", "edges"), [{}, "x", 5, [5], [None]]),
        ("id", _last("id"), ["", 5, None, []]),
        ("primitive_id", _last("primitive_id"), [2**70, "0", 1.5, []]),
        ("format", _last("format"), ["ashita.scene_graph/2", "", None, 1]),
    ],
    "hib_problem": [
        (
            "probability",
            lambda p: (
                p[0] in ("relevance", "chain") and isinstance(_safe_get(base_problem(), p), float)
            ),
            NON_FINITE + [-0.5, 2.0, 1e300, "0.5", None, []],
        ),  # fmt: skip
        (
            "row",
            lambda p: len(p) == 2 and p[0] == "relevance",
            [[0.5], [0.5, 0.5, 0.5], [], "x", [0.7, 0.7]],
        ),
        ("beta", _last("beta"), NON_FINITE + [-1, 1e308, 1e7, "high", None, [], True]),
        ("iters", _last("max_iters"), [0, -1, 2**70, 2.5, "5", None, True]),
        ("chain", _last("chain"), [{}, "x", 5, [[[0.5, 0.5]]], [[]], [5]]),
        ("relevance", _last("relevance"), [[], {}, "x", 5, [[]], [[1.0]] * 0, [["a", "b"]]]),
    ],
    "knowledge": [
        ("text", _last("name", "description"), BLANKS + [5, None, []]),
        ("items", _last("items"), [{}, [], "x", 5, None, ["nosuchitem"], [""]]),
        (
            "synonyms",
            lambda p: len(p) == 2 and p[0] == "items",
            [5, "x", None, [5], [""], ["fork"]],
        ),
        (
            "weight",
            lambda p: len(p) == 3 and p[0] == "relevance",
            NON_FINITE + [1.5, -0.1, "0.5", None],
        ),
        ("activities", _last("activities"), [[], {}, "x", 5, [5], [{}]]),
        ("subtasks", _last("subtasks"), [[], {}, "x", 5, [5], [{}]]),
        ("format", _last("format"), ["ashita.knowledge/9", "", None, 1]),
    ],
    "bench_tasks": [
        ("coordinate", _under("center"), NON_FINITE + HUGE[:4] + NOT_NUMBERS),
        ("extent", _under("extent"), NON_FINITE + HUGE[:4] + [-1] + NOT_NUMBERS),
        ("target", _last("target_object_id"), [99, -5, 2**70, "0", None, 1.5]),
        ("text", _last("text", "label"), BLANKS + [5, None, []]),
        ("setting", _last("setting"), ["perfect", "", 5, None]),
        ("pair", _under("primitive_to_object"), [[0], [0, 1, 2], "x", 5, [0, "a"], [0, 2**70]]),
        (
            "list",
            _last("objects", "tasks", "steps", "primitive_to_object"),
            [{}, "x", 5, [5], [None]],
        ),
        ("format", _last("format"), ["ashita.bench_tasks/2", "", None, 1]),
    ],
}


def _safe_get(doc: Any, path: tuple) -> Any:
    try:
        return get_at(doc, path)
    except (KeyError, IndexError, TypeError):
        return None


REQUIRED = {
    "scene": ["format", "name", "encoder", "primitives", "features", ("primitives", 0, "id"),
              ("primitives", 1, "center"), ("primitives", 2, "extent")],
    "hierarchy": ["format", "tasks", ("tasks", 0, "id"), ("tasks", 0, "description"),
                  ("tasks", 0, "subtasks", 0, "id"), ("tasks", 0, "subtasks", 0, "items", 0, "name"),
                  ("tasks", 0, "grounding", "confidence")],
    "scene_graph": ["format", "nodes", ("nodes", 1, "layer"), ("nodes", 2, "center"), ("nodes", 0, "id")],
    "hib_problem": ["relevance", "chain", "beta"],
    "knowledge": ["format", "items", "activities", ("activities", 0, "name"),
                  ("activities", 0, "subtasks")],
    "bench_tasks": ["format", "name", "setting", "objects", "tasks", "primitive_to_object",
                    ("objects", 0, "center"), ("tasks", 0, "steps", 0, "target_object_id")],
}  # fmt: skip


@st.composite
def invalid_document(draw, fmt: str) -> tuple[str, str]:
    """(label, JSON text) of a document of `fmt` that breaks the format by construction."""
    doc = BASES[fmt]()
    how = draw(st.sampled_from(["value", "value", "value", "remove", "truncate", "deep", "extra"]))
    if how == "remove":
        path = draw(st.sampled_from(REQUIRED[fmt]))
        path = (path,) if isinstance(path, str) else path
        delete_at(doc, path)
        return f"remove {'/'.join(map(str, path))}", dump(doc)
    if how == "truncate":
        text = dump(doc)
        cut = draw(st.integers(0, len(text) - 1))
        return "truncated", text[:cut]
    if how == "deep":
        paths = json_paths(doc)
        path = draw(st.sampled_from(paths))
        depth = draw(st.sampled_from([70, 500, 5000, 100_000]))
        set_at(doc, path, deep(depth))
        return f"deep {depth}", dump(doc)
    if how == "extra" and fmt == "hib_problem":
        doc[draw(st.sampled_from(["betta", "Beta", "x", ""]))] = 1
        return "unknown key", dump(doc)
    if how == "extra" and fmt == "hierarchy":
        doc["tasks"].append(copy.deepcopy(doc["tasks"][0]))  # duplicate ids
        return "duplicate ids", dump(doc)
    if how == "extra" and fmt == "scene":
        doc["primitives"][1]["id"] = doc["primitives"][0]["id"]
        return "duplicate ids", dump(doc)
    label, test, values = draw(st.sampled_from(INVALID_VALUES[fmt]))
    paths = _matching(json_paths(doc), test)
    if not paths:
        return f"remove {REQUIRED[fmt][0]}", dump(
            {k: v for k, v in doc.items() if k != REQUIRED[fmt][0]}
        )
    path = draw(st.sampled_from(paths))
    value = draw(st.sampled_from(values))
    set_at(doc, path, copy.deepcopy(value))
    return f"{label}={value!r:.30}", dump(doc)


@st.composite
def arbitrary_document(draw, fmt: str) -> tuple[str, str]:
    """(label, text) of a document of `fmt` with one arbitrary change (maybe still valid)."""
    doc = BASES[fmt]()
    how = draw(st.sampled_from(["value", "value", "key", "bytes"]))
    if how == "bytes":
        data = draw(st.binary(max_size=200))
        return "bytes", data.decode("latin-1")
    paths = json_paths(doc)
    if how == "key":
        holder = draw(
            st.sampled_from([()] + [p for p in paths if isinstance(get_at(doc, p), dict)])
        )
        get_at(doc, holder)[draw(st.text(max_size=10))] = draw(arbitrary_json())
        return "extra key", dump(doc)
    path = draw(st.sampled_from(paths))
    set_at(doc, path, draw(arbitrary_json()))
    return f"set {'/'.join(map(str, path))}", dump(doc)


# ----------------------------------------------------------------------------- loaders


def _scene_dir(root: Path, scene_text: str | None = None, features: bytes | None = None) -> Path:
    scene = root / "scene"
    scene.mkdir(exist_ok=True)
    (scene / "scene.json").write_text(dump(base_scene()) if scene_text is None else scene_text)
    if features is None:
        buffer = io.BytesIO()
        np.save(buffer, base_features())
        features = buffer.getvalue()
    (scene / "features.npy").write_bytes(features)
    (root / "features.npy").write_bytes(features)  # outside the folder: must never be read
    return scene


def load_document(fmt: str, text: str, root: Path) -> Any:
    """Load `text` as a file of `fmt` with ashita's own loader."""
    if fmt == "scene":
        from ashita.data import load_scene

        return load_scene(_scene_dir(root, text))
    if fmt == "bench_tasks":
        from ashita.eval.cases import load_case

        scene = _scene_dir(root)
        (scene / "tasks.json").write_text(text)
        return load_case(scene)
    path = root / f"{fmt}.json"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    if fmt == "hierarchy":
        from ashita.data import load_hierarchy

        return load_hierarchy(path)
    if fmt == "scene_graph":
        from ashita.data import load_scene_graph

        return load_scene_graph(path)
    if fmt == "hib_problem":
        from ashita.cli.hib import load_problem

        return load_problem(path)
    if fmt == "knowledge":
        from ashita.backends.llm.knowledge import _load

        return _load.__wrapped__(str(path))
    raise KeyError(fmt)


def check_loader(fmt: str, label: str, text: str, invalid: bool, stats: Stats = STATS) -> None:
    target = f"{fmt} loader"
    stats.inputs[target] += 1
    with tempfile.TemporaryDirectory() as tmp:
        if not accepted(target, label, lambda: load_document(fmt, text, Path(tmp)), stats):
            return
    if invalid:
        stats.fail(target, f"accepted invalid input ({label})")
    else:
        stats.outcomes[(target, "accepted")] += 1


# features.npy and ConceptGraphs maps: binary inputs


@st.composite
def invalid_features(draw) -> tuple[str, bytes]:
    base = base_features()
    how = draw(st.sampled_from(["empty", "truncate", "bytes", "dtype", "rows", "nan", "zero", "3d",
                                "object", "huge-header", "text"]))  # fmt: skip
    buffer = io.BytesIO()
    if how == "empty":
        return how, b""
    if how == "bytes":
        return how, b"\x93NUMPY" + draw(st.binary(max_size=100))
    if how == "text":
        return how, b"0.1 0.2 0.3\n"
    if how == "huge-header":
        rows = draw(st.sampled_from([4, 10**6, 10**12]))
        dim = draw(st.sampled_from([10**5 + 1, 10**9, 8]))
        header = f"{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {dim}), }}"
        header = header.encode() + b" " * (118 - len(header)) + b"\n"
        if rows == 4 and dim == 8:
            rows = 5  # make it claim more rows than the scene has
            header = header.replace(b"(4,", b"(5,")
        return how, b"\x93NUMPY\x01\x00v\x00" + header + b"\0" * 16
    array: Any = base
    if how == "truncate":
        np.save(buffer, base)
        data = buffer.getvalue()
        return how, data[: draw(st.integers(0, len(data) - 1))]
    if how == "dtype":
        array = base.astype(draw(st.sampled_from([np.float64, np.float16, np.int32, np.int64])))
    elif how == "rows":
        array = np.concatenate([base, base])[: draw(st.sampled_from([0, 3, 5, 8]))]
    elif how == "nan":
        array = base.copy()
        array[draw(st.integers(0, 3)), draw(st.integers(0, 7))] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf])
        )
    elif how == "zero":
        array = base.copy()
        array[draw(st.integers(0, 3))] = 0
    elif how == "3d":
        array = base.reshape(4, 2, 4)
    elif how == "object":
        return how, _npy_object()
    np.save(buffer, array, allow_pickle=False)
    return how, buffer.getvalue()


def _npy_object() -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.array([{"a": 1}] * 4, dtype=object), allow_pickle=True)
    return buffer.getvalue()


def check_features(label: str, data: bytes, invalid: bool = True, stats: Stats = STATS) -> None:
    target = "features.npy loader"
    stats.inputs[target] += 1
    from ashita.data import load_scene

    with tempfile.TemporaryDirectory() as tmp:
        scene = _scene_dir(Path(tmp), None, data)
        if not accepted(target, label, lambda: load_scene(scene), stats):
            return
    if invalid:
        stats.fail(target, f"accepted invalid features ({label})")
    stats.outcomes[(target, "accepted")] += 1


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/ashita-fuzz-pwned",))


@st.composite
def invalid_conceptgraphs(draw) -> tuple[str, bytes]:
    data = base_conceptgraphs()
    how = draw(st.sampled_from(["feature", "points", "objects", "shape", "dims", "evil", "gzip",
                                "bytes", "notdict", "bomb"]))  # fmt: skip
    obj = data["objects"][draw(st.integers(0, 2))]
    if how == "feature":
        obj["clip_ft"] = draw(st.sampled_from(["0.1 0.2", b"\x00\x01", np.array(["a", "b"]),
                                               np.full(8, np.nan), np.zeros(8), None, [],
                                               np.array([1 + 2j, 3j])]))  # fmt: skip
    elif how == "points":
        obj["pcd_np"] = draw(st.sampled_from([np.zeros((5, 2)), "x", np.full((3, 3), np.nan), 5]))
        obj["bbox_np"] = None
    elif how == "objects":
        data["objects"] = draw(st.sampled_from(["x", 5, {"a": 1}, None, [5], [[]]]))
    elif how == "shape":
        obj.pop("pcd_np")
        obj.pop("bbox_np")
    elif how == "dims":
        obj["clip_ft"] = np.ones(draw(st.sampled_from([3, 9, 100])), np.float32)
    elif how == "evil":
        data = draw(st.sampled_from([_Evil(), {"objects": [_Evil()]}, [_Evil()]]))
    elif how == "notdict":
        data = draw(st.sampled_from([5, "x", None, {"no objects": 1}, (1, 2)]))
    raw = pickle.dumps(data, protocol=draw(st.sampled_from([2, 4, 5])))
    if how == "bytes":
        return how, draw(st.binary(max_size=300))
    if how == "bomb":
        return how, gzip.compress(b"\x80\x04" + b"\0" * (4 << 20))
    packed = gzip.compress(raw)
    if how == "gzip":
        return how, packed[: draw(st.integers(0, len(packed) - 1))]
    return how, packed


def check_conceptgraphs(
    label: str, data: bytes, invalid: bool = True, stats: Stats = STATS
) -> None:
    import ashita.adapters.conceptgraphs as cg
    from ashita.adapters import ImportConfig, SourceFormat, to_primitives

    target = "conceptgraphs loader"
    stats.inputs[target] += 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "map.pkl.gz"
        path.write_bytes(data)
        config = ImportConfig(SourceFormat.CONCEPTGRAPHS, str(path), encoder="open_clip:X/Y")
        limit = cg.MAX_MAP_BYTES
        cg.MAX_MAP_BYTES = 1 << 20  # the bomb case: a small cap, so the run stays fast
        try:
            ok = accepted(
                target,
                label,
                lambda: to_primitives(cg.read_conceptgraphs_map(path), config),
                stats,
            )
        finally:
            cg.MAX_MAP_BYTES = limit
    if Path("/tmp/ashita-fuzz-pwned").exists():  # checked whether the map was refused or not
        stats.fail(target, "a pickle ran code")
    if ok and invalid:
        stats.fail(target, f"accepted an invalid map ({label})")


# ----------------------------------------------------------------------------- command line

# under a regular file: it cannot be created, not even by root
MISSING = "/dev/null/ashita-fuzz"
BAD_FLOATS = ["nan", "inf", "-inf", "1e400", "x", ""]
# command -> option -> (valid values, invalid values); values are argv strings
METHOD_OPTIONS: dict[str, tuple[list[str], list[str]]] = {
    "--iterations": (["1", "2"], ["0", "-1", "1001", "2.5", "x", str(2**70)]),
    "--beta": (["0", "10", "100.5"], [*BAD_FLOATS, "-1", "1e7", "1e308"]),
    "--similarity-threshold": (["-1", "0.5", "1", "-1e300"], ["nan", "1.5", "inf", "x"]),
    "--temperature": (["0.1", "1"], [*BAD_FLOATS, "0", "-0.1", "1e-300", "1e9"]),
    "--item-threshold": (["0", "0.8", "1"], [*BAD_FLOATS, "-0.1", "1.1"]),
    "--task-threshold": (["0", "0.8", "1"], [*BAD_FLOATS, "-0.1", "1.1"]),
    "--llm-timeout": (["1", "60"], [*BAD_FLOATS, "0", "-1", "1e9"]),
    "--encoder": (
        [ENCODER],
        ["nope:x", "", "x", "wordllama:bad", ":", "a b:c", "wordllama:x_\x1b"],
    ),
    "--grounding": (["context", "paper"], ["both", ""]),
    "--scene.context.sigma": (["1", "0.5"], [*BAD_FLOATS, "0", "-1"]),
    "--scene.context.global-candidates": (["0", "3"], ["-1", "x", "2.5"]),
    "--scene.bottom-up.hib.min-iters": (["10"], ["0", "-1", "x", str(2**70)]),
    "--scene.bottom-up.hib.tol": (["1e-8"], [*BAD_FLOATS, "-1"]),
    "--refine.max-suggestions": (["8"], ["-1", "x"]),
    "--absence.margin": (["0.05"], BAD_FLOATS),
    "--offline.merge-ratio": (["0.9"], BAD_FLOATS),
    "--models.llm-timeout": (["30"], [*BAD_FLOATS, "0", "-5"]),
    "--preset": (["ashita"], ["nope", ""]),
    "--config": ([], ["/nonexistent/config.json", "/dev/null", "/etc"]),
    "--solver": (["hib", "recursive-ib"], ["ib", ""]),
}
# flags that set the same setting
ALIASES = [{"--llm-timeout", "--models.llm-timeout"}, {"--encoder", "--models.encoder"}]
COMMAND_OPTIONS: dict[str, dict[str, tuple[list[str], list[str]]]] = {
    "run": {**METHOD_OPTIONS, "--task": (["clean the sink", "\x1b[2Jx"], ["", "   ", "\t"])},
    "ground": METHOD_OPTIONS,
    "demo": {**METHOD_OPTIONS, "--task": (["x"], ["", "  "])},
    "hib": {
        "--beta": (["0", "5"], [*BAD_FLOATS, "-1", "1e7"]),
        "--kl": (["paper", "textbook"], ["x"]),
    },
    "bench": {
        "--seed": (["0", "7"], ["-1", str(2**32), "x", "1.5"]),
        "--workers": (["1"], ["0", "-3", "5000", "x"]),
        "--modes": (["grounding"], ["both", "", ",", "grounding,x"]),
        "--methods": (["nearest-embedding"], ["nope", ",", "nope,nearest-embedding"]),
        "--tasks-per-case": (["1", "2"], ["0", "-1", "x", "1.5"]),
        "--encoder": ([ENCODER], ["nope:x", "", "x:"]),
        "--executor": (["local"], ["spark"]),
    },
    "render": {
        "--spacing": (["2.5", "1"], [*BAD_FLOATS, "0", "-1", "0.01", "1e9"]),
        "--width": (["160"], ["0", "7", "641", "x", "-160"]),
        "--height": (["120"], ["0", "481", "x"]),
        "--spin-frames": (["16"], ["0", "-1", "361", "x"]),
        "--up-spin-frames": (["0", "8"], ["-1", "361", "x"]),
        "--drift": (["0", "0.01"], [*BAD_FLOATS, "-1", "11"]),
    },
    "view": {
        "--arrange": (["tree", "centres"], ["spiral", ""]),
        "--port": (["8080", "0"], ["-1", "65536", "x", str(2**70)]),
        "--host": (["127.0.0.1"], ["", " ", "a b", "a/b"]),
    },
    "import": {
        "--encoder": (["open_clip:ViT-B-32/openai"], ["nope:x", "", "x", "a b:c"]),
        "--name": (["room"], ["", "   "]),
        "--up-axis": (["z", "y"], ["x", ""]),
        "--layer": ([], ["OBJECTS"]),  # only for spark-dsg: with conceptgraphs it is an error
    },
}


@st.composite
def command_line(draw) -> tuple[list[str], bool]:
    """(argv, invalid): a command with options; the inputs it names do not exist, so a valid
    command line still ends with a one-line error (no command does real work)."""
    command = draw(st.sampled_from(sorted(COMMAND_OPTIONS)))
    options = COMMAND_OPTIONS[command]
    missing = MISSING
    positional = {
        "run": [missing, "--out", f"{missing}/o"],
        "ground": [missing, f"{missing}/h.json", "--out", f"{missing}/o"],
        "demo": ["--out", f"{missing}/o"],
        "hib": [f"{missing}/p.json"],
        "bench": ["--out", f"{missing}/o"],
        "render": [missing, "--out", f"{missing}/o"],
        "view": [missing, "--serve"],
        "import": ["conceptgraphs", f"{missing}/map.pkl.gz", "--out", f"{missing}/o"],
    }[command]
    if command == "run" and not draw(st.booleans()):
        positional = [*positional, "--task", "x"]
    chosen = draw(st.lists(st.sampled_from(sorted(options)), min_size=0, max_size=4, unique=True))
    for group in ALIASES:  # two spellings of one setting: the last one given wins, keep one
        chosen = [c for c in chosen if c not in group or c == next(x for x in chosen if x in group)]
    argv = [command, *positional]
    invalid = False
    for name in chosen:
        valid_values, invalid_values = options[name]
        bad = not valid_values or draw(st.booleans())
        value = draw(st.sampled_from(invalid_values if bad else valid_values))
        invalid = invalid or bad
        argv += [name, value]
    if command == "run" and "--task" not in argv:
        invalid = True  # argparse: --task is required
    if command in ("demo", "bench") and not invalid:
        # a valid demo or bench does real work (minutes): make it invalid on purpose
        name = draw(st.sampled_from(sorted(options)))
        argv += [name, draw(st.sampled_from(options[name][1]))]
        invalid = True
    return argv, invalid


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `ashita ARGV`, in this process; SystemExit is an exit."""
    from ashita.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: usage errors (2), --help (0)
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


def check_command(argv: list[str], invalid: bool, stats: Stats = STATS, target: str = "") -> None:
    target = target or f"cli {argv[0]}"
    stats.inputs[target] += 1
    try:
        with time_limit():
            code, out, err = run_main(argv)
    except Hang:
        stats.fail(target, f"hang on {argv!r}")
        return
    except Exception as exc:
        stats.fail(target, f"traceback {type(exc).__name__}: {exc!s:.200} on {argv!r}")
        return
    if code == 70 or "internal error" in err or "Traceback" in err:
        stats.fail(target, f"internal error on {argv!r}: {err.strip()[:300]}")
        return
    if "\x1b" in out + err:
        stats.fail(target, f"raw escape character printed for {argv!r}")
    if invalid and code == 0:
        stats.fail(target, f"exit 0 on invalid input {argv!r}")
        return
    if invalid and MISSING in err and not target.endswith("file"):
        # the inputs named do not exist: an invalid option must be reported before they are read
        stats.fail(
            target,
            f"an invalid option was not checked before reading inputs: {argv!r}: {err.strip()[:200]}",
        )
        return
    if code == 2 and not err.startswith("usage:"):
        lines = [line for line in err.splitlines() if line.strip()]
        if len(lines) != 1 or not lines[0].startswith("ashita: error: "):
            stats.fail(target, f"not one error line for {argv!r}: {err[:300]!r}")
            return
    stats.outcomes[(target, f"exit {code}")] += 1


def check_file_command(fmt: str, label: str, text: str, stats: Stats = STATS) -> None:
    """An invalid file of `fmt` given to the command that reads it: non-zero, one line."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        out = str(root / "out")
        if fmt == "scene":
            scene = _scene_dir(root, text)
            hierarchy = root / "h.json"
            hierarchy.write_text(dump(base_hierarchy()))
            argv = ["ground", str(scene), str(hierarchy), "--out", out, "--quiet"]
        elif fmt == "hierarchy":
            scene = _scene_dir(root)
            hierarchy = root / "h.json"
            hierarchy.write_text(text, encoding="utf-8", errors="surrogateescape")
            argv = ["ground", str(scene), str(hierarchy), "--out", out, "--quiet"]
        elif fmt == "scene_graph":
            folder = root / "run"
            folder.mkdir()
            (folder / "scene_graph.json").write_text(
                text, encoding="utf-8", errors="surrogateescape"
            )
            argv = ["view", str(folder)]
        elif fmt == "hib_problem":
            problem = root / "p.json"
            problem.write_text(text, encoding="utf-8", errors="surrogateescape")
            argv = ["hib", str(problem)]
        else:
            return
        check_command(argv, True, stats, target=f"cli {argv[0]} with a bad {fmt}")
