"""JSON Schemas of ashita's file formats (`schemas/*.schema.json`) and the one reporter that checks a
document against them: the first problem, as one line naming the file and the place in it."""

from __future__ import annotations

import functools
import json
import os
from importlib import resources
from typing import Any

from ashita.errors import FormatError

#: Schema name -> file under ashita/data/schemas (and, in the docs, the format it describes).
SCHEMAS = {
    "scene": "scene.schema.json",
    "hierarchy": "hierarchy.schema.json",
    "scene_graph": "scene_graph.schema.json",
    "hib_problem": "hib_problem.schema.json",
    "knowledge": "knowledge.schema.json",
    "bench_tasks": "bench_tasks.schema.json",
}


def schema(name: str) -> dict[str, Any]:
    """The JSON Schema of one format (a fresh copy)."""
    return json.loads(json.dumps(_validator(name).schema))


@functools.cache
def _validator(name: str):
    from jsonschema import Draft202012Validator

    text = (resources.files("ashita.data") / "schemas" / SCHEMAS[name]).read_text(encoding="utf-8")
    document = json.loads(text)
    Draft202012Validator.check_schema(document)
    return Draft202012Validator(document)


def check_document(obj: Any, name: str, path: str | os.PathLike) -> None:
    """Raise a FormatError `path: tasks[0].name must not be empty or blank` for the first place
    where `obj` breaks schema `name`."""
    error = _first_error(_validator(name), obj)
    if error is not None:
        raise FormatError(f"{path}: {_message(error)}")


def _first_error(validator, obj: Any):
    from jsonschema.exceptions import best_match

    try:
        return best_match(validator.iter_errors(obj))
    except RecursionError:  # pragma: no cover - read_json bounds the depth first
        raise FormatError("document nested too deeply") from None


def _where(parts) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


_TYPES = {"array": "a list", "object": "an object", "string": "a string", "number": "a number",
          "integer": "an integer", "null": "null", "boolean": "true or false"}  # fmt: skip


def _message(error) -> str:
    """One line: where in the document, what is wrong; huge offending values are elided."""
    if error.validator in ("oneOf", "anyOf") and error.context:
        deepest = max(error.context, key=lambda e: len(e.absolute_path))
        if len(deepest.absolute_path) > len(error.absolute_path):
            return _message(deepest)
        if error.instance is not None:  # "null or an object": the object's own problem
            specific = [e for e in error.context if e.validator != "type"]
            if specific:
                return _message(specific[0])
    where = _where(error.absolute_path) or "the document"
    kind = error.validator
    if kind == "pattern" and error.validator_value == "\\S":
        return f"{where} must not be empty or blank"
    if kind in ("minimum", "maximum"):
        bound = "at least" if kind == "minimum" else "at most"
        return f"{where} is {_short(error.instance)}, out of range (must be {bound} {error.validator_value:g})"
    if kind == "type":
        expected = error.validator_value
        expected = [expected] if isinstance(expected, str) else expected
        names = " or ".join(_TYPES.get(t, t) for t in expected)
        return f"{where} must be {names}, got {_short(error.instance)}"
    if kind == "const":
        return f"{where} is {_short(error.instance)}, expected {error.validator_value!r}"
    if kind == "enum":
        return f"{where} is {_short(error.instance)}, expected one of {error.validator_value}"
    if kind == "required":
        missing = [key for key in error.validator_value if key not in error.instance]
        return f"{where} lacks {missing[0]!r}" if missing else error.message
    exact = error.schema.get("minItems") == error.schema.get("maxItems")
    if kind in ("minItems", "maxItems") and exact and isinstance(error.instance, list):
        numbers = all(isinstance(v, (int, float)) for v in error.instance)
        return (
            f"{where} must have {error.validator_value} {'numbers' if numbers else 'entries'}, "
            f"got {len(error.instance)}"
        )
    if kind in ("minItems", "maxItems", "minLength", "maxLength"):
        size = len(error.instance)
        return f"{where} has {size} {'entries' if 'Items' in kind else 'characters'} ({kind} {error.validator_value})"
    message = f"{where}: {error.message}"
    return message if len(message) <= 300 else message[:300] + "..."


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
