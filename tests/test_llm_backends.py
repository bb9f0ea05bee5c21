"""Parsing, validation and retries in `ask`; the SQLite answer cache; replay; make_llm specs."""

from __future__ import annotations

import json
import multiprocessing
import sqlite3
import subprocess
import sys
from unittest import mock

import pytest

from ashita.backends.llm import (
    AnswerCache,
    CachedLLM,
    LLMAnswerError,
    Query,
    ReplayLLM,
    ask,
    cache_key,
    make_llm,
    parse_answer,
)
from ashita.backends.llm.base import InvalidAnswer, llm_layers
from ashita.backends.llm.questions import (
    build_query,
    ground_objects,
    new_subtasks,
    score_items,
)
from ashita.errors import BackendError, FormatError


class Scripted:
    """An LLM that gives the scripted answers in turn and records the queries."""

    def __init__(self, *answers: str, spec: str = "scripted:test"):
        self.answers = list(answers)
        self.spec = spec
        self.queries: list[Query] = []

    def answer(self, query: Query) -> str:
        self.queries.append(query)
        return self.answers.pop(0)


SCORES_QUERY = build_query("score_items", {"items": ["plate", "fork"], "action": "set the table"})
GOOD = '{"scores": {"plate": 0.9, "fork": 0.8}}'


# ------------------------------------------------------------------ parsing and ask


@pytest.mark.parametrize(
    "text",
    [
        '{"a": 1}',
        '  ```json\n{"a": 1}\n```  ',
        '```\n{"a": 1}\n```',
        'Here is the answer: {"a": 1} Hope it helps.',
    ],
)
def test_parse_answer_tolerates_fences_and_prose(text):
    assert parse_answer(text) == {"a": 1}


@pytest.mark.parametrize("text", ["", "   ", "no json here", "{'a': 1}", '```json\n{"a":\n```'])
def test_parse_answer_rejects_non_json(text):
    with pytest.raises(InvalidAnswer):
        parse_answer(text)


def test_ask_retries_invalid_answers_with_the_reason():
    llm = Scripted("not json", '{"scores": {"plate": 0.9}}', GOOD)
    assert ask(llm, SCORES_QUERY, retries=2) == {"scores": {"plate": 0.9, "fork": 0.8}}
    assert [q.prompt == SCORES_QUERY.prompt for q in llm.queries] == [True, False, False]
    assert "'fork' is a required property" in llm.queries[2].prompt
    assert all(q.schema == SCORES_QUERY.schema for q in llm.queries)


def test_ask_raises_one_line_error_after_retries():
    llm = Scripted('{"scores": {"plate": 0.9, "fork": 3}}', "nope", "```\n[1,\n2]\n```")
    with pytest.raises(LLMAnswerError) as info:
        ask(llm, SCORES_QUERY, retries=2)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("scripted:test gave no valid answer to 'score_items' in 3 tries")
    assert "schema violation" in message
    assert isinstance(info.value, BackendError)


def test_score_items_needs_exactly_the_asked_items():
    extra = '{"scores": {"plate": 0.9, "fork": 0.2, "cup": 0.5}}'
    llm = Scripted(extra, '{"scores": {"plate": 0.9}}', GOOD)
    assert score_items(llm, ["plate", "fork", "plate"], "set the table") == {
        "plate": 0.9,
        "fork": 0.8,
    }
    assert len(llm.queries) == 3


def test_new_subtasks_rejects_reused_and_foreign_items():
    twice = json.dumps(
        {
            "subtasks": [
                {"description": "a", "items": ["plate"]},
                {"description": "b", "items": ["plate"]},
            ]
        }
    )
    foreign = json.dumps({"subtasks": [{"description": "a", "items": ["spoon"]}]})
    good = json.dumps({"subtasks": [{"description": "lay plates", "items": ["plate", "fork"]}]})
    llm = Scripted(twice, foreign, good)
    steps = new_subtasks(llm, "set the table", ["fold napkins"], ["plate", "fork"])
    assert steps == [{"description": "lay plates", "items": ["plate", "fork"]}]
    assert "used in more than one step" in llm.queries[1].prompt
    assert "1. fold napkins" in llm.queries[0].prompt


