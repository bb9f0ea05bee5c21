"""The local-model row of `ashita bench` (`ashita-smollm2`): registration, opt-in, skip with a reason,
its own LLM and answer cache, and the cost columns (seconds per task, requests, tokens/s).

Only the last test needs the `[local-llm]` extra (it runs the row on one task) and skips without it.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import pytest

from ashita.backends.embedding import make_encoder
from ashita.backends.llm.llamacpp import Usage
from ashita.backends.llm.offline import OfflineReasoner
from ashita.cli.main import main
from ashita.eval import runner
from ashita.eval.cases import BenchmarkCase, build_house_cases
from ashita.eval.methods import (
    METHODS,
    describe,
    register_method,
    select_methods,
    smollm2_unavailable,
    split_available,
)
from ashita.eval.report import cost_summary, markdown, summarise
from ashita.eval.runner import ModelSpec, make_jobs, run_grid
from ashita.eval.world import HouseConfig, Setting
from ashita.pipeline import Mode

ROW = "ashita-smollm2"


def _missing() -> str:
    return "needs llama-cpp-python: pip install 'ashita[local-llm]'"


@pytest.fixture(scope="module")
def case() -> BenchmarkCase:
    encoder = make_encoder()
    full = build_house_cases(3, HouseConfig(), encoder, "h", n_tasks=3, settings=(Setting.GT,))[0]
    return replace(full, tasks=full.tasks[:1])


@pytest.fixture
def missing_row():
    """A copy of the local row that says its extra is missing, registered for the test."""
    row = register_method(replace(METHODS[ROW], name="local-missing", unavailable=_missing))
    try:
        yield row
    finally:
        del METHODS["local-missing"]


def test_local_row_is_registered_opt_in_with_its_own_llm():
    row = METHODS[ROW]
    assert row.llm == "llamacpp:smollm2" and row.kind == "method" and not row.default
    # the default pipeline, but another cache key than `ashita` (its config names the model)
    assert row.predict == METHODS["ashita"].predict
    assert row.config == {**METHODS["ashita"].config, "llm": "llamacpp:smollm2"}
    assert ROW not in [m.name for m in select_methods(None)]
    assert "ashita" in [m.name for m in select_methods(None)]
    assert [m.name for m in select_methods(f"ashita,{ROW}")] == ["ashita", ROW]
    assert "opt-in" in describe(row) and "llm llamacpp:smollm2" in describe(row)
    assert row.skip_reason() == smollm2_unavailable()


def test_unavailable_row_is_split_off_with_its_reason(missing_row):
    runnable, skipped = split_available([METHODS["ashita"], missing_row])
    assert runnable == [METHODS["ashita"]]
    assert skipped == [(missing_row, _missing())]
    assert "skipped here: needs llama-cpp-python" in describe(missing_row)


def test_own_llm_row_gets_its_model_cache_and_key(case):
    models = ModelSpec(row_llm_cache="/tmp/rows.sqlite")
    jobs = make_jobs([case], [METHODS["ashita"], METHODS[ROW]], (Mode.GROUNDING,), models)
    assert jobs[0].models == models  # the run's offline reasoner, no answer cache
    assert jobs[1].models.llm == "llamacpp:smollm2"
    assert jobs[1].models.llm_cache == "/tmp/rows.sqlite" and jobs[1].models.row_llm_cache is None
    assert jobs[0].key != jobs[1].key
    # the run's --llm does not reach the row; the row's cache falls back to --llm-cache
    other = ModelSpec(llm="openai:m", llm_base_url="http://x/v1", llm_cache="/tmp/a.sqlite")
    row_job = make_jobs([case], [METHODS[ROW]], (Mode.GROUNDING,), other)[0]
    assert (row_job.models.llm, row_job.models.llm_base_url) == ("llamacpp:smollm2", None)
    assert row_job.models.llm_cache == "/tmp/a.sqlite" and row_job.key == jobs[1].key


class CountingLLM:
    """The offline reasoner behind a model-like usage record (as a llama.cpp model keeps one)."""

    spec = "counting"

    def __init__(self) -> None:
        self._reasoner = OfflineReasoner()
        self.usage = Usage()

    def answer(self, query):
        start = time.perf_counter()
        text = self._reasoner.answer(query)
        self.usage.requests += 1
        self.usage.completion_tokens += len(text.split())
        self.usage.generated_tokens += len(text.split())
        self.usage.generation_seconds += 0.5
        self.usage.seconds += time.perf_counter() - start + 0.5
        return text


def test_cells_record_llm_usage_and_the_report_gives_cost_columns(case, monkeypatch, tmp_path):
    spec = ModelSpec(llm="counting")
    counting = CountingLLM()
    monkeypatch.setitem(runner._MODELS, spec, (counting, make_encoder()))
    method = METHODS["ashita"]
    grid = run_grid([case], [method], models=spec, cache_dir=tmp_path / "cache")
    usages = [c.llm_usage for c in grid.cells]
    assert all(u is not None and u["requests"] > 0 for u in usages)
    assert sum(u["requests"] for u in usages) == counting.usage.requests  # per-cell deltas add up
    report = summarise(grid, [case], [method], {"skipped": [], "opt_in_not_run": []})
    cost = cost_summary(report.rows[0])
    assert cost["tasks"] == 1
    assert set(cost["seconds_per_task"]) == {"grounding", "task-analysis"}
    assert cost["seconds_per_task"]["grounding"] == pytest.approx(grid.cells[0].seconds)
    llm = cost["llm"]
    assert llm["requests"] == counting.usage.requests and llm["fallbacks"] == 0
    assert llm["generation_tokens_per_s"] == pytest.approx(
        counting.usage.generated_tokens / counting.usage.generation_seconds, abs=0.01
    )
    md = markdown(report)
    assert "s/task grounding" in md and "gen tokens/s" in md
    assert f"| {llm['requests']} (0 cached) |" in md
    # A cached cell keeps the usage it had when computed.
    again = run_grid([case], [method], models=spec, cache_dir=tmp_path / "cache")
    assert again.cached == 2 and [c.llm_usage for c in again.cells] == usages
    # The offline reasoner keeps no usage: no LLM columns, still seconds per task.
    plain = run_grid([case], [method], (Mode.GROUNDING,))
    offline = cost_summary(summarise(plain, [case], [method]).rows[0])
    assert "llm" not in offline and offline["seconds_per_task"]["grounding"] > 0


def test_bench_skips_an_unavailable_row_with_its_reason(missing_row, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["bench", "--quick", "--out", str(out), "--modes", "grounding", "--tasks-per-case", "1"]
    assert main([*args, "--methods", "nearest-embedding,local-missing", "--quiet"]) == 0
    assert "skipping row local-missing: needs llama-cpp-python" in capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    assert data["skipped"] == [{"method": "local-missing", "reason": _missing()}]
    assert {r["method"] for r in data["grounding"]} == {"nearest-embedding"}
    assert data["tasks_per_case"] == 1
    assert all(r["tasks"] == 3 for r in data["timing"])  # 3 houses x 1 task per setting
    md = (out / "results.md").read_text()
    assert "## Rows skipped" in md and "- local-missing: needs llama-cpp-python" in md
    assert f"Opt-in rows not in this run (name them in --methods): {ROW}" in md
    # Nothing left to run: one line, non-zero exit.
    assert main([*args, "--methods", "local-missing"]) == 2
    err = capsys.readouterr().err
    assert "no row of --methods can run here: local-missing: needs llama-cpp-python" in err
    assert main([*args[:-2], "--tasks-per-case", "0"]) == 2
    assert main(["bench", "--list-methods"]) == 0
    listed = capsys.readouterr().out
    assert f"{ROW} " in listed and "opt-in: name it in --methods" in listed
    assert "local-missing" in listed and "skipped here: needs llama-cpp-python" in listed


@pytest.mark.slow
@pytest.mark.skipif(smollm2_unavailable() is not None, reason=str(smollm2_unavailable()))
def test_local_row_runs_on_one_task(case, tmp_path):
    """The real row: SmolLM2 through llama.cpp on one task, grounding mode (a minute or more)."""
    row = METHODS[ROW]
    models = ModelSpec(row_llm_cache=str(tmp_path / "llm.sqlite"))
    try:
        _run_the_row(case, row, models)
    finally:  # free the model now: the runner keeps it per process
        for spec in [s for s in runner._MODELS if s.llm == row.llm]:
            layer = runner._MODELS.pop(spec)[0]
            while hasattr(layer, "inner"):
                layer = layer.inner
            layer.close()


def _run_the_row(case, row, models):
    grid = run_grid([case], [row], (Mode.GROUNDING,), models=models)
    (cell,) = grid.cells
    assert cell.error is None and cell.hierarchy is not None
    report = summarise(grid, [case], [row])
    llm = cost_summary(report.rows[0])["llm"]
    assert llm["requests"] > 0 and llm["completion_tokens"] > 0
    assert llm["generation_tokens_per_s"] > 0 and llm["prompt_tokens_per_s"] > 0
    assert report.rows[0].grounding is not None and report.rows[0].grounding.steps > 0
    # Its answers went into the rows' answer cache: a fresh run of the cell asks the model nothing.
    again = run_grid([case], [row], (Mode.GROUNDING,), models=models, fresh=True)
    assert again.cells[0].llm_usage is not None
    assert again.cells[0].llm_usage["requests"] == 0 and again.cells[0].llm_usage["cache_hits"] > 0


def test_local_row_is_no_settings_preset():
    from ashita.cli.flags import preset_settings
    from ashita.errors import ConfigError

    with pytest.raises(ConfigError, match="its own LLM: use --llm llamacpp:smollm2"):
        preset_settings(ROW)
    with pytest.raises(ConfigError, match="unknown preset") as info:
        preset_settings("nope")
    assert ROW not in str(info.value) and "ashita-paper" in str(info.value)
