"""The benchmark grid: cases x methods x modes, cached per cell, run sequentially, in a pool or on Ray.

Each (case, method, mode) cell is one job: it builds (once per worker process) the LLM and encoder its
specs name, runs the method and returns the predicted hierarchy with the seconds it took. The parent
writes every finished cell to `CACHE_DIR/<key>.json` (atomically), keyed by a sha256 of the case's
content digest, the method's name and config, the mode, the LLM identity, the encoder and the ashita
version, so an interrupted run resumes where it stopped and a finished one costs nothing to repeat.

Executors give identical results: a job depends only on its inputs (the methods are deterministic and
every worker builds its own models from the same specs), and results are put back in grid order.
A method that fails on a cell is recorded with its error, scored as an empty prediction and not
cached: an `AshitaError` (an LLM answer that stays invalid, a scene with nothing to ground) is a
method failure; any other exception is a crash (a bug), kept with its traceback, and the other
cells still run.

A row with its own LLM (`Method.llm`) runs its cells with that model (`method_models`; its answers
through `ModelSpec.row_llm_cache`), and every cell records what its LLM did (`llm_usage`: model
requests, tokens, seconds in the model, answers served by the answer cache, fallbacks), so a report
can give seconds per task and tokens per second.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

import ashita
from ashita.backends.embedding import DEFAULT_ENCODER, TextEncoder, make_encoder
from ashita.backends.llm import LLM, make_llm
from ashita.backends.llm.base import llm_layers
from ashita.backends.llm.guided import scene_context
from ashita.data import TaskHierarchy
from ashita.data.io import atomic_write_json
from ashita.errors import AshitaError, BackendError
from ashita.eval.cases import BenchmarkCase
from ashita.eval.methods import Method
from ashita.pipeline import Mode

CELL_FORMAT = "ashita.bench_cell/1"
MODES = (Mode.GROUNDING, Mode.TASK_ANALYSIS)


class Executor(str, Enum):
    """Where the cells run."""

    LOCAL = "local"
    """This machine: in-process for one worker, else a spawn-started process pool."""
    RAY = "ray"
    """Ray tasks, on an existing cluster (`ray_address`) or a local one of `workers` CPUs."""


@dataclass(frozen=True)
class ModelSpec:
    """The models every cell uses, by spec."""

    llm: str = "offline"
    """LLM spec (`ashita.backends.llm.make_llm`)."""
    encoder: str = DEFAULT_ENCODER
    """Text encoder spec; also the offline reasoner's encoder."""
    llm_cache: str | None = None
    """SQLite answer cache for the LLM (shared by all workers), None for none."""
    llm_base_url: str | None = None
    """OpenAI-compatible server for `openai:` specs."""
    row_llm_cache: str | None = None
    """SQLite answer cache of rows that bring their own LLM (`Method.llm`); None: `llm_cache`."""


@dataclass(frozen=True)
class Job:
    """One cell of the grid, with everything a worker needs."""

    key: str
    case: BenchmarkCase
    method: Method
    mode: Mode
    models: ModelSpec


@dataclass(frozen=True)
class Cell:
    """The outcome of one (case, method, mode)."""

    case: str
    method: str
    mode: Mode
    key: str
    hierarchy: TaskHierarchy | None
    """The predicted grounded hierarchy, None when the method failed."""
    seconds: float
    """Wall time of the method on this cell (as measured when it was computed)."""
    error: str | None = None
    crashed: bool = False
    """The method raised something other than an AshitaError (a bug); `traceback` says where."""
    traceback: str | None = None
    cached: bool = False
    """Read from the cache rather than computed in this run."""
    llm_usage: dict[str, Any] | None = None
    """What the cell's LLM did while it ran (`usage_delta`); None for an LLM that reports nothing."""


@dataclass(frozen=True)
class GridResult:
    """All cells in grid order (cases, then methods, then modes) and what the run did."""

    cells: tuple[Cell, ...]
    computed: int
    cached: int
    wall_seconds: float

    def cell(self, case: str, method: str, mode: Mode) -> Cell:
        for cell in self.cells:
            if (cell.case, cell.method, cell.mode) == (case, method, mode):
                return cell
        raise KeyError((case, method, mode))


# --------------------------------------------------------------------------------------------------
# Keys


def case_digest(case: BenchmarkCase) -> str:
    """sha256 hex of everything a case holds: its tasks file content and its primitives' arrays."""
    h = hashlib.sha256()
    h.update(json.dumps(case.to_json(), sort_keys=True, separators=(",", ":")).encode("utf-8"))
    prims = case.primitives
    for array, dtype in (
        (prims.ids, np.int64),
        (prims.centers, np.float64),
        (prims.extents, np.float64),
        (prims.features, np.float32),
    ):
        h.update(np.ascontiguousarray(array, dtype=dtype).tobytes())
    h.update(json.dumps([prims.name, prims.encoder, prims.labels]).encode("utf-8"))
    return h.hexdigest()


