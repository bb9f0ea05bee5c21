"""The demo's items grounded on an object of another kind with confidence >= 0.5 (issue 11's check).

    python benchmarks/demo_kinds.py                 # runs `ashita demo` (its own tasks) and checks it
    python benchmarks/demo_kinds.py --unseen        # also tasks the demo's knowledge has never seen
    python benchmarks/demo_kinds.py --dir DIR       # checks an existing `ashita demo --out DIR`

Each grounded item's name is compared with the perceived labels of its primitives (the demo scene
keeps them for evaluation only; the method never reads them) through `ashita.text.kinds`
(`same_kind`, `is_a` both ways, compounds): "ok" when a label is of the item's kind, "OTHER" when
both kinds are known and unrelated (a failure at confidence >= the threshold, "low" below it), "?"
when a kind is unknown to the tables. "map:" shows each primitive's nearest word-bank name, what
the map's features say the object is. "kind" is the grounding's `kind_confidence` (P(an object of
the item's kind), where the calibration estimates it); the last line also counts items of another
kind whose kind_confidence is >= the threshold. Exit status 1 when any item fails (by its
`confidence`, the issue's criterion).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from ashita.backends.embedding import make_encoder
from ashita.cli.main import main as ashita_main
from ashita.data import load_hierarchy
from ashita.demo import DEMO_TASKS, demo_scene
from ashita.eval.absence_suite import check_kinds
from ashita.hierarchy.wordbank import WordBank

UNSEEN_TASKS = (
    "make a cup of tea",
    "do some work on the computer",
    "fix a flat bicycle tire",
    "get the kids ready for school",
)
"""Tasks a new user tried on the demo house (none in the offline knowledge as such)."""


def check(hierarchy_path: Path, threshold: float, out=sys.stdout) -> int:
    """Print the check of one demo output; return the number of failures."""
    prims = demo_scene()
    wordbank = WordBank.build(make_encoder(prims.encoder))
    hierarchy = load_hierarchy(hierarchy_path)
    absent = [(sub, item) for _, sub, item in hierarchy.without_null_task().items() if item.absent]
    for sub, item in absent:
        print(f"absent {item.name:18s} nearest {item.absent.nearest} ({sub.description})", file=out)
    checks = check_kinds(hierarchy, prims, wordbank)
    kind_of = {
        item.id: item.grounding.kind_confidence
        for _, _, item in hierarchy.items()
        if item.grounding is not None
    }
    for c in checks:
        mark = {"same": "ok", "unknown": "?"}.get(
            c.relation, "OTHER" if c.confidence >= threshold else "low"
        )
        kind = kind_of.get(c.item_id)
        print(
            f"{mark:6s} {c.name:18s} on {', '.join(c.labels)} conf {c.confidence:.2f}"
            f" kind {'-' if kind is None else f'{kind:.2f}'}  map: {', '.join(c.map_names)}",
            file=out,
        )
    bad = sum(c.mismatch(threshold) for c in checks)
    bad_kind = sum(
        c.relation == "other" and (kind_of.get(c.item_id) or 0.0) >= threshold for c in checks
    )
    print(
        f"{len(checks)} grounded, {len(absent)} absent, {bad} on an object of another kind with "
        f"confidence >= {threshold} ({bad_kind} with kind_confidence >= {threshold})",
        file=out,
    )
    return bad


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="an existing `ashita demo --out DIR` to check")
    parser.add_argument("--unseen", action="store_true", help="also run the unseen tasks")
    parser.add_argument("--threshold", type=float, default=0.5)
    args = parser.parse_args(argv)
    if args.dir is not None:
        return int(check(args.dir / "hierarchy.json", args.threshold) > 0)
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        runs = [("demo tasks", DEMO_TASKS)] + (
            [("unseen tasks", UNSEEN_TASKS)] if args.unseen else []
        )
        for k, (title, tasks) in enumerate(runs):
            out = Path(tmp) / f"run{k}"
            flags = [] if tasks is DEMO_TASKS else [a for t in tasks for a in ("--task", t)]
            code = ashita_main(["demo", "--out", str(out), "--quiet", *flags])
            if code:
                return code
            print(f"## {title}: {', '.join(tasks)}")
            bad += check(out / "hierarchy.json", args.threshold)
    return int(bad > 0)


if __name__ == "__main__":
    sys.exit(main())
