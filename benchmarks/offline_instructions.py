"""The offline reasoner on explicit instructions: short commands that name what to act on, in the
style of published instruction datasets (ALFRED-like "put a clean mug in the coffee machine",
VirtualHome-like "turn off the tv"), not the benchmark's indirect requests.

The instructions below were written for this check, not taken from the benchmark
(`tests/test_offline_retrieval.py` checks that none is a task or step text of the reported or the
dev suite). Nine of them are knowledge texts word for word (activity names, aliases or steps:
"close the curtains", "make the bed", "turn on the oven", ...; 6 development, 3 held apart), so
for those this measures lookup and what is built on it. Each lists the objects a right
answer must act on (`need`, scene names) and those it may also act on (`may`); an object the task
names that the scene lacks must come back as a step of its own under its name (or a synonym the
knowledge lists: reported absent), never be replaced by something else. Over one fixed household scene, prints:

- need recall: share of the needed objects that some step acts on;
- step precision: share of steps acting on a needed, allowed or named-absent object;
- exact: share of instructions whose steps are all right and cover everything needed;

for a development set (`INSTRUCTIONS`, looked at while the rules were built) and a held-apart one
(`HELD_APART`, written afterwards).

    python benchmarks/offline_instructions.py [--show]
"""

from __future__ import annotations

import argparse
import sys

SCENE: tuple[str, ...] = (
    "armchair", "bathroom counter", "bath mat", "bed", "blanket", "book", "bookshelf", "bowl",
    "bucket", "cabinet", "candle", "ceiling lamp", "chair", "clothes", "coat rack",
    "coffee machine", "coffee table", "couch", "cup", "curtain", "desk", "detergent",
    "dining chair", "dining table", "dishwasher", "dresser", "glass", "ironing board", "kettle",
    "keyboard", "kitchen cabinet", "kitchen counter", "lamp", "laptop", "laundry basket",
    "microwave", "mirror", "napkin", "nightstand", "oven", "picture", "pillow", "plant", "plate",
    "refrigerator", "remote control", "shampoo", "shelf", "shower", "sink", "soap", "stove",
    "television", "toilet", "toilet paper", "toothbrush", "toothpaste", "towel", "trash can",
    "wardrobe", "washing machine", "window",
)  # fmt: skip
"""A house's objects by their word-bank names (no phone, potato, pencil, iron, toy or cat)."""

# (instruction, needed objects, other objects a right answer may act on, named objects absent)
INSTRUCTIONS: tuple[tuple[str, tuple[str, ...], tuple[str, ...], tuple[str, ...]], ...] = (
    ("turn off the tv", ("television",), ("remote control", "couch"), ()),
    ("turn on the light", ("lamp",), ("ceiling lamp",), ()),
    ("close the curtains", ("curtain",), ("window",), ()),
    ("open the window", ("window",), ("curtain",), ()),
    ("put a clean mug in the coffee machine", ("cup", "coffee machine"), ("sink",), ()),
    ("heat a potato in the microwave", ("microwave",), ("plate", "refrigerator"), ("potato",)),
    ("rinse off a cup and put it in the cabinet", ("cup", "cabinet"), ("sink",), ()),
    ("put the book on the shelf", ("book", "shelf"), ("bookshelf",), ()),
    ("wipe the kitchen counter", ("kitchen counter",), ("sink",), ()),
    ("pick up the phone", (), (), ("phone",)),
    ("charge my phone", (), (), ("phone",)),
    ("put two pencils in the drawer", (), ("dresser", "desk", "nightstand"), ("pencil",)),
    ("water the houseplants", ("plant",), ("sink",), ()),
    ("hang up my coat", ("coat rack",), ("wardrobe",), ("coat",)),
    ("throw the empty bottle in the bin", ("trash can",), (), ("bottle",)),
    ("take a towel from the shelf", ("towel",), ("shelf",), ()),
    ("put the dishes in the dishwasher", ("dishwasher",), ("plate", "bowl", "glass", "cup"), ()),
    ("clean the mirror", ("mirror",), ("towel",), ()),
    ("light a candle", ("candle",), (), ()),
    ("make the bed", ("bed",), ("pillow", "blanket"), ()),
    ("wash your hands", ("sink",), ("soap", "towel"), ()),
    ("flush the toilet", ("toilet",), (), ()),
    ("put the pillow on the couch", ("pillow", "couch"), (), ()),
    ("fill the kettle at the sink", ("kettle", "sink"), (), ()),
    ("sit at the desk and type on the keyboard", ("desk", "keyboard"), ("chair", "laptop"), ()),
)

