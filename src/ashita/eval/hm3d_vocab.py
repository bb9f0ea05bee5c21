"""How much of real homes' vocabulary the word bank names: HM3D-Semantics synonyms, junk and
structural labels, and the coverage measure (`benchmarks/wordbank_coverage.py` reports it).

This is evaluation data, not used at run time; the runtime bank is `ashita.hierarchy.wordbank`.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

from ashita.errors import FormatError
from ashita.hierarchy.wordbank import load_wordbank
from ashita.text.vocab import STRUCTURE_WORDS, match_key

# HM3D-Semantics label (normalised) -> the bank name a person would use for that same object:
# spelling variants, other names of one thing, annotators' qualifiers, and modifiers that leave the
# kind of object unchanged. Never a broader category or a merely related word ("board", "display",
# "frame" and "product" stay uncovered), so that `coverage` does not overstate what the bank names.
HM3D_SYNONYMS: dict[str, str] = {
    # spelling and compounding variants
    "trashcan": "trash can",
    "flowerpot": "flower pot",
    "pouffe": "pouf",
    "showerhead": "shower head",
    "tool box": "toolbox",
    "table cloth": "tablecloth",
    "bath tub": "bathtub",
    "bathmat": "bath mat",
    "iron board": "ironing board",
    "beanbag chair": "bean bag chair",
    "beanbag": "bean bag chair",
    "recycle bin": "recycling bin",
    "dustbin": "trash can",
    "bedframe": "bed frame",
    "highchair": "high chair",
    "hair brush": "hairbrush",
    "cook book": "cookbook",
    "mantle": "fireplace mantel",
    "punchbag": "punching bag",
    "bathroom mat": "bath mat",
    "bathroom rug": "bath mat",
    "air refresher": "air freshener",
    "bed stand": "nightstand",
    # the same object under another name
    "tap": "faucet",
    "computer chair": "office chair",
    "pc tower": "computer tower",
    "lamp table": "side table",
    "bed comforter": "comforter",
    "place mat": "placemat",
    "shower rod": "shower curtain rod",
    "shower curtain bar": "shower curtain rod",
    "dinner table": "dining table",
    "dinner chair": "dining chair",
    "pool stick": "billiard cue",
    "fishing pole": "fishing rod",
    "copier machine": "copier",
    "workout bike": "exercise bike",
    "clothes hamper": "laundry hamper",
    "wifi router": "router",
    "lighting fixture": "light fixture",
    "ceiling fixture": "light fixture",
    "garage door motor": "garage door opener",
    "garage door opener motor": "garage door opener",
    "dishrag": "dishcloth",
    "washing powder": "laundry detergent",
    "motion detector": "motion sensor",
    "folded chair": "folding chair",
    "eyeglasses": "glasses",
    "measuring tape": "tape measure",
    "roomba": "robot vacuum",
    "jacuzzi": "hot tub",
    "baby changing table": "changing table",
    "baby changing station": "changing table",
    "keyboard piano": "electric piano",
    "piano stool": "piano bench",
    "sitting bench": "bench",
    "soap dish": "soap holder",
    "bowl of fruit": "fruit bowl",
    "shower bench": "shower seat",
    "gym mat": "exercise mat",
    "tv": "television",
    "led tv": "television",
    "wall tv": "television",
    "fridge": "refrigerator",
    "easy chair": "armchair",
    "bar chair": "bar stool",
    "decor": "decoration",
    "figure": "figurine",
    "mouse": "computer mouse",
    "cooker": "stove",
    "oven and stove": "stove",
    "sunbed": "sun lounger",
    "lounger": "sun lounger",
    "flatware": "cutlery",
    "cuddly toy": "stuffed animal",
    "laundry machine": "washing machine",
    "washer": "washing machine",
    "washing machine and dryer": "washer and dryer",
    "toilet paper dispenser": "toilet paper holder",
    "wall toilet paper": "toilet paper",
    "fire detector": "smoke detector",
    "smoke alarm": "smoke detector",
    "socket": "power outlet",
    "outlet": "power outlet",
    "electric outlet": "power outlet",
    "switch": "light switch",
    "ventilation hood": "range hood",
    "kitchen extractor": "range hood",
    "air conditioning": "air conditioner",
    "ventilation": "vent",
    "ceiling vent": "vent",
    "ceiling pipe": "pipe",
    "ceiling molding": "molding",
    "paneling": "wall panel",
    "doorpost": "door frame",
    "window glass": "window pane",
    "ceiling window": "skylight",
    "sliding glass door": "sliding door",
    "window curtain": "curtain",
    "curtain bar": "curtain rod",
    "window shutter": "shutter",
    "shelving": "shelving unit",
    "storage shelving": "shelving unit",
    "book rack": "bookshelf",
    "bed table": "nightstand",
    "bedside cabinet": "nightstand",
    "wash cabinet": "sink cabinet",
    "shoe case": "shoe cabinet",
    "cabinet drawer": "drawer",
    "kitchen cabinet door": "cabinet door",
    "kitchen top": "countertop",
    "worktop": "countertop",
    "kitchen lower cabinet": "kitchen cabinet",
    "kitchen cabinet lower": "kitchen cabinet",
    "bath cabinet": "bathroom cabinet",
    "bath sink": "bathroom sink",
    "bath faucet": "faucet",
    "bath tap": "faucet",
    "bath": "bathtub",
    "shower tub": "bathtub",
    "shower cabin": "shower stall",
    "shower hose head": "shower head",
    "shower dial": "shower handle",
    "shower bar": "shower rail",
    "shower soap shelf": "shower shelf",
    "clothes hanger rod": "closet rod",
    "knife holder": "knife block",
    "wall sign": "sign",
    "exit sign": "sign",
    "art frame": "picture frame",
    "painting frame": "picture frame",
    "wall hanging decoration": "wall hanging",
    "flower stand": "plant stand",
    "footrest": "footstool",
    "lace doily": "doily",
    "box of tissues": "tissue box",
    "box of tissue": "tissue box",
    "can of paint": "paint can",
    "bottle of detergent": "detergent bottle",
    "bottle of soap": "soap bottle",
    "pile of magazines": "magazine",
    "stack of magazines": "magazine",
    "stack of clothes": "pile of clothes",
    "audio cables": "cable",
    "electric box": "electrical box",
    "electricity box": "electrical box",
    # a modifier (place, use, size) that leaves the kind of object unchanged
    "decorative plant": "plant",
    "kitchen decoration": "decoration",
    "bathroom towel": "towel",
    "decorative vase": "vase",
    "decorative lamp": "lamp",
    "decorative quilt": "quilt",
    "decorative dinnerware": "dinnerware",
    "antique clock": "clock",
    "statue art": "statue",
    "art statue": "statue",
    "elephant sculpture": "sculpture",
    "dog leash": "leash",
    "bicycle helmet": "helmet",
    "stack of cds": "cd",
    "cans of paint": "paint can",
    "bottles of wine": "wine bottle",
    "basket of something": "basket",
    # annotators' room qualifiers ("cabinet__otherroom")
    "cabinet otherroom": "cabinet",
    "countertop otherroom": "countertop",
    "window outside": "window",
}

# Labels that name no kind of object; `coverage` can leave them out of the denominator.
JUNK_LABELS: frozenset[str] = frozenset(
    {
        "art clutter",
        "cabinet clutter",
        "cabinet w clutter",
        "cabinet w cluttered art",
        "cleaning clutter",
        "clutter",
        "countertop item",
        "desk clutter",
        "gap",
        "identifier",
        "information",
        "item",
        "junk",
        "kitchen countertop item",
        "l",
        "material",
        "misc",
        "object",
        "product",
        "shelf clutter",
        "shelf with clutter",
        "storage",
        "storage space",
        "stuff",
        "surface",
        "thing",
        "unknown",
        "washing stuff",
    }
)

# Building structure rather than household items (reported separately by the benchmark).
STRUCTURAL_LABELS: frozenset[str] = STRUCTURE_WORDS | frozenset(
    {
        "air duct",
        "air vent",
        "air vent installation",
        "attic door",
        "attic hatch",
        "balcony railing",
        "banister",
        "baseboard",
        "bathroom floor",
        "beam",
        "bedroom ceiling",
        "ceiling",
        "ceiling door",
        "ceiling molding",
        "ceiling pipe",
        "ceiling vent",
        "ceiling window",
        "chimney",
        "closet door",
        "closet mirror wall",
        "column",
        "cornice",
        "door",
        "door frame",
        "door window",
        "door window frame",
        "doorpost",
        "drywall board",
        "elevator",
        "elevator door",
        "exhaust pipe",
        "exhibition window",
        "fireplace wall",
        "floor",
        "floor vent",
        "garage door",
        "glass door",
        "hatch",
        "heater piping",
        "kitchen wall",
        "molding",
        "paneling",
        "partition",
        "patio floor",
        "pillar",
        "pipe",
        "plumbing",
        "railing",
        "roof",
        "sink pipe",
        "skylight",
        "sliding door",
        "sliding glass door",
        "stair handle",
        "staircase",
        "stairs",
        "stone support structure",
        "support beam",
        "tile",
        "vent",
        "ventilation",
        "wall",
        "wall board",
        "wall detail",
        "wall panel",
        "wall post",
        "wall top",
        "window",
        "window door",
        "window frame",
        "window glass",
        "window outside",
    }
)


class Coverage(NamedTuple):
    """How much of a labelled vocabulary a word bank names (unpacks as a 3-tuple)."""

    instance_share: float
    """Share of instances whose label (or a listed synonym) the bank holds."""
    label_share: float
    """Share of distinct labels the bank holds."""
    missing_top: tuple[tuple[str, int], ...]
    """Uncovered labels with their instance counts, most frequent first."""


def coverage(
    labels_with_counts: Mapping[str, int] | Iterable[tuple[str, int]],
    synonyms: Mapping[str, str] | None = None,
    *,
    bank: Sequence[str] | None = None,
    exclude: Iterable[str] = (),
    top: int = 20,
) -> Coverage:
    """Share of instances and of labels that `bank` (default: the shipped list) names.

    A label is covered when its match key (normalised, last word singular) is a bank name's key, or
    when `synonyms` (default `HM3D_SYNONYMS`) maps it to a name the bank holds. Labels in `exclude`
    leave the denominator. Labels that normalise to the same key are merged and their counts added.
    """
    synonyms = HM3D_SYNONYMS if synonyms is None else synonyms
    bank_keys = {match_key(name) for name in (load_wordbank() if bank is None else bank)}
    synonym_keys = {match_key(label): match_key(name) for label, name in synonyms.items()}
    excluded = {match_key(label) for label in exclude}
    items = (
        labels_with_counts.items()
        if isinstance(labels_with_counts, Mapping)
        else labels_with_counts
    )
    counts: dict[str, int] = {}
    spelling: dict[str, str] = {}
    for label, count in items:
        if count < 0:
            raise ValueError(f"label '{label}' has a negative count {count}")
        key = match_key(label)
        if key in excluded:
            continue
        counts[key] = counts.get(key, 0) + int(count)
        spelling.setdefault(key, str(label))
    if not counts or sum(counts.values()) == 0:
        raise ValueError("coverage needs at least one label with a positive count")
    covered = {
        key for key in counts if key in bank_keys or synonym_keys.get(key, "\0") in bank_keys
    }
    total = sum(counts.values())
    missing = sorted(
        ((spelling[key], n) for key, n in counts.items() if key not in covered),
        key=lambda pair: (-pair[1], pair[0]),
    )
    return Coverage(
        instance_share=sum(counts[key] for key in covered) / total,
        label_share=len(covered) / len(counts),
        missing_top=tuple(missing[:top]),
    )


def load_label_counts(path: str | os.PathLike) -> dict[str, int]:
    """Label -> instance count from a TSV with a header holding `label` and `instances` columns."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    with path.open(encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle, delimiter="\t")
        if not reader.fieldnames or not {"label", "instances"} <= set(reader.fieldnames):
            raise FormatError(f"{path}: header must name the columns 'label' and 'instances'")
        counts: dict[str, int] = {}
        for line, row in enumerate(reader, start=2):
            try:
                count = int(row["instances"])
            except (TypeError, ValueError):
                raise FormatError(f"{path}: line {line}: instances is not an integer") from None
            if count < 0 or not row["label"]:
                raise FormatError(f"{path}: line {line}: empty label or negative count")
            counts[row["label"]] = counts.get(row["label"], 0) + count
    if not counts:
        raise FormatError(f"{path}: holds no labels")
    return counts
