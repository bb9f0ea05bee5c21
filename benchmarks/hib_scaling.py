"""Scaling of `solve_hib` on realistic 3-level problems (60 items, 20 subtasks, 5 tasks).

    nice python benchmarks/hib_scaling.py [--sizes 300 1000 2000 5000 10000]
        [--strict-max 5000] [--reference-max 300]

One run reports, per N: the default solver (settled stopping rule: no assignment of any level
changed for 5 iterations and |dC| < 1e-4; near-copies merged at 1e-4; float32 logits), the strict
rule (|dC| < 1e-8, float64, exact copies only: the solver as it was) for N <= --strict-max, and the
plain reference solver of the same equations (benchmarks/hib_reference.py) for N <= --reference-max.
Columns: wall and CPU (process) time, iterations, converged, active clusters per level at the end,
peak memory (tracemalloc peak of the solve: numpy reports its buffers to it), ratios of times, and
the fraction of points whose clusters at every level equal the strict solution's (each cluster of
the settled solution mapped to the strict cluster holding most of its points), plus the log-log
slope of the settled solver's CPU time against N. On a shared machine, CPU time is the figure to
compare; wall time includes waiting for the cores.

For N <= --wide-max the settled solver also runs with float64 map values and without the start
merge (`FLOAT32_MIN_ELEMS` and `START_MERGE_MIN_ELEMS` out of reach: the settled solver before
both): its CPU time and peak, and the fraction of points whose clusters equal the default
solver's (the accuracy of float32 map values and of the start merge).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

import ashita.ib.hib as hib_module
from ashita.ib.hib import HIBConfig, StopRule, solve_hib
from hib_problem import realistic_problem
from hib_reference import reference_hib


def timed(fn):
    tracemalloc.start()
    start, cpu = time.perf_counter(), time.process_time()
    out = fn()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, wall, cpu, peak / 2**20


def composed_labels(levels_assignments: list[np.ndarray]) -> np.ndarray:
    """(levels, N): each primitive's cluster at every level through the hard assignments."""
    path, out = np.arange(levels_assignments[0].shape[0]), []
    for assignment in levels_assignments:
        path = assignment[path]
        out.append(path)
    return np.array(out)


def partition_agreement(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of points on which the partitions `a` and `b` agree at every level (see module)."""
    ok = np.ones(a.shape[1], dtype=bool)
    for la, lb in zip(a, b, strict=True):
        order = np.argsort(la, kind="stable")
        starts = np.flatnonzero(np.r_[True, la[order][1:] != la[order][:-1]])
        for begin, end in zip(starts, np.r_[starts[1:], order.shape[0]], strict=True):
            members = order[begin:end]
            ok[members] &= lb[members] == np.bincount(lb[members]).argmax()
    return float(ok.mean())


def labels_of(result) -> np.ndarray:
    return composed_labels([level.assignment for level in result.levels])


def solve_wide(relevance, chain, config):
    """The settled solver with float64 map values and no start merge (as before both)."""
    saved = hib_module.FLOAT32_MIN_ELEMS, hib_module.START_MERGE_MIN_ELEMS
    hib_module.FLOAT32_MIN_ELEMS = hib_module.START_MERGE_MIN_ELEMS = 1 << 62
    try:
        return solve_hib(relevance, chain, config=config)
    finally:
        hib_module.FLOAT32_MIN_ELEMS, hib_module.START_MERGE_MIN_ELEMS = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 2000, 5000, 10000])
    parser.add_argument(
        "--strict-max", type=int, default=5000, help="largest N for the strict rule"
    )
    parser.add_argument(
        "--reference-max", type=int, default=300, help="largest N for the reference"
    )
    parser.add_argument(
        "--wide-max",
        type=int,
        default=10000,
        help="largest N for the settled solver with float64 map values, no start merge",
    )
    parser.add_argument("--beta", type=float, default=10.0)
    args = parser.parse_args()
    settled_config = HIBConfig(beta=args.beta)
    strict_config = HIBConfig(beta=args.beta, stop_rule=StopRule.STRICT)
    print(f"beta = {args.beta}; settled: {settled_config}; strict: {strict_config}")
    print(
        "| N | settled wall s | settled CPU s | it | conv | active | peak MiB "
        "| strict wall s | strict CPU s | it | conv | peak MiB | CPU ratio | same partitions "
        "| reference wall s | reference CPU s | it | ref/settled CPU | ref/strict CPU "
        "| ref = strict assignments | f64 maps CPU s | it | peak MiB | same partitions as f64 maps |"
    )
    print("|" + "---|" * 24)
    sizes, cpus = [], []
    for n in args.sizes:
        relevance, chain = realistic_problem(n)
        settled, wall, cpu, peak = timed(lambda: solve_hib(relevance, chain, config=settled_config))  # noqa: B023
        sizes.append(n)
        cpus.append(cpu)
        active = "/".join(str(level.n_active) for level in settled.levels)
        cells = [
            str(n),
            f"{wall:.2f}",
            f"{cpu:.2f}",
            str(settled.iterations),
            str(settled.converged),
            active,
            f"{peak:.0f}",
        ]
        strict = None
        if n <= args.strict_max:
            strict, s_wall, s_cpu, s_peak = timed(
                lambda: solve_hib(relevance, chain, config=strict_config)  # noqa: B023
            )
            same = partition_agreement(labels_of(settled), labels_of(strict))
            cells += [
                f"{s_wall:.2f}",
                f"{s_cpu:.2f}",
                str(strict.iterations),
                str(strict.converged),
                f"{s_peak:.0f}",
                f"{s_cpu / cpu:.1f}x",
                f"{100 * same:.2f} %",
            ]
        else:
            cells += ["-"] * 7
        if n <= args.reference_max:
            ref, r_wall, r_cpu, _ = timed(lambda: reference_hib(relevance, chain, args.beta))  # noqa: B023
            ref_labels = composed_labels([np.argmax(m, axis=1) for m in ref["maps"]])
            cells += [
                f"{r_wall:.2f}",
                f"{r_cpu:.2f}",
                str(ref["iterations"]),
                f"{r_cpu / cpu:.0f}x",
                f"{r_cpu / s_cpu:.1f}x" if strict is not None else "-",
                str(bool(np.array_equal(ref_labels, labels_of(strict))))
                if strict is not None
                else "-",
            ]
        else:
            cells += ["-"] * 6
        if n <= args.wide_max:
            wide, _, w_cpu, w_peak = timed(lambda: solve_wide(relevance, chain, settled_config))  # noqa: B023
            cells += [
                f"{w_cpu:.2f}",
                str(wide.iterations),
                f"{w_peak:.0f}",
                f"{100 * partition_agreement(labels_of(settled), labels_of(wide)):.2f} %",
            ]
        else:
            cells += ["-"] * 4
        print("| " + " | ".join(cells) + " |", flush=True)
    if len(sizes) >= 2:
        slope = np.polyfit(np.log(sizes), np.log(cpus), 1)[0]
        print(f"\nlog-log slope of the settled solver's CPU time against N: {slope:.2f}")


if __name__ == "__main__":
    main()
