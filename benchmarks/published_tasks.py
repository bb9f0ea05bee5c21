"""The offline task analysis on task texts of the published style over real HM3D house inventories.

The benchmark's own tasks are procedural indirect requests over generated houses. Published task
sets are different: SG3D (Zhang et al. 2024) gives high-level household tasks over HM3D houses
("take a relaxing bath") with 3-6 steps, each acting on one object; ALFRED's high-level goals and
BEHAVIOR's activity names are of the same kind. The texts below were written for this check in that
style (not copied from any dataset; `tests/test_published_tasks.py` checks that none is a task or
step text of the benchmark's reported or dev suite, and counts those the knowledge holds word for
word). Each lists the object kinds a right decomposition must act on (`need`: groups of word-bank
names, "a|b" = either) and others it may also act on (`may`).

Scenes are real houses: HM3D-Semantics inventories (what each house contains, as SceneVerse
publishes it), a fixed set of `HOUSES` picked deterministically (the houses with at least
`MIN_OBJECTS` objects, in name order, every k-th). Each object is seen as the pipeline sees a
ground-truth primitive: its label's text embedding, named by the nearest word-bank name
(`scene_vocabulary`, structure words left out). A task is scored on every house of the set whose
names hold each of its needed groups. The analysis is the pipeline's first step with the default
LLM and encoder (`ashita run`'s `initial_hierarchy` with the scene's names); each subtask's target
(its first item) is scored:

- need recall: share of needed groups some step's target is (a name of the group, or of its kind);
- step precision: share of steps whose target is a needed or allowed object;
- exact: share of (task, house) pairs whose steps are all right and cover every needed group.

`DEV` was looked at while the reasoner was improved for these texts; `HELD_APART` was written at
the same time, before any result was seen, and is measured only to report.

    python benchmarks/published_tasks.py [--inventories DIR] [--show dev|held|all] [--houses N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]

Case = tuple[str, tuple[str, ...], tuple[str, ...]]
"""(task text, needed groups "a|b", other objects a right answer may act on)."""

DEV: tuple[Case, ...] = (
    ("take a relaxing bath", ("bathtub",),
     ("towel", "faucet", "bath mat", "soap", "shampoo", "candle", "towel bar", "bath towel")),
    ("get ready to watch a movie on the couch", ("tv", "couch|sofa"),
     ("remote control", "lamp", "pillow", "blanket", "coffee table", "curtain", "blinds",
      "tv stand")),
    ("make a cup of tea", ("kettle", "cup"),
     ("stove", "sink", "faucet", "teapot", "kitchen counter", "refrigerator")),
    ("wash the dishes after dinner", ("sink",),
     ("plate", "bowl", "cup", "glass", "faucet", "dishwasher", "kitchen counter", "towel",
      "dining table", "kitchen cabinet")),
    ("do a load of laundry", ("washing machine",),
     ("clothes", "laundry basket", "detergent", "clothes dryer")),
    ("get ready for bed", ("bed",),
     ("pillow", "blanket", "lamp", "bedside lamp", "nightstand", "curtain", "toothbrush", "sink",
      "alarm clock")),
    ("freshen up in the bathroom before going out", ("sink", "mirror"),
     ("towel", "faucet", "soap", "toothbrush", "comb")),
    ("read a book in the armchair", ("book", "armchair"),
     ("lamp", "floor lamp", "pillow", "blanket", "bookshelf")),
    ("set the dining table for two", ("dining table", "plate"),
     ("dining chair", "cup", "glass", "fork", "knife", "napkin", "bowl", "kitchen cabinet")),
    ("tidy up the kids' toys", ("toy",), ("basket", "box", "shelf", "storage box")),
    ("water the plants in the living room", ("plant",),
     ("sink", "faucet", "watering can", "bucket", "flower pot")),
    ("cook dinner on the stove", ("stove",),
     ("pot", "pan", "refrigerator", "kitchen counter", "sink", "cutting board", "oven", "plate")),
    ("take out the trash", ("trash can",), ("door", "bag")),
    ("hang the wet towels up to dry", ("towel", "towel bar|rack|hanger"),
     ("bathtub", "shower", "radiator")),
    ("make some toast for breakfast", ("toaster",),
     ("refrigerator", "plate", "kitchen counter", "knife")),
    ("brew a pot of coffee", ("coffee machine",),
     ("cup", "sink", "kitchen counter", "refrigerator")),
    ("work on the computer at the desk", ("desk", "computer|laptop|monitor|keyboard"),
     ("chair", "office chair", "desk lamp", "computer mouse", "keyboard", "monitor", "printer")),
    ("clean the bathroom mirror", ("mirror",), ("towel", "cloth", "paper towel", "sink")),
    ("vacuum the living room rug", ("vacuum cleaner", "rug|carpet"), ("couch", "coffee table")),
    ("put the groceries away in the fridge", ("refrigerator",),
     ("bag", "kitchen counter", "kitchen cabinet", "box")),
    ("iron a shirt for work", ("ironing board",), ("clothes", "hanger", "wardrobe", "iron")),
    ("light some candles for a cosy evening", ("candle",),
     ("candle holder", "lamp", "coffee table", "fireplace", "couch")),
    ("wash your hands after using the toilet", ("toilet", "sink"),
     ("soap", "faucet", "towel", "soap dispenser", "liquid soap", "toilet paper")),
    ("heat up leftovers in the microwave", ("microwave",),
     ("refrigerator", "plate", "bowl", "kitchen counter")),
    ("play a song on the piano", ("piano",), ("piano bench", "stool", "chair", "book")),
    ("make the bed with fresh sheets", ("bed",),
     ("bed sheet", "pillow", "blanket", "comforter", "wardrobe", "closet", "dresser")),
    ("sweep the kitchen floor", ("broom",), ("dustpan", "trash can", "kitchen counter")),
    ("put away the clean clothes in the wardrobe", ("clothes", "wardrobe|closet|dresser"),
     ("hanger", "laundry basket", "chest of drawers")),
    ("open the curtains to let in the morning light", ("curtain",),
     ("window", "blinds", "curtain rod")),
    ("take a shower", ("shower",),
     ("towel", "shampoo", "soap", "shower curtain", "bath mat", "shower head", "faucet")),
    ("pour a glass of water from the kitchen tap", ("glass", "faucet|sink"),
     ("kitchen counter", "refrigerator", "kitchen cabinet")),
    ("warm up the living room by the fireplace", ("fireplace",),
     ("couch", "armchair", "blanket")),
)  # fmt: skip
"""Looked at while the reasoner was improved for this style: a development set."""

HELD_APART: tuple[Case, ...] = (
    ("prepare a bubble bath", ("bathtub",),
     ("faucet", "soap", "towel", "candle", "bath mat", "shampoo")),
    ("clean up the kitchen after cooking", ("kitchen counter|sink",),
     ("stove", "sink", "kitchen counter", "trash can", "dishwasher", "cloth", "paper towel",
      "kitchen cabinet", "plate", "pot")),
    ("fix a snack from the fridge", ("refrigerator",),
     ("plate", "kitchen counter", "bowl", "microwave", "knife", "cutting board")),
    ("get dressed for the day", ("clothes|wardrobe|closet|dresser",),
     ("mirror", "shoe", "hanger", "chest of drawers", "bed")),
    ("brush your teeth before bed", ("sink",),
     ("toothbrush", "toothpaste", "cup", "mirror", "faucet", "towel")),
    ("relax on the sofa and listen to music", ("couch|sofa", "speaker|radio"),
     ("pillow", "blanket", "remote control", "lamp")),
    ("load the dishwasher", ("dishwasher",),
     ("plate", "bowl", "cup", "glass", "sink", "kitchen counter")),
    ("put the dirty clothes in the hamper", ("clothes", "laundry basket|laundry hamper|basket"), ()),
    ("boil water for pasta", ("pot", "stove"), ("sink", "faucet", "kettle", "kitchen counter")),
    ("wipe down the dining table after the meal", ("dining table",),
     ("cloth", "paper towel", "sink", "plate", "dining chair", "towel")),
    ("turn on the ceiling fan", ("ceiling fan|fan",), ("light switch",)),
    ("set up the laptop to answer emails", ("laptop|computer",),
     ("desk", "chair", "office chair", "desk lamp")),
    ("take a nap in the bedroom", ("bed",),
     ("pillow", "blanket", "curtain", "blinds", "lamp", "alarm clock")),
    ("bake a cake in the oven", ("oven",),
     ("bowl", "kitchen counter", "refrigerator", "plate", "tray")),
    ("dry the dishes with a towel", ("towel",),
     ("plate", "bowl", "cup", "glass", "sink", "kitchen cabinet", "dish rack")),
    ("clean the toilet", ("toilet",), ("toilet brush", "bucket", "cloth")),
    ("organize the bookshelf", ("bookshelf|shelf", "book"), ()),
    ("check the time on the wall clock", ("clock",), ()),
    ("wash the clothes and hang them to dry", ("washing machine", "clothes|hanger"),
     ("laundry basket", "detergent", "rack", "clothes dryer")),
    ("print a document for the meeting", ("printer",), ("computer", "laptop", "desk", "paper")),
    ("sit down at the table for breakfast", ("dining table|table", "chair"),
     ("plate", "bowl", "cup", "refrigerator", "toaster", "coffee machine")),
    ("put fresh flowers in a vase", ("vase", "flower"), ("sink", "faucet", "table", "dining table")),
    ("clean the bathtub", ("bathtub",), ("cloth", "bucket", "brush", "faucet", "shower")),
    ("close the blinds in the bedroom", ("blinds",), ("window", "curtain")),
    ("make a smoothie in the blender", ("blender",),
     ("refrigerator", "cup", "glass", "kitchen counter", "bowl of fruit")),
    ("lay out the bath mat and a towel before the shower", ("bath mat", "towel"), ("shower",)),
    ("wash your face in the morning", ("sink",), ("towel", "soap", "mirror", "faucet")),
    ("store the vacuum cleaner in the closet", ("vacuum cleaner", "closet|cabinet|wardrobe"), ()),
    ("warm your hands by the radiator", ("radiator|heater",), ()),
    ("pack a bag for a trip", ("bag|backpack|suitcase",),
     ("clothes", "wardrobe", "closet", "shoe", "dresser")),
    ("throw the used paper towels in the bin", ("paper towel", "trash can"), ()),
    ("watch the news on the TV in the bedroom", ("tv",), ("remote control", "bed", "pillow")),
)  # fmt: skip
"""Written together with `DEV`, before any result; measured only to report: held apart."""

HOUSES = 12
"""How many real houses the check uses."""
MIN_OBJECTS = 150
"""Houses with fewer annotated objects are left out (partly annotated scans)."""


def find_inventories(path: str | os.PathLike | None = None) -> Path | None:
    """The folder of HM3D inventories: `path`, $ASHITA_HM3D_INVENTORIES, or shared/data in or up
    to two folders above the repository; None when none is found."""
    candidates = [path, os.environ.get("ASHITA_HM3D_INVENTORIES")]
    candidates += [
        base / "shared" / "data" / "hm3d_inventories" for base in (_REPO, *_REPO.parents[:2])
    ]
    for candidate in candidates:
        if candidate and Path(candidate).is_dir() and any(Path(candidate).glob("*.json")):
            return Path(candidate)
    return None


def read_inventory(path: Path) -> list[str]:
    """One house's object labels (underscores as spaces), in the file's order."""
    data = json.loads(path.read_text())
    return [str(label).replace("_", " ") for _, label in data.values()]


def pick_houses(folder: Path, count: int = HOUSES, min_objects: int = MIN_OBJECTS) -> list[Path]:
    """`count` houses, deterministically: those with at least `min_objects` objects, in name
    order, every k-th."""
    files = sorted(folder.glob("*.json"))
    big = [f for f in files if len(json.loads(f.read_text())) >= min_objects]
    if not big:
        return []
    step = max(len(big) // count, 1)
    return big[::step][:count]


def scene_names(labels: Sequence[str], encoder, wordbank) -> tuple[str, ...]:
    """What the pipeline sees of a house of ground-truth primitives: each label's text embedding
    named by its nearest word-bank name, structure words left out (`scene_vocabulary`)."""
    import numpy as np

    from ashita.text.vocab import STRUCTURE_WORDS

    unique = sorted(set(labels))
    if not unique:
        return ()
    features = np.asarray(encoder.encode(unique), dtype=np.float32)
    names = {row[0][0] for row in wordbank.nearest(features, 1) if row}
    return tuple(sorted(n for n in names if n.lower() not in STRUCTURE_WORDS))


def is_named(target: str, name: str) -> bool:
    """Whether a step's target is an object `name` names: the same name, the same kind, or a kind
    of it ("table lamp" is a "lamp")."""
    from ashita.text.kinds import is_a, kind_of

    if target == name:
        return True
    kind = kind_of(name)
    if kind is None:
        return False
    return kind_of(target) == kind or is_a(target, kind)


def _groups(need: Iterable[str]) -> list[tuple[str, ...]]:
    return [tuple(g.split("|")) for g in need]


def holds(scene: Sequence[str], need: Iterable[str]) -> bool:
    """Whether a scene's names hold an object of every needed group."""
    return all(any(is_named(s, n) for s in scene for n in group) for group in _groups(need))