def llm_identity(models: ModelSpec) -> str:
    """What names the LLM's answers: the offline reasoner's knowledge digest and encoder, else the spec."""
    if models.llm == "offline":
        from ashita.backends.llm.knowledge import load_knowledge
        from ashita.backends.llm.offline import offline_cache_spec

        return offline_cache_spec(load_knowledge().digest, models.encoder)
    # The same model name on another server is another model.
    return models.llm if models.llm_base_url is None else f"{models.llm}@{models.llm_base_url}"


def cell_key(digest: str, method: Method, mode: Mode, models: ModelSpec, llm_id: str) -> str:
    payload = {
        "case": digest,
        "method": method.name,
        "method_config": method.config,
        "mode": mode.value,
        "llm": llm_id,
        "encoder": models.encoder,
        "version": ashita.__version__,
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def method_models(method: Method, models: ModelSpec) -> ModelSpec:
    """The models of `method`'s cells: the run's, or its own LLM (with the rows' answer cache)."""
    if method.llm is None:
        return models
    return replace(
        models,
        llm=method.llm,
        llm_base_url=None,
        llm_cache=models.row_llm_cache or models.llm_cache,
        row_llm_cache=None,
    )


def make_jobs(
    cases: Sequence[BenchmarkCase],
    methods: Sequence[Method],
    modes: Sequence[Mode] = MODES,
    models: ModelSpec = ModelSpec(),
) -> list[Job]:
    """The grid's jobs in grid order."""
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise AshitaError(f"methods named twice in {names}")
    own = {m.name: method_models(m, models) for m in methods}
    llm_ids = {spec: llm_identity(spec) for spec in dict.fromkeys(own.values())}
    jobs = []
    for case in cases:
        digest = case_digest(case)
        for method in methods:
            spec = own[method.name]
            for mode in modes:
                key = cell_key(digest, method, Mode(mode), spec, llm_ids[spec])
                jobs.append(Job(key, case, method, Mode(mode), spec))
    return jobs


# --------------------------------------------------------------------------------------------------
# Workers

_MODELS: dict[ModelSpec, tuple[LLM, TextEncoder]] = {}


def _models(spec: ModelSpec) -> tuple[LLM, TextEncoder]:
    if spec not in _MODELS:
        encoder = make_encoder(spec.encoder)
        llm = make_llm(
            spec.llm,
            base_url=spec.llm_base_url,
            cache_path=spec.llm_cache,
            encoder_spec=spec.encoder,
        )
        _MODELS[spec] = (llm, encoder)
    return _MODELS[spec]


_USAGE_COUNTERS = (
    "requests",
    "prompt_tokens",
    "completion_tokens",
    "seconds",
    "prompt_eval_tokens",
    "prompt_eval_seconds",
    "generated_tokens",
    "generation_seconds",
)


def usage_counters(llm: Any) -> dict[str, float] | None:
    """The running totals of what `llm` did: model usage (a llama.cpp model's `usage`), answers the
    answer cache served and questions handed to the fallback; None for an LLM that keeps none."""
    usage = None
    hits = fallbacks = None
    for layer in llm_layers(llm):
        if fallbacks is None and isinstance(getattr(layer, "fallbacks", None), list):
            fallbacks = len(layer.fallbacks)
        if hits is None and isinstance(getattr(layer, "hits", None), int):
            hits = layer.hits
        found = layer.__dict__.get("usage") if hasattr(layer, "__dict__") else None
        if usage is None and found is not None and hasattr(found, "requests"):
            usage = found
    if usage is None:
        return None
    out = {name: float(getattr(usage, name, 0) or 0) for name in _USAGE_COUNTERS}
    out["cache_hits"] = float(hits or 0)
    out["fallbacks"] = float(fallbacks or 0)
    return out


def usage_delta(
    before: dict[str, float] | None, after: dict[str, float] | None
) -> dict[str, float] | None:
    """What happened between two `usage_counters` readings (None when the LLM keeps none)."""
    if before is None or after is None:
        return None
    return {name: after[name] - before.get(name, 0.0) for name in after}


def run_job(job: Job) -> dict[str, Any]:
    """Run one cell; returns its cache record (JSON-able)."""
    llm, encoder = _models(job.models)
    counters = usage_counters(llm)
    start = time.perf_counter()
    hierarchy: TaskHierarchy | None = None
    error = trace = None
    crashed = False
    try:
        with scene_context(llm, job.case.primitives, encoder):
            hierarchy = job.method.predict(job.case, llm, encoder, job.mode)
    except AshitaError as exc:
        error = f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a bug in one method must not lose the other cells
        error = f"{type(exc).__name__}: {exc}"
        trace = traceback.format_exc()
        crashed = True
    return {
        "format": CELL_FORMAT,
        "key": job.key,
        "case": job.case.name,
        "method": job.method.name,
        "mode": job.mode.value,
        "seconds": time.perf_counter() - start,
        "error": error,
        "crashed": crashed,
        "traceback": trace,
        "hierarchy": None if hierarchy is None else hierarchy.to_json(),
        "llm_usage": usage_delta(counters, usage_counters(llm)),
    }


def _cell(record: dict[str, Any], cached: bool) -> Cell:
    h = record.get("hierarchy")
    return Cell(
        case=record["case"],
        method=record["method"],
        mode=Mode(record["mode"]),
        key=record["key"],
        hierarchy=None if h is None else TaskHierarchy.from_json(h, f"<cell {record['key'][:12]}>"),
        seconds=float(record["seconds"]),
        error=record.get("error"),
        crashed=bool(record.get("crashed", False)),
        traceback=record.get("traceback"),
        cached=cached,
        llm_usage=record.get("llm_usage"),
    )


def _read_cached(path: Path, key: str) -> dict[str, Any] | None:
    # A damaged or foreign cache file is recomputed, never trusted.
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = (
        isinstance(record, dict)
        and record.get("format") == CELL_FORMAT
        and record.get("key") == key
        and record.get("error") is None
        and isinstance(record.get("hierarchy"), dict)
    )
    return record if ok else None


# --------------------------------------------------------------------------------------------------
# Executors

Report = Callable[[Job, dict[str, Any]], None]


def _run_local(jobs: Sequence[Job], workers: int, done: Report) -> None:
    if workers <= 1:
        for job in jobs:
            done(job, run_job(job))
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for future in as_completed(futures):
            done(futures[future], future.result())


def _run_ray(jobs: Sequence[Job], workers: int, address: str | None, done: Report) -> None:
    try:
        import ray
    except ImportError:
        raise BackendError("the ray executor needs Ray: pip install 'ashita[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            try:
                ray.init(address=address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise BackendError(f"cannot connect to Ray at '{address}': {message}") from None
        else:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending = {remote.remote(job): job for job in jobs}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                done(pending.pop(ref), ray.get(ref))
    finally:
        if started:
            ray.shutdown()


def run_grid(
    cases: Sequence[BenchmarkCase],
    methods: Sequence[Method],
    modes: Sequence[Mode] = MODES,
    *,
    models: ModelSpec = ModelSpec(),
    cache_dir: str | os.PathLike | None = None,
    workers: int = 1,
    executor: Executor = Executor.LOCAL,
    ray_address: str | None = None,
    fresh: bool = False,
    progress: bool = False,
) -> GridResult:
    """Run (or read from `cache_dir`) every cell of cases x methods x modes.

    `fresh`: recompute cells even when cached (and overwrite them). `progress`: a rich progress bar
    on stderr.
    """
    if workers < 1:
        raise AshitaError(f"--workers must be at least 1, got {workers}")
    executor = Executor(executor)
    start = time.perf_counter()
    jobs = make_jobs(cases, methods, modes, models)
    cache = None if cache_dir is None else Path(cache_dir)
    records: dict[str, dict[str, Any]] = {}
    cached_keys: set[str] = set()
    if cache is not None and not fresh:
        for job in jobs:
            record = _read_cached(cache / f"{job.key}.json", job.key)
            if record is not None:
                records[job.key] = record
                cached_keys.add(job.key)
    # Longest first: the last jobs to finish are short, so parallel workers idle less.
    todo = sorted(
        (job for job in _unique(jobs) if job.key not in records), key=_expected_cost, reverse=True
    )

    bar = _ProgressBar(len(jobs), len(cached_keys), enabled=progress)

    def done(job: Job, record: dict[str, Any]) -> None:
        records[job.key] = record
        if cache is not None and record["error"] is None:
            atomic_write_json(cache / f"{job.key}.json", record)
        bar.advance(f"{job.case.name} {job.method.name} {job.mode.value}")

    with bar:
        if executor is Executor.RAY:
            _run_ray(todo, workers, ray_address, done)
        else:
            _run_local(todo, workers, done)
    cells = tuple(_cell(records[job.key], job.key in cached_keys) for job in jobs)
    return GridResult(
        cells=cells,
        computed=len(todo),
        cached=len(cached_keys),
        wall_seconds=time.perf_counter() - start,
    )


def _expected_cost(job: Job) -> float:
    # Pipeline rows dominate, task analysis more than grounding, growing with the primitives.
    from ashita.eval.methods import PipelineMethod

    weight = 10.0 if isinstance(job.method.predict, PipelineMethod) else 1.0
    if job.method.llm is not None:  # a local model: seconds per question
        weight *= 100.0
    if job.mode is Mode.TASK_ANALYSIS:
        weight *= 3.0
    return weight * len(job.case.primitives) ** 2


def _unique(jobs: Iterable[Job]) -> list[Job]:
    seen: set[str] = set()
    out = []
    for job in jobs:
        if job.key not in seen:
            seen.add(job.key)
            out.append(job)
    return out


class _ProgressBar:
    """A rich progress bar on stderr (nothing when disabled)."""

    def __init__(self, total: int, completed: int, enabled: bool):
        self.enabled = enabled
        self.total = total
        self.completed = completed
        self._progress: Any = None
        self._task = None

    def __enter__(self) -> _ProgressBar:
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]bench[/]"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.description}"),
                console=Console(file=sys.stderr),
                transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task(
                f"{self.completed} cached", total=self.total, completed=self.completed
            )
        return self

    def advance(self, description: str) -> None:
        if self._progress is not None:
            self._progress.update(self._task, advance=1, description=description)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
