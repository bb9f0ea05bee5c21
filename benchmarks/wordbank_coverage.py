"""How much of real homes' vocabulary the word bank names, measured on HM3D-Semantics label counts.

    python benchmarks/wordbank_coverage.py [--labels shared/data/hm3d_object_labels.tsv]
        [--time-encoder wordllama:l2_supercat_256 --time-encoder minilm:all-MiniLM-L6-v2]

Prints the bank size, the share of instances and of labels covered (all labels; without labels that
name no object; without those and building structure), the most frequent uncovered labels, and,
for each `--time-encoder`, the seconds it takes to embed 1,000 distinct texts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ashita.backends.embedding import make_encoder
from ashita.errors import AshitaError
from ashita.eval.hm3d_vocab import JUNK_LABELS, STRUCTURAL_LABELS, coverage, load_label_counts
from ashita.hierarchy.wordbank import load_wordbank
from ashita.text.vocab import match_key

_REPO = Path(__file__).resolve().parents[1]
_DEFAULT_LABELS_CANDIDATES = (
    _REPO / "shared" / "data" / "hm3d_object_labels.tsv",
    _REPO.parent / "shared" / "data" / "hm3d_object_labels.tsv",
)


def _default_labels() -> Path:
    for candidate in _DEFAULT_LABELS_CANDIDATES:
        if candidate.is_file():
            return candidate
    return _DEFAULT_LABELS_CANDIDATES[-1]


def time_encoder(spec: str, count: int = 1000, repeats: int = 3) -> tuple[float, float]:
    """(seconds to build the encoder, best of `repeats` seconds to embed `count` distinct texts).

    Each repeat embeds texts not seen before, so that the in-memory text cache serves none of them;
    a short warm-up call first keeps one-off start-up costs out of the figure.
    """
    started = time.perf_counter()
    encoder = make_encoder(spec)
    built = time.perf_counter() - started
    names = load_wordbank()
    places = ("on the table", "in the kitchen", "next to the bed", "under the sink", "by the door")
    texts = [f"{name} {place}" for place in places for name in names]
    if len(texts) < (repeats + 1) * count:
        raise ValueError(f"not enough distinct texts to time {repeats} x {count}")
    encoder.encode(texts[-32:])
    best = float("inf")
    for repeat in range(repeats):
        batch = texts[repeat * count : (repeat + 1) * count]
        started = time.perf_counter()
        encoder.encode(batch)
        best = min(best, time.perf_counter() - started)
    return built, best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--labels", type=Path, default=None, help="TSV with label and instances columns"
    )
    parser.add_argument("--top", type=int, default=20, help="how many uncovered labels to list")
    parser.add_argument(
        "--time-encoder",
        action="append",
        default=[],
        metavar="SPEC",
        help="encoder to time (repeatable)",
    )
    args = parser.parse_args(argv)
    try:
        counts = load_label_counts(args.labels or _default_labels())
        bank = load_wordbank()
        print(f"word bank: {len(bank)} names")
        print(f"labels: {len(counts)} labels, {sum(counts.values())} instances")
        views = (
            ("all labels", ()),
            ("without junk labels", JUNK_LABELS),
            ("without junk and structural labels", JUNK_LABELS | STRUCTURAL_LABELS),
        )
        for title, exclude in views:
            result = coverage(counts, bank=bank, exclude=exclude, top=args.top)
            print(
                f"{title:<36} instance coverage {100 * result.instance_share:5.1f} %   "
                f"label coverage {100 * result.label_share:5.1f} %"
            )
        missing = coverage(counts, bank=bank, top=args.top).missing_top
        print(f"{len(missing)} most frequent uncovered labels (all labels):")
        for label, count in missing:
            tag = " [junk]" if match_key(label) in JUNK_LABELS else ""
            print(f"  {count:6d}  {label}{tag}")
        for spec in args.time_encoder:
            built, encoded = time_encoder(spec)
            print(
                f"{spec}: built in {built:.2f} s, 1000 texts embedded in {encoded:.3f} s (best of 3)"
            )
    except AshitaError as exc:
        print(f"wordbank_coverage: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