"""Written while the reasoner's rules for explicit instructions were built, and looked at then: a
development set."""

HELD_APART: tuple[tuple[str, tuple[str, ...], tuple[str, ...], tuple[str, ...]], ...] = (
    ("switch off the ceiling light", ("ceiling lamp",), ("lamp",), ()),
    ("put the remote on the coffee table", ("remote control", "coffee table"), ("couch",), ()),
    ("take the milk out of the fridge", ("refrigerator",), ("cup", "glass"), ("milk",)),
    ("put the plate in the sink", ("plate", "sink"), (), ()),
    ("hang the towel on the rack", ("towel",), ("bathroom counter", "shower"), ("towel rack",)),
    ("open the wardrobe", ("wardrobe",), ("clothes",), ()),
    ("put the clothes in the laundry basket", ("clothes", "laundry basket"), (), ()),
    ("pour a glass of water", ("glass",), ("sink", "refrigerator"), ()),
    ("put the laptop on the desk", ("laptop", "desk"), ("chair",), ()),
    ("fluff the pillows on the bed", ("pillow",), ("bed",), ()),
    ("put the bowl in the microwave", ("bowl", "microwave"), (), ()),
    ("throw the banana peel in the trash", ("trash can",), (), ("banana",)),
    ("turn on the oven", ("oven",), ("stove",), ()),
    ("put the shampoo in the shower", ("shampoo", "shower"), (), ()),
    ("wipe the dining table", ("dining table",), (), ()),
    ("put the kettle on the stove", ("kettle", "stove"), (), ()),
    ("feed the goldfish", (), ("bowl",), ("fish",)),
    ("put the book on the nightstand", ("book", "nightstand"), ("bed", "lamp"), ()),
    ("close the dishwasher", ("dishwasher",), (), ()),
    ("put the scissors in the drawer", (), ("desk", "dresser", "cabinet"), ("scissors",)),
)
"""Written after those rules were done and not looked at before their first measurement: held
apart."""


def _same(reasoner, name: str, other: str) -> bool:
    known = reasoner.resolve_item(name)
    return name == other or (known is not None and known == reasoner.resolve_item(other))


def score(reasoner, show: bool = False, cases=INSTRUCTIONS) -> dict[str, float]:
    """need recall, step precision and exact share of `reasoner` over `cases`."""
    needed = found = steps = good = exact = 0
    for text, need, may, absent in cases:
        targets = [s["items"][0] for s in reasoner.initial_steps(text, list(SCENE))]
        # An absent object may come back under the knowledge's name for it ("towel bar" for a
        # "towel rack": the knowledge lists it as a synonym).
        absent = tuple(next((t for t in targets if _same(reasoner, t, a)), a) for a in absent)
        ok = {*need, *may, *absent}
        right = [t for t in targets if t in ok]
        needed += len(need) + len(absent)
        covered = [n for n in (*need, *absent) if n in targets]
        found += len(covered)
        steps += len(targets)
        good += len(right)
        whole = len(right) == len(targets) and len(covered) == len(need) + len(absent)
        exact += whole
        if show:
            print(f"{'ok ' if whole else '-- '}{text!r}: {targets}")
    return {
        "need_recall": found / max(needed, 1),
        "step_precision": good / max(steps, 1),
        "exact": exact / len(cases),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--show", action="store_true", help="print each instruction's targets")
    args = parser.parse_args(argv)
    from ashita.backends.llm.offline import OfflineReasoner

    reasoner = OfflineReasoner()
    for name, cases in (("development", INSTRUCTIONS), ("held apart", HELD_APART)):
        result = score(reasoner, show=args.show, cases=cases)
        print(
            f"{name}, {len(cases)} instructions: need recall {100 * result['need_recall']:.1f} %, "
            f"step precision {100 * result['step_precision']:.1f} %, "
            f"exact {100 * result['exact']:.1f} %"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