def score_case(targets: Sequence[str], need: Sequence[str], may: Sequence[str]) -> dict[str, int]:
    """Counts of one (task, house) pair: needed groups, those covered, steps, right steps, exact."""
    groups = _groups(need)
    allowed = [n for g in groups for n in g] + list(may)
    covered = sum(any(is_named(t, n) for t in targets for n in g) for g in groups)
    right = sum(any(is_named(t, n) for n in allowed) for t in targets)
    return {
        "needed": len(groups),
        "covered": covered,
        "steps": len(targets),
        "right": right,
        "exact": int(covered == len(groups) and right == len(targets) and len(targets) > 0),
    }


def summary(counts: Iterable[Mapping[str, int]]) -> dict[str, float]:
    """need recall, step precision, exact share over (task, house) pairs, and their number."""
    rows = list(counts)
    total = {k: sum(r[k] for r in rows) for k in ("needed", "covered", "steps", "right", "exact")}
    return {
        "need_recall": total["covered"] / max(total["needed"], 1),
        "step_precision": total["right"] / max(total["steps"], 1),
        "exact": total["exact"] / max(len(rows), 1),
        "pairs": float(len(rows)),
    }


def targets_of(llm, text: str, scene: Sequence[str]) -> list[str]:
    """Each subtask's target in the pipeline's initial hierarchy of `text` over `scene`."""
    from ashita.hierarchy.refine import initial_hierarchy

    hierarchy = initial_hierarchy([text], llm, scene)
    return [sub.items[0].name for task in hierarchy.tasks for sub in task.subtasks if sub.items]


