"""The LLM protocol, the query a question sends, and `ask`: the one place answers are parsed and checked.

Every question of the method (initial hierarchy, item scores, new subtasks, ...) is a `Query`: a rendered
prompt, the JSON schema its answer must satisfy and the structured fields the prompt was rendered from.
A backend only turns a query into raw text; `ask` parses that text as JSON, validates it against the
schema (and an optional semantic check), re-asks with the reason on an invalid answer, and tells a
caching backend to store the answer only once it is valid.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Protocol, runtime_checkable

from ashita.errors import BackendError


@functools.cache
def load_prompt(name: str) -> str:
    """Text of `prompts/<name>.txt` shipped with the package (read once per process)."""
    try:
        return (resources.files("ashita.backends.llm") / "prompts" / f"{name}.txt").read_text(
            encoding="utf-8"
        )
    except FileNotFoundError:
        raise BackendError(f"no prompt file prompts/{name}.txt in ashita.backends.llm") from None


DEFAULT_SYSTEM = load_prompt("system").strip()


@dataclass(frozen=True)
class Query:
    """One question to an LLM: what is asked, in words and in structure, and the answer's schema."""

    name: str
    """Which question: "initial_hierarchy", "score_items", "new_subtasks", "items_for_subtask" or
    "ground_objects" (also the json_schema name sent to the server)."""
    prompt: str
    """The rendered user prompt."""
    schema: dict = field(hash=False)
    """JSON schema the parsed answer must satisfy."""
    fields: dict = field(hash=False)
    """The structured arguments the prompt was rendered from (the offline reasoner reads these)."""
    system: str = DEFAULT_SYSTEM
    """System prompt."""


@runtime_checkable
class LLM(Protocol):
    """Turns a query into raw answer text (expected to be JSON)."""

    spec: str

    def answer(self, query: Query) -> str: ...


def llm_layers(llm: Any, limit: int = 16) -> list[Any]:
    """`llm` and the models it wraps, outermost first: wrappers (the answer cache, the guided model)
    hold theirs as `inner`. At most `limit` layers (an object that answers every attribute, such
    as a mock, would otherwise never end)."""
    layers = [llm]
    while len(layers) < limit and hasattr(layers[-1], "inner"):
        layers.append(layers[-1].inner)
    return layers


class LLMAnswerError(BackendError):
    """The LLM kept giving answers that are not valid JSON for the query's schema."""


class InvalidAnswer(Exception):
    """Internal: why one answer was rejected (one line)."""


Check = Callable[[Any], "str | None"]
"""A semantic check on a schema-valid answer: None if fine, else a one-line reason."""

_FENCE = re.compile(r"^\s*```[A-Za-z0-9_-]*\s*\n?(.*?)\n?\s*```\s*$", re.DOTALL)


def parse_answer(text: str) -> Any:
    """Parse answer text as JSON, tolerating a ```json fence and prose around one JSON value."""
    if not isinstance(text, str) or not text.strip():
        raise InvalidAnswer("the answer is empty")
    body = text.strip()
    fenced = _FENCE.match(body)
    if fenced:
        body = fenced.group(1).strip()
    try:
        return json.loads(body)
    except json.JSONDecodeError as exc:
        first_error = exc
    # Some models wrap the JSON in a sentence; take the first complete JSON value in the text.
    decoder = json.JSONDecoder()
    for match in re.finditer(r"[\[{]", body):
        try:
            value, _ = decoder.raw_decode(body, match.start())
        except json.JSONDecodeError:
            continue
        return value
    raise InvalidAnswer(f"not valid JSON ({first_error.msg} at char {first_error.pos})")


def validate_answer(value: Any, schema: dict, check: Check | None = None) -> None:
    """Raise InvalidAnswer with a one-line reason unless `value` satisfies the schema and the check."""
    import jsonschema

    validator_cls = jsonschema.validators.validator_for(schema)
    errors = sorted(validator_cls(schema).iter_errors(value), key=lambda e: list(e.absolute_path))
    if errors:
        error = jsonschema.exceptions.best_match(errors)
        where = "/".join(str(p) for p in error.absolute_path) or "top level"
        raise InvalidAnswer(f"schema violation at {where}: {_one_line(error.message)}")
    if check is not None:
        reason = check(value)
        if reason:
            raise InvalidAnswer(_one_line(reason))


def ask(llm: LLM, query: Query, *, retries: int = 2, check: Check | None = None) -> Any:
    """Ask `llm` the query and return the parsed, validated answer.

    An invalid answer (not JSON, schema violation, failed `check`) is re-asked up to `retries` times
    with the reason appended to the prompt; a caching backend forgets it and stores only the final valid
    answer, under the original query. After the last try: LLMAnswerError naming the question and reason,
    unless `llm` has a `fallback` LLM: then the question goes to it (and `llm.note_fallback(query,
    reason, tries)` records the switch).
    """
    if retries < 0:
        raise ValueError("retries must be >= 0")
    attempt_query = query
    reason = ""
    for _ in range(retries + 1):
        text = llm.answer(attempt_query)
        try:
            value = parse_answer(text)
            validate_answer(value, query.schema, check)
        except InvalidAnswer as exc:
            reason = str(exc)
            forget = getattr(llm, "forget", None)
            if callable(forget):
                forget(attempt_query)
            attempt_query = _with_feedback(query, text, reason)
            continue
        remember = getattr(llm, "remember", None)
        if callable(remember):
            remember(query, text)
        return value
    fallback = getattr(llm, "fallback", None)
    if fallback is not None:
        # A backend with a fallback (a small local model) hands this one question over, and says so.
        note = getattr(llm, "note_fallback", None)
        if callable(note):
            note(query, reason, retries + 1)
        return ask(fallback, query, retries=retries, check=check)
    raise LLMAnswerError(
        f"{llm.spec} gave no valid answer to '{query.name}' in {retries + 1} tries; last: {reason}"
    )


def _with_feedback(query: Query, answer: str, reason: str) -> Query:
    shown = _one_line(answer if isinstance(answer, str) else repr(answer))
    if len(shown) > 2000:
        shown = shown[:2000] + " ..."
    feedback = load_prompt("retry").format(reason=reason, answer=shown)
    return Query(
        name=query.name,
        prompt=f"{query.prompt.rstrip()}\n\n{feedback.strip()}\n",
        schema=query.schema,
        fields=query.fields,
        system=query.system,
    )


def _one_line(text: str, limit: int = 300) -> str:
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."