def test_ground_objects_ids_must_exist_and_input_is_checked():
    objects = [
        {"id": 4, "label": "sink", "center": [0, 0, 1]},
        {"id": 9, "label": "tap", "center": [0, 0, 1.2]},
    ]
    bad = '{"subtasks": [{"description": "wash", "object_ids": [5]}]}'
    good = '{"subtasks": [{"description": "wash", "object_ids": [4, 9]}]}'
    assert ground_objects(Scripted(bad, good), "wash hands", objects) == [
        {"description": "wash", "object_ids": [4, 9]}
    ]
    with pytest.raises(FormatError, match="ids must be unique"):
        ground_objects(Scripted(), "wash hands", objects + [objects[0]])
    with pytest.raises(FormatError, match=r"objects\[0\]"):
        ground_objects(Scripted(), "wash hands", [{"id": 1, "label": "sink"}])


# ------------------------------------------------------------------------- cache


def test_cache_key_is_stable_and_canonical():
    query = Query(
        name="q",
        prompt="hello",
        schema={"type": "object", "required": ["a"]},
        fields={},
        system="sys",
    )
    reordered = Query(
        name="other",
        prompt="hello",
        schema={"required": ["a"], "type": "object"},
        fields={"x": 1},
        system="sys",
    )
    # Pinned: a changed key function would silently invalidate every recorded cache.
    assert cache_key("openai:gpt-4o-mini", query) == (
        "42b2590ed454f3b51b1f0d78c7a5eac59fe6aae6f1c86143a8742ac68b465f72"
    )
    assert cache_key("openai:gpt-4o-mini", query) == cache_key("openai:gpt-4o-mini", reordered)
    assert cache_key("openai:gpt-4o-mini", query) != cache_key("ollama:llama3.1", query)
    changed = Query(name="q", prompt="hello!", schema=query.schema, fields={}, system="sys")
    assert cache_key("openai:gpt-4o-mini", query) != cache_key("openai:gpt-4o-mini", changed)


def test_cached_llm_stores_only_valid_answers(tmp_path):
    cache = AnswerCache(tmp_path / "c.sqlite")
    inner = Scripted("garbage", GOOD)
    llm = CachedLLM(inner, cache)
    assert ask(llm, SCORES_QUERY)["scores"]["plate"] == 0.9
    assert len(cache) == 1
    assert cache.get("scripted:test", SCORES_QUERY) == GOOD  # stored under the original query
    assert ask(llm, SCORES_QUERY)["scores"]["fork"] == 0.8
    assert len(inner.queries) == 2  # the second ask was served from the cache


def test_llm_layers_lists_the_wrapped_models_outermost_first(tmp_path):
    inner = Scripted(GOOD)
    outer = CachedLLM(
        CachedLLM(inner, AnswerCache(tmp_path / "a.sqlite")), AnswerCache(tmp_path / "b.sqlite")
    )
    assert llm_layers(outer) == [outer, outer.inner, inner]
    assert llm_layers(inner) == [inner]
    # an object that has every attribute (a mock) still gives a finite list
    assert len(llm_layers(mock.Mock())) == 16


def test_invalid_cached_answer_is_forgotten_and_reasked(tmp_path):
    cache = AnswerCache(tmp_path / "c.sqlite")
    cache.put("scripted:test", SCORES_QUERY, '{"scores": {"plate": 0.9}}')  # stale, now invalid
    inner = Scripted(GOOD)
    assert ask(CachedLLM(inner, cache), SCORES_QUERY)["scores"]["fork"] == 0.8
    assert len(inner.queries) == 1
    assert cache.get("scripted:test", SCORES_QUERY) == GOOD


def test_replay_serves_the_cache_and_names_misses(tmp_path):
    path = tmp_path / "c.sqlite"
    ask(make_llm("offline", cache_path=path), SCORES_QUERY)
    replay = make_llm("replay", cache_path=path)
    assert isinstance(replay, ReplayLLM)
    assert ask(replay, SCORES_QUERY)["scores"]["plate"] > 0.8
    other = build_query("items_for_subtask", {"task": "make tea", "subtask": "boil water"})
    with pytest.raises(BackendError, match=r"no answer to 'items_for_subtask' about 'make tea'"):
        ask(replay, other)
    with pytest.raises(BackendError, match=r"no answer from openai:gpt-4o to 'score_items'"):
        ask(make_llm("replay:openai:gpt-4o", cache_path=path), SCORES_QUERY)


def test_replay_refuses_to_guess_between_models(tmp_path):
    cache = AnswerCache(tmp_path / "c.sqlite")
    cache.put("openai:a", SCORES_QUERY, GOOD)
    cache.put("openai:b", SCORES_QUERY, '{"scores": {"plate": 0.1, "fork": 0.1}}')
    with pytest.raises(BackendError, match=r"several models .* replay:SPEC"):
        ReplayLLM(cache).answer(SCORES_QUERY)
    assert ask(ReplayLLM(cache, "openai:b"), SCORES_QUERY)["scores"]["plate"] == 0.1


