"""What the absence step costs in grounding mode: steps whose target it made absent although the
same method without it grounded them right (present items wrongly made absent).

    ashita bench --quick --seed 1 --methods ashita,ashita-no-absence --modes grounding --out RUN
    python benchmarks/absence_cost.py RUN [OTHER_RUN ...] [--method ashita --reference ashita-no-absence]

Reads each run's cells (`RUN/cache/*.json`) and cases (`RUN/cases/*/tasks.json`); the reference
method's cells come from the first run. A step is right when its subtask's target centre lies
inside the step's target object's box (the bench's s-acc rule).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _cells(run: Path) -> dict[tuple[str, str], dict]:
    out = {}
    for path in sorted((run / "cache").glob("*.json")):
        cell = json.loads(path.read_text(encoding="utf-8"))
        if cell.get("mode") == "grounding" and cell.get("hierarchy") is not None:
            out[cell["case"], cell["method"]] = cell["hierarchy"]
    return out


def _inside(center, obj) -> bool:
    c, e = np.asarray(obj["center"]), np.asarray(obj["extent"])
    p = np.asarray(center)
    return bool(np.all(p >= c - e / 2 - 1e-9) and np.all(p <= c + e / 2 + 1e-9))


def step_outcomes(hierarchy: dict, case: dict) -> dict[str, tuple[bool, bool]]:
    """Step id -> (right, target absent)."""
    objects = {o["id"]: o for o in case["objects"]}
    subs = {s["id"]: s for t in hierarchy["tasks"] for s in t["subtasks"]}
    out = {}
    for task in case["tasks"]:
        for step in task["steps"]:
            sub = subs.get(step["id"])
            if sub is None:
                out[step["id"]] = (False, False)
                continue
            target = sub.get("target")
            right = target is not None and _inside(
                target["center"], objects[step["target_object_id"]]
            )
            items = sub["items"]
            named = [i for i in items if i.get("role") == "target"]
            absent = any("absent" in i for i in (named or items))
            out[step["id"]] = (right, absent)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--method", default="ashita")
    parser.add_argument("--reference", default="ashita-no-absence")
    args = parser.parse_args(argv)
    reference = _cells(args.runs[0])
    print(
        "| run | setting | steps | s-acc | s-acc without absence | target absent | of them right without absence |"
    )
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        cells = _cells(run)
        totals: dict[str, list[int]] = {}
        for (case_name, method), hierarchy in sorted(cells.items()):
            if method != args.method or (case_name, args.reference) not in reference:
                continue
            case = json.loads(
                (run / "cases" / case_name / "tasks.json").read_text(encoding="utf-8")
            )
            mine = step_outcomes(hierarchy, case)
            ref = step_outcomes(reference[case_name, args.reference], case)
            t = totals.setdefault(case["setting"], [0, 0, 0, 0, 0])
            for step_id, (right, absent) in mine.items():
                t[0] += 1
                t[1] += right
                t[2] += ref[step_id][0]
                t[3] += absent
                t[4] += absent and ref[step_id][0]
        for setting, (n, right, ref_right, absent, lost) in sorted(totals.items()):
            print(
                f"| {run} | {setting} | {n} | {100 * right / n:.1f} | {100 * ref_right / n:.1f} "
                f"| {absent} | {lost} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
