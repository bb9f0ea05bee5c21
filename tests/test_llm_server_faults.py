"""Every malformed answer a chat-completions server can give, from a real HTTP server on 127.0.0.1.

Each fault is retried (transport faults with backoff, invalid answers with feedback through `ask`) and,
when it persists, ends in one line naming the backend and the fault, through the CLI too: never a
traceback from inside the HTTP client.
"""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from ashita.backends.llm import LLMAnswerError, ask, make_llm
from ashita.backends.llm.openai_compat import HTTPConfig, MalformedResponse, completion_content
from ashita.backends.llm.questions import build_query
from ashita.errors import AshitaError, BackendError

pytest.importorskip("openai")

GOOD = json.dumps({"scores": {"plate": 0.9, "toothbrush": 0.05}})


def completion(content, *, choices=True, usage=True) -> dict:
    body = {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "created": 0,
        "model": "test-model",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": content},
                "finish_reason": "stop",
            }
        ]
        if choices
        else [],
    }
    if usage:
        body["usage"] = {"prompt_tokens": 12, "completion_tokens": 7, "total_tokens": 19}
    return body


HTML = b"<html><head><title>502 Bad Gateway</title></head><body><h1>Bad Gateway</h1></body></html>"

# fault name -> (status, content type, body bytes, how the connection ends)
FAULTS = {
    "truncated_json": (200, "application/json", json.dumps(completion(GOOD)).encode()[:57], "ok"),
    "truncated_stream": (200, "application/json", json.dumps(completion(GOOD)).encode(), "short"),
    "html_200": (200, "text/html", HTML, "ok"),
    "html_502": (502, "text/html", HTML, "ok"),
    "empty_body": (200, "application/json", b"", "ok"),
    "json_list": (200, "application/json", b"[1, 2, 3]", "ok"),
    "no_choices": (200, "application/json", json.dumps({"id": "x", "object": "x"}).encode(), "ok"),
    "empty_choices": (
        200,
        "application/json",
        json.dumps(completion(GOOD, choices=False)).encode(),
        "ok",
    ),
    "null_content": (200, "application/json", json.dumps(completion(None)).encode(), "ok"),
    "error_200": (
        200,
        "application/json",
        json.dumps({"error": {"message": "model overloaded"}}).encode(),
        "ok",
    ),
    "status_500": (
        500,
        "application/json",
        json.dumps({"error": {"message": "boom"}}).encode(),
        "ok",
    ),
    "status_503": (503, "text/plain", b"Service Unavailable", "ok"),
    "closed": (0, "", b"", "close"),
    "hang": (0, "", b"", "hang"),
    "stall_body": (200, "application/json", json.dumps(completion(GOOD)).encode(), "stall"),
}


