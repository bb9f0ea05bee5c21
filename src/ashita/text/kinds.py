"""Kinds of household objects: which names denote the same kind of thing, and what is a kind of what.

A *kind* is a WordNet synset id as used by BEHAVIOR-1K's `bddl` package ("cup.n.01"). The tables
(`kinds_bddl.json`, derived by `tools/build_knowledge.py` from bddl 3.6.0, MIT licence) give

- `names`: bddl's object categories in everyday words ("trash can" -> "ashcan.n.01"),
- `lemmas`: each synset's own word ("ashcan.n.01" -> "ashcan"),
- `parents`: the synset hierarchy (hypernyms).

On top of them, a short hand-written table (`_ALIASES`, in this file) adds colloquial and British
names that WordNet files elsewhere or not at all ("telly", "bin", "tap", "couch"), and `_MERGED`
folds a few synsets that a household task treats as one kind ("mug" is a cup). Names of the word
bank (`hierarchy/wordbank.txt`) and the HM3D labels it maps (`HM3D_SYNONYMS`) resolve through the
same steps; a compound the tables do not hold resolves through its head noun ("dining chair" is a
kind of "chair": `kind_of` gives the chair's kind, `exact_kind_of` None).

API: `kind_of(name)`, `same_kind(a, b)`, `is_a(name, kind)`, `synonyms(name)`, `kind_name(kind)`,
`prefer_scene_name(name, scene_names)`. Everything is deterministic and offline.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Iterable, Sequence
from importlib import resources

from ashita.text.vocab import normalise_words, singular

KINDS_RESOURCE = "kinds_bddl.json"

# Hand-written: everyday name -> the name bddl's tables know it by (provenance: this file).
_ALIASES: dict[str, str] = {
    "telly": "television receiver",
    "tv": "television receiver",
    "television": "television receiver",
    "tv set": "television receiver",
    "bin": "trash can",
    "rubbish bin": "trash can",
    "garbage can": "trash can",
    "garbage bin": "trash can",
    "waste bin": "trash can",
    "wastebasket": "trash can",
    "dustbin": "trash can",
    "trashcan": "trash can",
    "tap": "faucet",
    "couch": "sofa",
    "settee": "sofa",
    "fridge": "refrigerator",
    "cupboard": "cabinet",
    "bookshelf": "bookcase",
    "chest of drawers": "dresser",
    "bedside table": "nightstand",
    "night table": "nightstand",
    "end table": "side table",
    "remote": "remote control",
    "coffee machine": "coffee maker",
    "washing machine": "washer",
    "drinking glass": "glass",
    "tumbler": "glass",
    "clothes": "clothing",
    "laundry basket": "hamper",
    "teakettle": "kettle",
    "hob": "stove",
    "cooker": "stove",
    "mobile phone": "cell phone",
    "cellphone": "cell phone",
    "phone": "telephone",
    "washbasin": "sink",
    "wash basin": "sink",
    "vacuum cleaner": "vacuum",
    "hoover": "vacuum",
    "stovetop": "stove",
    "cooktop": "stove",
    "speaker": "loudspeaker",
    "glasses": "eyeglasses",
    "photo": "photograph",
    "plush toy": "teddy bear",
    "stuffed animal": "teddy bear",
    "soft toy": "teddy bear",
    "bedding": "bedclothes",
    "headphones": "headset",
    "kitchen island": "counter",
    "handbag": "bag",
    "flower pot": "plant pot",
    "flowerpot": "plant pot",
    "planter": "plant pot",
    "coffee pot": "coffeepot",
    "purse": "bag",
    "picture": "painting",
    "painting": "painting",
    "carpet": "rug",
    "duvet": "comforter",
    "sofa bed": "sofa",
    "lavatory": "toilet",
    "loo": "toilet",
    "wc": "toilet",
    "bath": "bathtub",
    "tub": "bathtub",
    "monitor": "monitor",
    "computer screen": "monitor",
    "screen": "monitor",
    "nightlight": "night light",
    "coat rack": "coatrack",
    "hall stand": "hallstand",
}
# Hand-written: WordNet kinds bddl's tables lack (name -> (synset, parent synset)).
_EXTRA_KINDS: dict[str, tuple[str, str]] = {
    "remote control": ("remote_control.n.01", "device.n.01"),
    "dresser": ("dresser.n.01", "furniture.n.01"),
    "tv stand": ("tv_stand.n.01", "furniture.n.01"),
    "doormat": ("doormat.n.02", "mat.n.01"),
    "loveseat": ("love_seat.n.01", "sofa.n.01"),
    "recliner": ("recliner.n.01", "armchair.n.01"),
    "washcloth": ("washcloth.n.01", "towel.n.01"),
    "dishcloth": ("dishcloth.n.01", "piece_of_cloth.n.01"),
    "comforter": ("comforter.n.01", "bedclothes.n.01"),
}
# Hand-written: synsets a household task treats as the same kind (folded onto the second).
_MERGED: dict[str, str] = {
    "mug.n.04": "cup.n.01",
    "teacup.n.02": "cup.n.01",
    "coffee_cup.n.01": "cup.n.01",
    "electric_refrigerator.n.01": "refrigerator.n.01",
    "photograph.n.01": "painting.n.01",
    "light.n.02": "lamp.n.01",  # "switch on the bathroom light": the lamp
    "lamp.n.02": "lamp.n.01",  # WordNet's table and floor lamps are furniture; a task's lamps
}
# Synsets too general to make two things the same kind.
_GENERAL_DEPTH = 3
"""`same_kind` accepts a hypernym at most this many levels above the other kind."""
_ABSTRACT_ROOTS = frozenset({"abstraction.n.06", "psychological_feature.n.01", "attribute.n.02"})


_normal = normalise_words
_singular = singular


@functools.lru_cache(maxsize=1)
def _tables() -> tuple[dict[str, str], dict[str, tuple[str, ...]], dict[str, str]]:
    """(name -> synset, synset -> parents, synset -> readable name)."""
    raw = json.loads((resources.files("ashita.text") / KINDS_RESOURCE).read_text(encoding="utf-8"))
    parents = {s: tuple(p) for s, p in raw["parents"].items()}
    for synset, parent in _EXTRA_KINDS.values():
        parents[synset] = (parent,)
    lemmas: dict[str, str] = raw["lemmas"]

    def abstract(synset: str) -> bool:
        seen, todo = set(), [synset]
        while todo:
            s = todo.pop()
            if s in _ABSTRACT_ROOTS:
                return True
            if s not in seen:
                seen.add(s)
                todo.extend(parents.get(s, ()))
        return False

    names: dict[str, str] = {}
    for name, synset in sorted(raw["names"].items()):
        if "  " not in name:  # "cooked  diced  x": a state of x, not a name of it
            names[name] = synset
    for name, (synset, _) in _EXTRA_KINDS.items():
        names[name] = synset
    by_lemma: dict[str, list[str]] = {}
    for synset, lemma in lemmas.items():
        if re.fullmatch(r"[a-z ]+", lemma) and re.fullmatch(r"[a-z_]+\.n\.\d+", synset):
            by_lemma.setdefault(lemma, []).append(synset)
    for lemma, synsets in sorted(by_lemma.items()):
        if lemma in names:
            continue
        concrete = [s for s in synsets if not abstract(s)] or synsets
        names[lemma] = min(concrete, key=lambda s: (int(s.rsplit(".", 1)[1]), s))
    readable: dict[str, str] = {}
    for name, synset in sorted(
        names.items(), key=lambda ns: (len(ns[0].split()), len(ns[0]), ns[0])
    ):
        readable.setdefault(synset, name)
    return names, parents, readable


def _lookup(key: str) -> str | None:
    names, _, _ = _tables()
    for candidate in (
        key,
        " ".join([*key.split()[:-1], _singular(key.split()[-1])]) if key else key,
    ):
        if not candidate:
            continue
        alias = _ALIASES.get(candidate)
        if alias is not None and alias in names:
            return names[alias]
        if candidate in names:
            return names[candidate]
    return None


@functools.lru_cache(maxsize=8192)
def exact_kind_of(name: str) -> str | None:
    """The kind a whole name denotes (no head-noun fallback), None when the tables lack it."""
    from ashita.eval.hm3d_vocab import HM3D_SYNONYMS  # lazy: only on a miss of the own tables

    key = _normal(name)
    if not key:
        return None
    synset = _lookup(key)
    if synset is None and key in HM3D_SYNONYMS:
        synset = _lookup(_normal(HM3D_SYNONYMS[key]))
    if synset is None:
        return None
    return _MERGED.get(synset, synset)


@functools.lru_cache(maxsize=8192)
def kind_of(name: str) -> str | None:
    """Canonical kind of an object name ("mug" -> "cup.n.01"), through its head noun if need be."""
    kind = exact_kind_of(name)
    if kind is not None:
        return kind
    words = _normal(name).split()
    for start in range(1, len(words)):
        kind = exact_kind_of(" ".join(words[start:]))
        if kind is not None:
            return kind
    return None


@functools.lru_cache(maxsize=8192)
def _hypernym_levels(kind: str) -> tuple[tuple[str, ...], ...]:
    """The kind and its hypernyms by distance: level 0 is (kind,), level d the hypernyms first
    reached after d steps up (breadth first, each once)."""
    _, parents, _ = _tables()
    levels: list[tuple[str, ...]] = [(kind,)]
    seen = {kind}
    while True:
        nxt = []
        for s in levels[-1]:
            for p in parents.get(s, ()):
                p = _MERGED.get(p, p)
                if p not in seen:
                    seen.add(p)
                    nxt.append(p)
        if not nxt:
            return tuple(levels)
        levels.append(tuple(nxt))


def ancestors(kind: str) -> tuple[str, ...]:
    """Hypernyms of a kind, nearest first (breadth first, each once)."""
    return tuple(s for level in _hypernym_levels(kind)[1:] for s in level)


def _depth_above(kind: str, ancestor: str) -> int | None:
    """How many levels `ancestor` is above `kind` (0: the same), if at most `_GENERAL_DEPTH`."""
    for depth, level in enumerate(_hypernym_levels(kind)[: _GENERAL_DEPTH + 1]):
        if ancestor in level:
            return depth
    return None


def _as_kind(kind_or_name: str) -> str | None:
    if re.fullmatch(r"[a-z_]+\.n\.\d+", kind_or_name):
        return _MERGED.get(kind_or_name, kind_or_name)
    return kind_of(kind_or_name)


def is_a(name: str, kind: str) -> bool:
    """Whether the object `name` is of `kind` (a synset id or an object name): "armchair" is a "chair"."""
    mine, other = kind_of(name), _as_kind(kind)
    if mine is None or other is None:
        return False
    return mine == other or other in ancestors(mine)


def same_kind(a: str, b: str) -> bool:
    """Whether names `a` and `b` can denote the same object: same kind, or one a close hypernym of
    the other ("table" / "coffee table"; not "furniture" / "cup")."""
    ka, kb = kind_of(a), kind_of(b)
    if ka is None or kb is None:
        return False
    if ka == kb:
        return True
    return _depth_above(ka, kb) is not None or _depth_above(kb, ka) is not None


def kind_name(kind: str) -> str:
    """Everyday name of a kind ("ashcan.n.01" -> "trash can")."""
    _, _, readable = _tables()
    kind = _MERGED.get(kind, kind)
    return readable.get(kind, kind.split(".")[0].replace("_", " "))


def synonyms(name: str) -> tuple[str, ...]:
    """Other names of `name`'s exact kind (tables and hand-written aliases), sorted; () if unknown."""
    kind = exact_kind_of(name)
    if kind is None:
        return ()
    names, _, _ = _tables()
    found = {n for n, s in names.items() if _MERGED.get(s, s) == kind}
    found |= {
        a
        for a, target in _ALIASES.items()
        if target in names and _MERGED.get(names[target], names[target]) == kind
    }
    found.discard(_normal(name))
    return tuple(sorted(found))


def prefer_scene_name(name: str, scene_names: Iterable[str]) -> str:
    """The scene's own name for the object `name` denotes: itself when the scene has it, else the
    scene name of the same exact kind, else of a close kind; `name` when none fits."""
    scene = list(dict.fromkeys(str(s) for s in scene_names))
    key = _normal(name)
    if any(_normal(s) == key for s in scene):
        return name
    mine = exact_kind_of(name)
    if mine is not None:
        exact = [s for s in scene if exact_kind_of(s) == mine]
        if exact:
            return exact[0]
    close = [s for s in scene if same_kind(name, s)]
    return close[0] if close else name


def kind_coverage(names: Sequence[str]) -> float:
    """Share of `names` that resolve to a kind (a measure for the word bank's labels)."""
    names = list(names)
    return sum(kind_of(n) is not None for n in names) / len(names) if names else 0.0
