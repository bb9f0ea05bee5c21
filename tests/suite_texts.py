"""The benchmark's task and step texts, which no knowledge file or check of our own may contain."""

from __future__ import annotations

import functools

from ashita.eval.cases import BenchmarkCase, SuiteConfig, build_suite
from ashita.eval.world import Setting


@functools.cache
def full_suites() -> tuple[BenchmarkCase, ...]:
    """The full reported (seed 0) and dev (seed 1) suites, one setting: tasks do not depend on it.
    Both must stay out of the knowledge: the dev suite is what the reasoner is tuned on. Built once
    per test process."""
    config = SuiteConfig(settings=(Setting.GT,))
    return tuple(c for seed in (0, 1) for c in build_suite(quick=False, seed=seed, config=config))


def benchmark_texts() -> list[str]:
    """Every task and step text of those suites, sorted."""
    cases = full_suites()
    texts = {t.text for c in cases for t in c.tasks}
    texts |= {s.text for c in cases for t in c.tasks for s in t.steps}
    return sorted(texts)
