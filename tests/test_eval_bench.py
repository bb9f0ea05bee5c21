"""Benchmark runner, cache/resume, executors and reports on one small case with the offline LLM."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from ashita.backends.embedding import make_encoder
from ashita.cli.main import main
from ashita.errors import AshitaError
from ashita.eval.cases import BenchmarkCase, build_house_cases
from ashita.eval.methods import (
    METHODS,
    Method,
    PipelineMethod,
    get_method,
    register_pipeline_variant,
    select_methods,
)
from ashita.eval.report import markdown, summarise, write_report
from ashita.eval.runner import Executor, ModelSpec, case_digest, make_jobs, run_grid
from ashita.eval.world import HouseConfig, Setting
from ashita.pipeline import Mode, PipelineConfig

TWO_METHODS = ("no-refinement", "nearest-embedding")


@pytest.fixture(scope="module")
def case() -> BenchmarkCase:
    encoder = make_encoder()
    full = build_house_cases(3, HouseConfig(), encoder, "h", n_tasks=3, settings=(Setting.GT,))[0]
    return replace(full, tasks=full.tasks[:2])


@pytest.fixture(scope="module")
def methods():
    return [get_method(name) for name in TWO_METHODS]


@pytest.fixture(scope="module")
def sequential(case, methods, tmp_path_factory):
    cache = tmp_path_factory.mktemp("bench") / "cache"
    return run_grid([case], methods, cache_dir=cache), cache


def _as_json(grid):
    return [
        (c.case, c.method, c.mode.value, c.error, c.hierarchy and c.hierarchy.to_json())
        for c in grid.cells
    ]


def test_registry_has_the_paper_rows_and_is_open():
    for name in (
        "ashita",
        "recursive-ib",
        "no-top-down",
        "no-spatial-update",
        "no-refinement",
        "flat-sg-llm",
        "primitives-llm",
        "nearest-embedding",
    ):
        assert name in METHODS
    assert METHODS["ashita"].config == PipelineConfig().to_json()
    with pytest.raises(AshitaError, match="unknown method 'nope'"):
        select_methods("ashita,nope")
    with pytest.raises(AshitaError, match="already registered"):
        register_pipeline_variant("ashita", PipelineConfig(), "again")
    added = register_pipeline_variant("two-rounds", PipelineConfig(iterations=2), "2 rounds")
    try:
        assert select_methods("two-rounds") == [added]
        assert isinstance(added.predict, PipelineMethod) and added.predict.config.iterations == 2
    finally:
        del METHODS["two-rounds"]


def test_cache_keys_separate_what_differs(case, methods):
    jobs = make_jobs([case], methods, models=ModelSpec())
    assert len({j.key for j in jobs}) == 4
    assert [j.key for j in make_jobs([case], methods)] == [j.key for j in jobs]  # stable
    other_llm = make_jobs([case], methods, models=ModelSpec(llm="openai:some-model"))
    assert not {j.key for j in jobs} & {j.key for j in other_llm}
    variant = Method("no-refinement", "x", PipelineMethod(PipelineConfig(iterations=2)), {"i": 2})
    assert make_jobs([case], [variant])[0].key != jobs[0].key
    assert case_digest(case) != case_digest(replace(case, tasks=case.tasks[:1]))


def test_small_run_produces_both_tables(sequential, case, methods, tmp_path, capsys):
    grid, _ = sequential
    assert grid.computed == 4 and grid.cached == 0
    assert [(c.method, c.mode) for c in grid.cells] == [
        (m, mode) for m in TWO_METHODS for mode in (Mode.GROUNDING, Mode.TASK_ANALYSIS)
    ]
    assert all(c.error is None and c.hierarchy is not None for c in grid.cells)
    assert all(c.seconds > 0 for c in grid.cells)
    report = summarise(grid, [case], methods)
    md = markdown(report)
    assert "## Grounding" in md and "## Hierarchical task analysis" in md
    for name in TWO_METHODS:
        assert f"| gt | {name} |" in md
    written = write_report(report, tmp_path)
    # A pipeline row (no-refinement) adds the reliability diagram of its confidences.
    assert [p.name for p in written] == [
        "results.md",
        "results.json",
        "results.png",
        "reliability.png",
    ]
    assert "strict" in md and "target" in md and "Confidence calibration" in md
    assert (tmp_path / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((tmp_path / "results.json").read_text())
    rows = {(r["setting"], r["method"]): r for r in data["grounding"]}
    steps = sum(len(t.steps) for t in case.tasks)
    assert rows[("gt", "nearest-embedding")]["steps"] == steps
    assert {r["method"] for r in data["task_analysis"]} == set(TWO_METHODS)
    for r in data["task_analysis"]:
        assert r["correct"] + r["missed"] == steps
    assert len(data["per_case"]) == 2


def test_second_run_does_no_work_and_resumes(sequential, case, methods):
    grid, cache = sequential
    calls = []
    counting = [
        replace(m, predict=lambda *a, _p=m.predict: calls.append(1) or _p(*a)) for m in methods
    ]
    again = run_grid([case], counting, cache_dir=cache)
    assert (again.computed, again.cached, len(calls)) == (0, 4, 0)
    assert all(c.cached for c in again.cells)
    assert _as_json(again) == _as_json(grid)
    # An interrupted run: one cell's file is missing, only that cell is computed.
    victim = grid.cells[1]
    (cache / f"{victim.key}.json").unlink()
    resumed = run_grid([case], counting, cache_dir=cache)
    assert (resumed.computed, resumed.cached, len(calls)) == (1, 3, 1)
    assert _as_json(resumed) == _as_json(grid)
    # A damaged cache file is recomputed, not trusted.
    (cache / f"{victim.key}.json").write_text("{not json")
    assert run_grid([case], methods, cache_dir=cache).computed == 1


def test_failing_cells_are_recorded_and_not_cached(case, tmp_path):
    def broken(*_):
        raise AshitaError("no items to ground")

    method = Method("broken", "always fails", broken)
    grid = run_grid([case], [method], [Mode.GROUNDING], cache_dir=tmp_path)
    (cell,) = grid.cells
    assert cell.hierarchy is None and "no items to ground" in cell.error
    assert not list(tmp_path.glob("*.json"))
    report = summarise(grid, [case], [method])
    assert report.rows[0].grounding.correct == 0 and report.rows[0].failures == 1
    assert report.errors[0]["method"] == "broken"


def test_process_pool_equals_sequential(sequential, case, methods):
    grid, _ = sequential
    pooled = run_grid([case], methods, workers=2)
    assert pooled.computed == 4
    assert _as_json(pooled) == _as_json(grid)


@pytest.mark.slow  # starting a local Ray cluster takes 15 s or more
def test_ray_equals_sequential(sequential, case, methods):
    pytest.importorskip("ray", reason="ray is an optional extra (pip install 'ashita[ray]')")
    grid, _ = sequential
    on_ray = run_grid([case], methods, workers=2, executor=Executor.RAY)
    assert _as_json(on_ray) == _as_json(grid)


def test_bench_command_quick_baselines(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["bench", "--quick", "--out", str(out), "--methods", "nearest-embedding,flat-sg-llm"]
    assert main([*args, "--modes", "grounding"]) == 0
    printed = capsys.readouterr().out
    assert "| realistic | flat-sg-llm |" in printed and "task analysis" not in printed.lower()
    for name in ("results.md", "results.json", "results.png", "config.json", "cases/suite.json"):
        assert (out / name).is_file()
    assert len(list((out / "cases").glob("*/tasks.json"))) == 6
    assert main([*args, "--quiet"]) == 0  # resumes: grounding cached, task analysis computed
    data = json.loads((out / "results.json").read_text())
    assert (data["cached"], data["computed"]) == (12, 12)
    assert len(data["task_analysis"]) == 4


def test_bench_houses_sizes_the_suite(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["bench", "--quick", "--houses", "1", "--out", str(out), "--quiet"]
    assert main([*args, "--methods", "nearest-embedding", "--modes", "grounding"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["cases"] == ["house00-gt", "house00-realistic"]  # the suite's first house
    assert main(["bench", "--houses", "0", "--out", str(out)]) == 2
    assert "--houses must be at least 1, got 0" in capsys.readouterr().err
    assert main(["bench", "--houses", "2", "--suite", "relational", "--out", str(out)]) == 2
    assert "--houses sizes the standard suite" in capsys.readouterr().err


def test_bench_command_bad_input(tmp_path, capsys):
    assert main(["bench", "--out", str(tmp_path), "--methods", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["bench", "--out", str(tmp_path), "--workers", "0"]) == 2
    assert main(["bench", "--out", str(tmp_path), "--modes", "both"]) == 2


def test_ray_missing_says_which_extra(case, methods, monkeypatch):
    import sys

    from ashita.errors import BackendError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(BackendError, match=r"pip install 'ashita\[ray\]'"):
        run_grid([case], methods[1:], executor=Executor.RAY)


def test_a_crashing_method_is_recorded_and_the_rest_still_run(case, methods, tmp_path):
    def buggy(*_):
        return {}["missing"]

    crashing = Method("buggy", "raises KeyError", buggy)
    grid = run_grid([case], [crashing, methods[1]], [Mode.GROUNDING], cache_dir=tmp_path)
    bad, good = grid.cells
    assert bad.crashed and bad.error.startswith("KeyError") and "buggy" in bad.traceback
    assert good.error is None and good.hierarchy is not None
    assert len(list(tmp_path.glob("*.json"))) == 1  # only the good cell is cached
