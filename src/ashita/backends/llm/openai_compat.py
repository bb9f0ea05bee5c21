"""OpenAI-compatible chat completions (OpenAI, vLLM, llama.cpp server, LM Studio, Ollama).

The `openai` client is used with its own retries off; this module retries 408, 409, 429, 5xx, timeouts,
connection errors and malformed responses itself, with exponential backoff, so that the behaviour is
explicit and testable. The response body is read raw and checked here (not by the client): a body that is
not JSON (truncated, an HTML error page), no or empty `choices`, a message without content are retried
and, when they persist, end in a one-line BackendError, never in a traceback from inside the client.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass

from ashita.backends.llm.base import Query
from ashita.backends.llm.llamacpp import Usage
from ashita.errors import BackendError

OLLAMA_BASE_URL = "http://localhost:11434/v1"
PLACEHOLDER_API_KEY = "not-needed"


@dataclass(frozen=True)
class HTTPConfig:
    """Transport settings of an OpenAI-compatible backend."""

    timeout_s: float = 60.0
    """Seconds to wait for one HTTP response."""
    max_retries: int = 3
    """Retries after a 429, a 5xx, a timeout or a connection error (0: one try only)."""
    backoff_s: float = 1.0
    """Wait before the first retry; doubles on each further retry."""
    backoff_max_s: float = 30.0
    """Longest single wait (also caps a server's Retry-After)."""
    temperature: float | None = 0.0
    """Sampling temperature sent with each request (None: the server's default)."""
    max_tokens: int | None = None
    """Answer length limit sent with each request (None: the server's default)."""

    def __post_init__(self) -> None:
        check_transport(self.timeout_s, self.max_retries, self.backoff_s)
        if not (math.isfinite(self.backoff_max_s) and self.backoff_max_s >= 0):
            raise BackendError(f"LLM backoff_max_s must be >= 0, got {self.backoff_max_s}")
        if self.max_tokens is not None and self.max_tokens < 1:
            raise BackendError(f"LLM max_tokens must be at least 1, got {self.max_tokens}")


def check_transport(timeout_s: float, max_retries: int, backoff_s: float) -> None:
    """One-line errors for a request timeout, retry count or backoff that cannot work."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)):
        raise BackendError(f"the LLM timeout must be a number of seconds, got {timeout_s!r}")
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise BackendError(f"the LLM timeout must be a positive number of seconds, got {timeout_s}")
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise BackendError(f"LLM max_retries must be an integer >= 0, got {max_retries!r}")
    if isinstance(backoff_s, bool) or not isinstance(backoff_s, (int, float)):
        raise BackendError(f"LLM backoff must be a number of seconds, got {backoff_s!r}")
    if not (math.isfinite(backoff_s) and backoff_s >= 0):
        raise BackendError(f"LLM backoff must be >= 0 seconds, got {backoff_s}")


class MalformedResponse(Exception):
    """Internal: the server's 200 response is not a usable chat completion (one-line reason)."""


class OpenAICompatibleLLM:
    """Chat-completions backend asking for JSON that follows the query's schema."""

    def __init__(
        self,
        model: str,
        *,
        spec: str | None = None,
        base_url: str | None = None,
        api_key: str | None = None,
        config: HTTPConfig = HTTPConfig(),
    ):
        try:
            import openai
        except ImportError:  # pragma: no cover - core dependency
            raise BackendError(
                "the openai client is not installed: pip install 'openai>=1.30'"
            ) from None
        if not model:
            raise BackendError(
                "an OpenAI-compatible backend needs a model name, e.g. openai:gpt-4o-mini"
            )
        custom_server = base_url is not None or bool(os.environ.get("OPENAI_BASE_URL"))
        key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY")
        if not key:
            if not custom_server:
                raise BackendError(
                    f"{spec or model}: set OPENAI_API_KEY (or give a base URL of a local server)"
                )
            key = PLACEHOLDER_API_KEY  # local servers ignore the key, the client insists on one
        self.model = model
        self.spec = spec or f"openai:{model}"
        self.config = config
        self._openai = openai
        self._client = openai.OpenAI(
            api_key=key, base_url=base_url, timeout=config.timeout_s, max_retries=0
        )
        self.base_url = str(self._client.base_url)
        # Response formats still to try: OpenAI's json_schema, then the {"type": "json_object",
        # "schema": ...} of llama-cpp-python's server (and vLLM, llama.cpp), then none (the prompt
        # states the format); a server that rejects one is sent the next.
        self._formats = ["json_schema", "json_object", None]
        self._temperature = config.temperature  # cleared if the model rejects setting it
        self.usage = Usage()
        """Token counts the server reported and the time its answers took."""

    def answer(self, query: Query) -> str:
        openai = self._openai
        attempts = self.config.max_retries + 1
        reason = ""
        failures = 0
        while failures < attempts:
            try:
                return self._request(query)
            except openai.APIStatusError as exc:
                status = exc.status_code
                if (
                    # llama-cpp-python's server answers a request it cannot validate with a 500.
                    status in (400, 422, 500)
                    and self._formats[0] is not None
                    and "response_format" in str(exc)
                ):
                    self._formats.pop(0)
                    continue
                if status == 400 and self._temperature is not None and "temperature" in str(exc):
                    # Some models accept only their default temperature.
                    self._temperature = None
                    continue
                if status not in (408, 409, 429) and status < 500:
                    raise BackendError(
                        f"{self.spec} at {self.base_url}: HTTP {status} for '{query.name}': "
                        f"{_short(exc)}"
                    ) from None
                reason = f"HTTP {status}"
                retry_after = _retry_after(exc)
            except openai.APITimeoutError:
                reason = f"timed out after {self.config.timeout_s:g} s"
                retry_after = None
            except openai.APIConnectionError as exc:
                reason = f"connection failed ({_short(_root_cause(exc))})"
                retry_after = None
            except MalformedResponse as exc:
                reason = f"malformed response: {exc}"
                retry_after = None
            failures += 1
            if failures < attempts:
                wait = self.config.backoff_s * (2 ** (failures - 1))
                if retry_after is not None:
                    wait = max(wait, retry_after)
                time.sleep(min(wait, self.config.backoff_max_s))
        raise BackendError(
            f"{self.spec} at {self.base_url}: no answer to '{query.name}' after {attempts} tries; "
            f"last: {reason}"
        )

    def _request(self, query: Query) -> str:
        options: dict = {}
        if self._formats[0] == "json_schema":
            options["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": query.name, "schema": query.schema, "strict": False},
            }
        elif self._formats[0] == "json_object":
            options["response_format"] = {"type": "json_object", "schema": query.schema}
        if self._temperature is not None:
            options["temperature"] = self._temperature
        if self.config.max_tokens is not None:
            options["max_tokens"] = self.config.max_tokens
        start = time.perf_counter()
        raw = self._client.chat.completions.with_raw_response.create(
            model=self.model,
            messages=[
                {"role": "system", "content": query.system},
                {"role": "user", "content": query.prompt},
            ],
            **options,
        )
        http = raw.http_response
        content, usage = completion_content(http.text, http.headers.get("content-type", ""))
        self.usage.seconds += time.perf_counter() - start
        self.usage.requests += 1
        self.usage.prompt_tokens += usage.get("prompt_tokens", 0)
        self.usage.completion_tokens += usage.get("completion_tokens", 0)
        return content