def test_cache_rejects_foreign_files(tmp_path):
    bogus = tmp_path / "bogus.sqlite"
    bogus.write_text("this is not sqlite" * 100)
    with pytest.raises(BackendError, match="not a usable LLM cache"):
        AnswerCache(bogus)
    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
        db.execute("INSERT INTO meta VALUES ('format', 'something/9')")
    with pytest.raises(BackendError, match="format 'something/9'"):
        AnswerCache(other)


def _writer(path: str, worker: int, count: int, start) -> None:
    cache = AnswerCache(path)
    start.wait()
    for k in range(count):
        # Half the keys are shared between the workers, half are each worker's own.
        shared = build_query("items_for_subtask", {"task": "t", "subtask": f"shared {k}"})
        own = build_query("items_for_subtask", {"task": "t", "subtask": f"w{worker} {k}"})
        cache.put("offline", shared, json.dumps({"items": [f"w{worker}"]}))
        cache.put("offline", own, json.dumps({"items": [f"w{worker}-{k}"]}))
        assert cache.get("offline", own) is not None


def test_two_processes_write_one_cache(tmp_path):
    path = str(tmp_path / "shared.sqlite")
    count = 150
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    start = ctx.Event()
    workers = [ctx.Process(target=_writer, args=(path, w, count, start)) for w in range(2)]
    for proc in workers:
        proc.start()
    start.set()
    for proc in workers:
        proc.join(timeout=60)
    assert [proc.exitcode for proc in workers] == [0, 0]
    cache = AnswerCache(path)
    assert len(cache) == 3 * count
    for k in range(count):
        shared = build_query("items_for_subtask", {"task": "t", "subtask": f"shared {k}"})
        assert json.loads(cache.get("offline", shared))["items"][0] in ("w0", "w1")
        for w in range(2):
            own = build_query("items_for_subtask", {"task": "t", "subtask": f"w{w} {k}"})
            assert json.loads(cache.get("offline", own)) == {"items": [f"w{w}-{k}"]}
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


# --------------------------------------------------------------------- make_llm


def test_make_llm_specs(monkeypatch, tmp_path):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(BackendError, match=r"unknown LLM spec 'gpt4'"):
        make_llm("gpt4")
    with pytest.raises(BackendError, match=r"unknown LLM spec 'openai:'"):
        make_llm("openai:")
    with pytest.raises(BackendError, match="replay LLM needs a cache file"):
        make_llm("replay")
    with pytest.raises(BackendError, match=r"missing.sqlite: no such LLM cache file"):
        make_llm("replay", cache_path=tmp_path / "missing.sqlite")
    with pytest.raises(BackendError, match="set OPENAI_API_KEY"):
        make_llm("openai:gpt-4o-mini")
    pytest.importorskip("openai")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    llm = make_llm("openai:gpt-4o-mini")
    assert llm.spec == "openai:gpt-4o-mini" and "api.openai.com" in llm.base_url
    local = make_llm("ollama:llama3.1", cache_path=tmp_path / "c.sqlite")
    assert isinstance(local, CachedLLM) and local.spec == "ollama:llama3.1"
    assert local.inner.base_url.startswith("http://localhost:11434/v1")
    offline = make_llm("offline", cache_path=tmp_path / "c.sqlite")
    assert offline.spec == "offline" and offline.key_spec.startswith("offline@")


def test_importing_the_package_does_not_import_openai():
    code = (
        "import sys, ashita, ashita.backends.llm, ashita.backends.llm.questions;"
        "bad = [m for m in ('openai', 'torch', 'open_clip') if m in sys.modules];"
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_cache_hits_are_not_written_back_and_bad_specs_leave_no_file(tmp_path, monkeypatch):
    from ashita.backends.llm import make_llm as build
    from ashita.backends.llm.cache import AnswerCache
    from ashita.backends.llm.questions import score_items

    puts = []
    original = AnswerCache.put

    def counting_put(self, spec, query, answer):
        puts.append(query.name)
        return original(self, spec, query, answer)

    monkeypatch.setattr(AnswerCache, "put", counting_put)
    llm = build("offline", cache_path=tmp_path / "c.sqlite")
    for _ in range(3):
        score_items(llm, ["towel", "sink"], "wash your hands")
    assert puts == ["score_items"]  # one miss stored, two hits served without a write
    with pytest.raises(Exception, match="unknown LLM spec"):
        build("bogus:thing", cache_path=tmp_path / "new" / "c.sqlite")
    assert not (tmp_path / "new").exists()