class FaultServer:
    """Answers each request with the next scripted step (a fault name or ("answer", text))."""

    def __init__(self):
        self.steps: list = []
        self.default = "status_500"
        self.requests: list[dict] = []
        self.stop = threading.Event()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def do_POST(self):  # noqa: N802 - http.server naming
                length = int(self.headers.get("Content-Length") or 0)
                owner.requests.append(json.loads(self.rfile.read(length) or b"{}"))
                step = owner.steps.pop(0) if owner.steps else owner.default
                try:
                    owner.respond(self, step)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(
            target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def respond(self, handler, step):
        if isinstance(step, tuple) and step[0] == "answer":
            status, ctype, body, end = (
                200,
                "application/json",
                json.dumps(completion(step[1])).encode(),
                "ok",
            )
        else:
            status, ctype, body, end = FAULTS[step]
        if end == "close":
            handler.close_connection = True
            return  # nothing sent: the client sees the connection closed
        if end == "hang":
            self.stop.wait(10)
            handler.close_connection = True
            return
        handler.send_response(status)
        handler.send_header("Content-Type", ctype)
        declared = len(body) + (400 if end == "short" else 0)
        handler.send_header("Content-Length", str(declared))
        handler.end_headers()
        if end == "stall":
            handler.wfile.write(body[:10])
            handler.wfile.flush()
            self.stop.wait(10)
            return
        if end == "short":
            body = body[: len(body) // 2]
        handler.wfile.write(body)
        handler.wfile.flush()
        if end == "short":
            handler.close_connection = True


@pytest.fixture()
def server():
    fault = FaultServer()
    fault.thread.start()
    yield fault
    fault.stop.set()
    fault.server.shutdown()
    fault.server.server_close()


@pytest.fixture(autouse=True)
def no_key(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)


def _llm(server, **kwargs):
    options = {"timeout_s": 0.5, "max_retries": 2, "backoff_s": 0.01}
    options.update(kwargs)
    return make_llm("openai:test-model", base_url=server.url, **options)


def _query():
    return build_query("score_items", {"items": ["plate", "toothbrush"], "action": "set the table"})


EXPECTED = {
    "truncated_json": "malformed response: the body is not JSON",
    "truncated_stream": "connection failed",
    "html_200": "malformed response: the body is an HTML/XML page, not JSON (text/html)",
    "html_502": "HTTP 502",
    "empty_body": "malformed response: the body is empty",
    "json_list": "malformed response: the body is JSON list, not an object",
    "no_choices": "malformed response: the body has no 'choices' list",
    "empty_choices": "malformed response: 'choices' is empty",
    "null_content": "malformed response: the message content is null (finish_reason 'stop')",
    "error_200": "malformed response: the server answered an error: model overloaded",
    "status_500": "HTTP 500",
    "status_503": "HTTP 503",
    "closed": "connection failed",
    "hang": "timed out after 0.5 s",
    "stall_body": "timed out after 0.5 s",
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_fault_then_good_answer_is_retried(server, fault):
    server.steps = [fault, ("answer", GOOD)]
    value = ask(_llm(server), _query())
    assert value == {"scores": {"plate": 0.9, "toothbrush": 0.05}}
    assert len(server.requests) == 2


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_persistent_fault_is_one_line_backend_error(server, fault):
    server.default = fault
    start = time.monotonic()
    with pytest.raises(BackendError) as info:
        ask(_llm(server, max_retries=1), _query())
    message = str(info.value)
    assert "\n" not in message and len(message) < 400
    assert message.startswith(f"openai:test-model at {server.url}/: no answer to 'score_items'")
    assert "after 2 tries" in message
    assert EXPECTED[fault] in message, message
    assert len(server.requests) == 2
    assert time.monotonic() - start < 5.0


def test_wrong_schema_is_re_asked_then_one_line_answer_error(server):
    wrong = json.dumps({"scores": {"plate": "very"}})
    server.steps = [("answer", wrong), ("answer", "[]"), ("answer", GOOD)]
    assert ask(_llm(server), _query(), retries=2)["scores"]["plate"] == 0.9
    assert "schema violation" in server.requests[1]["messages"][1]["content"]
    server.steps = [("answer", wrong)] * 3
    with pytest.raises(LLMAnswerError) as info:
        ask(_llm(server), _query(), retries=2)
    assert "\n" not in str(info.value)
    assert "'score_items' in 3 tries; last: schema violation" in str(info.value)


@pytest.mark.parametrize(("status", "retried"), [(404, False), (422, False), (408, True)])
def test_client_errors_are_not_retried_but_408_is(server, monkeypatch, status, retried):
    body = b'{"error": {"message": "no"}}'
    monkeypatch.setitem(FAULTS, "client", (status, "application/json", body, "ok"))
    server.steps = ["client", ("answer", GOOD)]
    if retried:
        assert ask(_llm(server), _query())["scores"]["plate"] == 0.9
        assert len(server.requests) == 2
    else:
        with pytest.raises(BackendError, match=f"HTTP {status}"):
            ask(_llm(server), _query())
        assert len(server.requests) == 1


def test_usage_is_counted(server):
    server.steps = [("answer", GOOD)]
    llm = _llm(server)
    ask(llm, _query())
    assert llm.usage.requests == 1
    assert llm.usage.prompt_tokens == 12 and llm.usage.completion_tokens == 7
    assert llm.usage.to_json()["completion_tokens_per_s"] > 0


@pytest.mark.parametrize("timeout", [0, -1, -0.5, float("nan"), float("inf")])
def test_bad_timeout_option_is_one_line_error(timeout):
    with pytest.raises(BackendError, match="timeout must be a positive number") as info:
        make_llm("openai:test-model", base_url="http://127.0.0.1:9/v1", timeout_s=timeout)
    assert "\n" not in str(info.value)
    with pytest.raises(BackendError, match="timeout"):
        make_llm("offline", timeout_s=timeout)
    with pytest.raises(BackendError, match="timeout"):
        HTTPConfig(timeout_s=timeout)


@pytest.mark.parametrize(
    "options", [{"max_retries": -1}, {"backoff_s": -0.1}, {"backoff_s": float("nan")}]
)
def test_bad_retry_options_are_one_line_errors(options):
    with pytest.raises(AshitaError) as info:
        make_llm("openai:test-model", base_url="http://127.0.0.1:9/v1", **options)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("timeout", ["0", "-3"])
def test_cli_rejects_bad_llm_timeout(tmp_path, capsys, timeout):
    from ashita.cli.main import main

    code = main(["demo", "--out", str(tmp_path / "out"), "--llm-timeout", timeout, "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and "timeout must be" in err and "positive" in err


def test_cli_run_against_html_server_is_one_line_error(server, tmp_path, capsys):
    from ashita.cli.main import main

    server.default = "html_200"
    code = main(
        [
            "demo",
            "--out",
            str(tmp_path / "out"),
            "--llm",
            "openai:test-model",
            "--llm-base-url",
            server.url,
            "--llm-timeout",
            "0.5",
            "--llm-cache",
            str(tmp_path / "cache.sqlite"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1, err
    assert "malformed response: the body is an HTML/XML page" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ('{"choices": [{"message": {"content": 5}}]}', "content is int"),
        ('{"choices": [{"text": "hi"}]}', "no 'message' object"),
        ('{"choices": "x"}', "no 'choices' list"),
        ('{"error": "bad"}', "answered an error: bad"),
        ("null", "JSON NoneType"),
    ],
)
def test_completion_content_reasons(body, reason):
    with pytest.raises(MalformedResponse, match=reason):
        completion_content(body)


def test_completion_content_reads_text_and_usage():
    content, usage = completion_content(json.dumps(completion("hi")))
    assert content == "hi" and usage == {"prompt_tokens": 12, "completion_tokens": 7}
