"""The demo's items grounded on an object of another kind with confidence >= 0.5 (issue 11's check).

    ashita demo --out DIR && python benchmarks/demo_kinds.py DIR

Reads the demo's `DIR/hierarchy.json` and compares each grounded item's name with the perceived labels of its
primitives (the demo scene keeps them for evaluation only; the method never reads them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ashita.data import load_hierarchy
from ashita.demo import demo_scene
from ashita.hierarchy.absence import head_related, same_kind


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo_dir", type=Path)
    parser.add_argument("--threshold", type=float, default=0.5)
    args = parser.parse_args(argv)
    prims = demo_scene()
    label = dict(zip(prims.ids.tolist(), prims.labels, strict=True))
    hierarchy = load_hierarchy(args.demo_dir / "hierarchy.json")
    bad = grounded = absent = 0
    for _, sub, item in hierarchy.without_null_task().items():
        if item.absent is not None:
            absent += 1
            print(f"absent    {item.name:18s} nearest {item.absent.nearest} ({sub.description})")
            continue
        g = item.grounding
        if g is None:
            continue
        grounded += 1
        labels = sorted({label[p].replace("_", " ") for p in g.primitives})
        ok = any(same_kind(item.name, lab) or head_related(item.name, lab) for lab in labels)
        mark = "ok " if ok else ("BAD" if g.confidence >= args.threshold else "low")
        bad += not ok and g.confidence >= args.threshold
        print(f"{mark}       {item.name:18s} on {', '.join(labels)} conf {g.confidence:.2f}")
    print(
        f"{grounded} grounded, {absent} absent, {bad} on another kind with confidence >= {args.threshold}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
