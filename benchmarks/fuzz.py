"""The long fuzz run of issue 14: >= 10,000 generated inputs over every file format and option.

Run: python benchmarks/fuzz.py [--scale 1.0] [--json OUT.json]
Uses tests/fuzz_harness.py (the default tests run a fast subset of the same properties). Prints
inputs and outcomes per target and every failure (traceback, hang, exit 0 on invalid input);
exits 1 if there was any.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import fuzz_harness as fz  # noqa: E402

# property -> examples at scale 1 (about 11,000 in all)
PLAN = {
    "invalid documents (per format)": 900,
    "arbitrary documents (per format)": 300,
    "invalid features.npy": 600,
    "invalid ConceptGraphs maps": 600,
    "command lines": 2400,
    "commands given an invalid file (per format)": 150,
}


def run(scale: float, seed: int) -> fz.Stats:
    stats = fz.STATS
    stats.strict = False

    def make(n: int):
        return settings(
            max_examples=max(1, int(n * scale)),
            deadline=None,
            database=None,
            derandomize=seed == 0,
            suppress_health_check=list(HealthCheck),
        )

    def per_format(fmt: str):
        @make(PLAN["invalid documents (per format)"])
        @given(data=st.data())
        def invalid(data):
            fz.check_loader(fmt, *data.draw(fz.invalid_document(fmt)), invalid=True)

        @make(PLAN["arbitrary documents (per format)"])
        @given(data=st.data())
        def arbitrary(data):
            fz.check_loader(fmt, *data.draw(fz.arbitrary_document(fmt)), invalid=False)

        @make(PLAN["commands given an invalid file (per format)"])
        @given(data=st.data())
        def file_command(data):
            fz.check_file_command(fmt, *data.draw(fz.invalid_document(fmt)))

        return invalid, arbitrary, file_command

    for fmt in sorted(fz.BASES):
        invalid, arbitrary, file_command = per_format(fmt)
        invalid()
        arbitrary()
        if fmt in ("scene", "hierarchy", "scene_graph", "hib_problem"):
            file_command()
        print(f"  {fmt}: {stats.total()} inputs so far", file=sys.stderr, flush=True)

    @make(PLAN["invalid features.npy"])
    @given(case=fz.invalid_features())
    def features(case):
        fz.check_features(*case)

    @make(PLAN["invalid ConceptGraphs maps"])
    @given(case=fz.invalid_conceptgraphs())
    def conceptgraphs(case):
        fz.check_conceptgraphs(*case)

    @make(PLAN["command lines"])
    @given(case=fz.command_line())
    def command_lines(case):
        fz.check_command(*case)

    features()
    conceptgraphs()
    print(f"  binary inputs: {stats.total()} inputs so far", file=sys.stderr, flush=True)
    command_lines()
    print(f"  command lines: {stats.total()} inputs so far", file=sys.stderr, flush=True)
    return stats


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="examples per property x SCALE")
    parser.add_argument("--seed", type=int, default=0, help="0: derandomised (reproducible)")
    parser.add_argument("--json", type=Path, help="also write the counts here")
    args = parser.parse_args()
    start, cpu = time.perf_counter(), time.process_time()
    stats = run(args.scale, args.seed)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    print(f"{'target':45s} {'inputs':>7s}  outcomes")
    for target in sorted(stats.inputs):
        outcomes = {o: n for (t, o), n in sorted(stats.outcomes.items()) if t == target}
        print(f"{target:45s} {stats.inputs[target]:7d}  {outcomes}")
    print(f"total inputs: {stats.total()}; failures: {len(stats.failures)}; "
          f"{wall:.0f} s wall, {cpu:.0f} s CPU")  # fmt: skip
    for failure in stats.failures[:50]:
        print("FAILURE", failure)
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "total_inputs": stats.total(),
                    "failures": stats.failures,
                    "inputs": dict(stats.inputs),
                    "outcomes": {f"{t} | {o}": n for (t, o), n in stats.outcomes.items()},
                    "wall_s": wall,
                    "cpu_s": cpu,
                },
                indent=2,
            )
        )
    return 1 if stats.failures else 0


if __name__ == "__main__":
    sys.exit(main())
