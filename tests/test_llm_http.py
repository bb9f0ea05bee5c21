"""The OpenAI-compatible backend against a real chat-completions HTTP server on 127.0.0.1."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from ashita.backends.llm import AnswerCache, LLMAnswerError, ask, make_llm
from ashita.backends.llm.questions import build_query, score_items
from ashita.errors import BackendError

pytest.importorskip("openai")

GOOD = json.dumps({"scores": {"plate": 0.9, "toothbrush": 0.05}})


class ChatServer:
    """Scripted chat-completions server: each request takes the next step, then `default`."""

    def __init__(self):
        self.steps: list[tuple] = []
        self.default: tuple = ("status", 500)
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.stop = threading.Event()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server naming
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                owner.requests.append(body)
                owner.headers.append({k.lower(): v for k, v in self.headers.items()})
                step = owner.steps.pop(0) if owner.steps else owner.default
                try:
                    owner.respond(self, self.path, body, step)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(
            target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def respond(self, handler, path, body, step):
        kind = step[0]
        if path != "/v1/chat/completions":
            return self._send(handler, 404, {"error": {"message": f"no route {path}"}})
        if kind == "sleep":
            self.stop.wait(step[1])
            kind, step = "json", ("json", step[2])
        if kind == "status":
            message = step[2] if len(step) > 2 else f"scripted {step[1]}"
            return self._send(handler, step[1], {"error": {"message": message, "type": "test"}})
        if kind == "reject_field":
            if step[1] in body:
                message = f"Unsupported parameter: '{step[1]}' is not supported with this model"
                return self._send(handler, 400, {"error": {"message": message}})
            kind, step = "json", ("json", step[2])
        completion = {
            "id": f"chatcmpl-{len(self.requests)}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": body.get("model", "test-model"),
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": step[1]},
                    "finish_reason": "stop",
                }
            ],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
        }
        return self._send(handler, 200, completion)

    @staticmethod
    def _send(handler, status, payload):
        data = json.dumps(payload).encode()
        handler.send_response(status)
        handler.send_header("Content-Type", "application/json")
        handler.send_header("Content-Length", str(len(data)))
        handler.end_headers()
        handler.wfile.write(data)


@pytest.fixture()
def server():
    chat = ChatServer()
    chat.thread.start()
    yield chat
    chat.stop.set()
    chat.server.shutdown()
    chat.server.server_close()


@pytest.fixture(autouse=True)
def no_key(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)


def _llm(server, **kwargs):
    options = {"timeout_s": 5.0, "max_retries": 2, "backoff_s": 0.01}
    options.update(kwargs)
    return make_llm("openai:test-model", base_url=server.url, **options)


def _query():
    return build_query("score_items", {"items": ["plate", "toothbrush"], "action": "set the table"})


def test_good_answer_and_request_carries_schema(server):
    server.steps = [("json", GOOD)]
    query = _query()
    assert ask(_llm(server), query) == {"scores": {"plate": 0.9, "toothbrush": 0.05}}
    (request,) = server.requests
    assert request["model"] == "test-model"
    assert [m["role"] for m in request["messages"]] == ["system", "user"]
    assert request["messages"][1]["content"] == query.prompt
    fmt = request["response_format"]
    assert fmt["type"] == "json_schema"
    assert fmt["json_schema"] == {"name": "score_items", "schema": query.schema, "strict": False}
    # A local server with no key gets a placeholder key, not an error.
    assert server.headers[0]["authorization"] == "Bearer not-needed"


def test_malformed_json_then_good_answer(server):
    server.steps = [("json", "Sure! {scores: plate=0.9"), ("json", f"```json\n{GOOD}\n```")]
    value = ask(_llm(server), _query(), retries=2)
    assert value["scores"]["plate"] == 0.9
    assert len(server.requests) == 2
    retry_prompt = server.requests[1]["messages"][1]["content"]
    assert "not valid JSON" in retry_prompt and "Sure! {scores" in retry_prompt


def test_rate_limit_then_success(server):
    server.steps = [("status", 429), ("json", GOOD)]
    assert ask(_llm(server), _query())["scores"]["toothbrush"] == 0.05
    assert len(server.requests) == 2


def test_server_errors_exhaust_transport_retries(server):
    server.default = ("status", 503)
    with pytest.raises(
        BackendError, match=r"no answer to 'score_items' after 3 tries; last: HTTP 503"
    ):
        ask(_llm(server, max_retries=2), _query())
    assert len(server.requests) == 3


def test_client_error_is_not_retried(server):
    server.default = ("status", 401, "invalid api key")
    with pytest.raises(BackendError, match="HTTP 401") as info:
        ask(_llm(server), _query())
    assert "\n" not in str(info.value)
    assert len(server.requests) == 1


def test_unsupported_temperature_is_dropped(server):
    server.default = ("reject_field", "temperature", GOOD)
    llm = _llm(server)
    assert ask(llm, _query())["scores"]["plate"] == 0.9
    assert "temperature" in server.requests[0] and "temperature" not in server.requests[1]
    ask(llm, _query())  # remembered: no second rejected request
    assert len(server.requests) == 3


def test_response_formats_tried_in_turn(server):
    # json_schema rejected, then llama-cpp-python's {"type": "json_object", "schema"} rejected: none.
    server.default = ("reject_field", "response_format", GOOD)
    llm = _llm(server)
    assert ask(llm, _query())["scores"]["plate"] == 0.9
    formats = [r.get("response_format", {}).get("type") for r in server.requests]
    assert formats == ["json_schema", "json_object", None]
    assert server.requests[1]["response_format"]["schema"] == _query().schema
    ask(llm, _query())  # remembered: no rejected request again
    assert len(server.requests) == 4


def test_timeout_is_a_clear_backend_error(server):
    server.default = ("sleep", 3.0, GOOD)
    start = time.monotonic()
    with pytest.raises(BackendError, match=r"timed out after 0.3 s") as info:
        ask(_llm(server, timeout_s=0.3, max_retries=1), _query())
    assert time.monotonic() - start < 2.5
    assert "after 2 tries" in str(info.value)


def test_schema_violation_exhausts_answer_retries(server, tmp_path):
    server.default = ("json", json.dumps({"scores": {"plate": 1.7, "toothbrush": 0.1}}))
    cache_path = tmp_path / "llm.sqlite"
    with pytest.raises(LLMAnswerError, match=r"'score_items' in 3 tries; last: schema violation"):
        ask(_llm(server, cache_path=cache_path), _query(), retries=2)
    assert len(server.requests) == 3
    assert len(AnswerCache(cache_path)) == 0  # an invalid answer is never stored


def test_cache_then_replay_without_server(server, tmp_path):
    cache_path = tmp_path / "llm.sqlite"
    server.steps = [("json", GOOD)]
    first = score_items(
        _llm(server, cache_path=cache_path), ["plate", "toothbrush"], "set the table"
    )
    again = score_items(
        _llm(server, cache_path=cache_path), ["plate", "toothbrush"], "set the table"
    )
    assert first == again == {"plate": 0.9, "toothbrush": 0.05}
    assert len(server.requests) == 1  # the second came from the cache
    server.stop.set()
    server.server.shutdown()
    for spec in ("replay", "replay:openai:test-model"):
        replay = make_llm(spec, cache_path=cache_path)
        assert score_items(replay, ["plate", "toothbrush"], "set the table") == first
    with pytest.raises(BackendError, match=r"no answer to 'score_items' about 'brush teeth'"):
        score_items(make_llm("replay", cache_path=cache_path), ["plate"], "brush teeth")