def evaluate(
    cases: Sequence[Case], scenes: Mapping[str, Sequence[str]], llm, show: bool = False
) -> tuple[dict[str, float], int]:
    """The summary of `cases` over the houses holding their needs, and how many tasks no house
    holds."""
    rows, unheld = [], 0
    for text, need, may in cases:
        houses = [h for h, names in scenes.items() if holds(names, need)]
        unheld += not houses
        for house in houses:
            targets = targets_of(llm, text, scenes[house])
            row = score_case(targets, need, may)
            rows.append(row)
            if show:
                mark = "ok " if row["exact"] else "-- "
                print(f"{mark}{house[:5]} {text!r}: {targets}")
    return summary(rows), unheld


def build_scenes(folder: Path, count: int = HOUSES) -> dict[str, tuple[str, ...]]:
    """The picked houses' word-bank names with the default encoder."""
    from ashita.backends.embedding import make_encoder
    from ashita.hierarchy.wordbank import WordBank

    encoder = make_encoder()
    bank = WordBank.build(encoder)
    return {
        p.stem: scene_names(read_inventory(p), encoder, bank) for p in pick_houses(folder, count)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inventories", help="folder of HM3D inventories (one JSON per house)")
    parser.add_argument("--houses", type=int, default=HOUSES, help="how many houses (default 12)")
    parser.add_argument("--show", choices=("dev", "held", "all"), help="print each pair's targets")
    args = parser.parse_args(argv)
    folder = find_inventories(args.inventories)
    if folder is None:
        print(
            "published_tasks: error: no HM3D inventories found (--inventories DIR)", file=sys.stderr
        )
        return 2
    from ashita.backends.llm import make_llm

    scenes = build_scenes(folder, args.houses)
    llm = make_llm("offline")
    print(f"{len(scenes)} houses: {', '.join(scenes)}")
    for name, cases, key in (("development", DEV, "dev"), ("held apart", HELD_APART, "held")):
        result, unheld = evaluate(cases, scenes, llm, show=args.show in (key, "all"))
        print(
            f"{name}, {len(cases)} tasks, {int(result['pairs'])} task-house pairs "
            f"({unheld} tasks no house holds): need recall {100 * result['need_recall']:.1f} %, "
            f"step precision {100 * result['step_precision']:.1f} %, "
            f"exact {100 * result['exact']:.1f} %"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
