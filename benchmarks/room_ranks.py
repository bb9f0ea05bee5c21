"""How often "the main X" / "the guest X" picks the right room of several (`room_cells`).

    python benchmarks/room_ranks.py [--seed 1] [--houses 24]

On the benchmark suite's houses (seed 1 = the dev suite), per perception setting, labels every
primitive with the word bank as the pipeline does, estimates the rooms with
`hierarchy.context.room_cells` and, for every house with two or more rooms of a kind, checks the
room `ranked_room` picks for rank 0 (largest: "main") and rank -1 (smallest: "guest") against the
house's true rooms (the true room of a cell is that of most of its members' source objects).
Prints the picks right / made per setting and room kind, and how many such houses gave no pick
(the map shows fewer than two rooms of the kind).
"""

from __future__ import annotations

import argparse
import collections
from dataclasses import replace

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
from ashita.eval.cases import SuiteConfig, build_suite
from ashita.hierarchy.context import load_rooms, ranked_room, room_cells
from ashita.hierarchy.wordbank import WordBank

KINDS = ("bathroom", "bedroom")
"""Benchmark room kinds that repeat in a house; each is also a word of its `rooms.json` entry."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--houses", type=int, default=24)
    args = parser.parse_args()
    cases = build_suite(seed=args.seed, config=replace(SuiteConfig(), full_houses=args.houses))
    bank = WordBank.build(make_encoder(DEFAULT_ENCODER))
    rooms = load_rooms()
    index = {kind: next(k for k, r in enumerate(rooms) if kind in r.words) for kind in KINDS}
    right: collections.Counter = collections.Counter()
    made: collections.Counter = collections.Counter()
    none: collections.Counter = collections.Counter()
    for case in cases:
        labels = list(bank.nearest_labels(case.primitives.features))
        cells = room_cells(case.primitives, labels, rooms)
        room_of = {o.id: o.room for o in case.objects}
        for kind, k in index.items():
            true = [r for r in case.rooms if r.kind == kind]
            if len(true) < 2:
                continue
            key = (case.setting.value, kind)
            for rank, want in (
                (0, max(true, key=lambda r: r.area)),
                (-1, min(true, key=lambda r: r.area)),
            ):
                rows = ranked_room(cells, k, rank)
                if rows is None:
                    none[key] += 1
                    continue
                owners = [room_of[int(o)] for o in case.primitive_to_object[rows] if o >= 0]
                got = collections.Counter(owners).most_common(1)[0][0] if owners else None
                made[key] += 1
                right[key] += got == want.id
    print(
        f"room picks by rank word, seed {args.seed}, {args.houses} houses (right / made; no pick)"
    )
    for key in sorted(set(made) | set(none)):
        print(f"  {key[0]:10s} {key[1]:9s} {right[key]:3d} / {made[key]:3d}   no pick {none[key]}")


if __name__ == "__main__":
    main()