def completion_content(body: str, content_type: str = "") -> tuple[str, dict[str, int]]:
    """The answer text and token counts of a chat-completion body; MalformedResponse if it has none."""
    try:
        data = json.loads(body)
    except ValueError as exc:
        what = "empty" if not body.strip() else "not JSON"
        if body.lstrip().startswith("<"):
            what = "an HTML/XML page, not JSON"
        kind = f" ({content_type.split(';')[0].strip()})" if content_type else ""
        detail = (
            ""
            if not body.strip()
            else f"; {exc.__class__.__name__} at char {getattr(exc, 'pos', '?')}"
        )
        raise MalformedResponse(f"the body is {what}{kind}{detail}") from None
    if not isinstance(data, dict):
        raise MalformedResponse(f"the body is JSON {type(data).__name__}, not an object")
    if "choices" not in data and isinstance(data.get("error"), (dict, str)):
        error = data["error"]
        message = error.get("message") if isinstance(error, dict) else error
        raise MalformedResponse(f"the server answered an error: {_short_text(str(message))}")
    choices = data.get("choices")
    if not isinstance(choices, list):
        raise MalformedResponse("the body has no 'choices' list")
    if not choices:
        raise MalformedResponse("'choices' is empty")
    first = choices[0]
    message = first.get("message") if isinstance(first, dict) else None
    if not isinstance(message, dict):
        raise MalformedResponse("the first choice has no 'message' object")
    content = message.get("content")
    if content is None:
        finish = first.get("finish_reason")
        why = f" (finish_reason {finish!r})" if finish else ""
        raise MalformedResponse(f"the message content is null{why}")
    if not isinstance(content, str):
        raise MalformedResponse(f"the message content is {type(content).__name__}, not text")
    usage: dict[str, int] = {}
    raw_usage = data.get("usage")
    if isinstance(raw_usage, dict):
        for key in ("prompt_tokens", "completion_tokens"):
            value = raw_usage.get(key)
            if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
                usage[key] = value
    return content, usage


def _root_cause(exc: BaseException) -> BaseException:
    # The client wraps httpx's error ("Server disconnected without sending a response.").
    cause = exc.__cause__ or exc.__context__
    return cause if cause is not None and str(cause) else exc


def _short_text(text: str, limit: int = 200) -> str:
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def _retry_after(exc: Exception) -> float | None:
    response = getattr(exc, "response", None)
    value = None if response is None else response.headers.get("retry-after")
    try:
        return None if value is None else max(0.0, float(value))
    except ValueError:
        return None


def _short(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
