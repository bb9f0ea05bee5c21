"""The one text vocabulary of ashita: how names are normalised, made singular and stemmed, and which
words name building structure rather than household items.

Two normal forms, for two uses:

- `normalise_name`: lower case, underscores as spaces, single spaces ("Kitchen_Sink " ->
  "kitchen sink"). Names are stored and compared in this form (word bank, context grounding,
  benchmark labels).
- `normalise_words`: the same, keeping only runs of letters and digits ("coffee-table!" ->
  "coffee table"), for matching free text word by word (the offline reasoner).

Two reductions of a word, deliberately different:

- `singular`: a plural ending only, with a list of plural-only nouns ("glasses" stay "glasses");
  `match_key` applies it to a name's last word. Used to decide that two labels name one thing.
- `stem`: a coarse content stem (plural, "-ing", "-ed", final "e" dropped), used to compare the
  content words of task texts ("setting" ~ "set", "dishes" ~ "dish").
"""

from __future__ import annotations

import re

STRUCTURE_WORDS: frozenset[str] = frozenset(
    {"wall", "floor", "ceiling", "door", "window", "doorway", "stairs", "beam", "pillar"}
)
"""Building structure that is never an item of a task (refinement and the baselines drop these)."""

STOP_WORDS: frozenset[str] = frozenset(
    "a an the and or of for to in on at by with from into onto off out up down over under about "
    "this that these those it its my your our their his her some any all each every one ones "
    "get got do does doing done go going please then so just also be is are there here "
    "quick quickly fast brief short simple little bit".split()
)
"""Words that carry no content when matching task texts (the offline reasoner's stop list)."""

ROOM_NAMES: tuple[str, ...] = (
    "bathroom", "bedroom", "kitchen", "living room", "dining room", "utility room", "laundry room",
    "television room", "exercise room", "storage room", "childs room", "playroom", "nursery",
    "office", "study", "closet", "corridor", "hallway", "hall", "entryway", "lounge", "garage",
    "basement", "attic", "pantry", "garden", "porch", "balcony", "guest room", "spare room",
    "washroom", "toilet room",
)  # fmt: skip
"""Room names (bddl's room types, `generated_data/allowed_room_types.csv`, plus common synonyms)."""

RANK_WORDS: dict[str, int] = {
    "main": 0, "master": 0, "first": 0, "principal": 0, "largest": 0, "biggest": 0, "big": 0,
    "large": 0, "larger": 0, "bigger": 0, "second": 1, "third": 2, "fourth": 3, "guest": -1,
    "spare": -1, "smallest": -1, "small": -1, "smaller": -1, "little": -1,
}  # fmt: skip
"""Room modifiers that pick one room of a kind by its rank in size (0 the largest, -1 the
smallest): "the main bathroom" is the largest bathroom, "the guest bedroom" the smallest bedroom."""

SIZE_WORDS: frozenset[str] = frozenset(
    {
        "largest",
        "biggest",
        "big",
        "large",
        "larger",
        "bigger",
        "smallest",
        "small",
        "smaller",
        "little",
    }
)
"""Rank words that may describe what follows the room word instead ("the small bathroom mirror")."""

ROOM_MODIFIERS: tuple[str, ...] = (
    *RANK_WORDS, "upstairs", "downstairs", "kids", "childrens", "other",
)  # fmt: skip
"""Words that pick one room among several of a kind ("the guest bathroom"): the rank words and
others ("the upstairs bathroom")."""

PLURAL_ONLY: frozenset[str] = frozenset(
    {
        "binoculars",
        "clothes",
        "glasses",
        "jeans",
        "news",
        "pajamas",
        "pants",
        "pliers",
        "scissors",
        "series",
        "shorts",
        "sunglasses",
        "tongs",
    }
)
"""Words whose final "s" is not a plural ending ("glasses" are not several glasses)."""

_ALNUM = re.compile(r"[a-z0-9]+")
_LETTERS = re.compile(r"[a-z]+")


def normalise_name(text: str) -> str:
    """Lower case, underscores as spaces, single spaces: the form names are stored and compared in."""
    return " ".join(str(text).replace("_", " ").lower().split())


def normalise_words(text: str) -> str:
    """Lower-case runs of letters and digits joined by single spaces ("Coffee-Table" -> "coffee table")."""
    return " ".join(_ALNUM.findall(str(text).lower().replace("_", " ")))


def singular(word: str) -> str:
    """The singular of one lower-case word ("knives" -> "knife"); plural-only nouns stay as they are."""
    if word in PLURAL_ONLY or len(word) <= 3:
        return word
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith("ives"):
        return word[:-3] + "fe"
    if word.endswith("lves"):
        return word[:-3] + "f"
    if word.endswith(("ches", "shes", "sses", "xes", "zes")):
        return word[:-2]
    if word.endswith("s") and not word.endswith(("ss", "us", "is")):
        return word[:-1]
    return word


def match_key(text: str) -> str:
    """Normalised name with its last word made singular: "Stack_of_Papers" -> "stack of paper"."""
    words = normalise_name(text).split(" ")
    words[-1] = singular(words[-1])
    return " ".join(words)


def stem(word: str) -> str:
    """Coarse content stem of one lower-case word: "setting" -> "set", "dishes" -> "dish"."""
    if len(word) > 4 and word.endswith("ies"):
        word = word[:-3] + "y"
    elif len(word) > 4 and word.endswith(("ches", "shes", "sses", "xes")):
        word = word[:-2]
    elif len(word) > 3 and word.endswith("s") and not word.endswith("ss"):
        word = word[:-1]
    for suffix in ("ing", "ed"):
        if len(word) > len(suffix) + 3 and word.endswith(suffix):
            word = word[: -len(suffix)]
            if len(word) > 3 and word[-1] == word[-2]:
                word = word[:-1]
            break
    if len(word) > 3 and word.endswith("e"):
        word = word[:-1]
    return word


def stemmed_words(text: str) -> list[str]:
    """The stems of the letter runs of `text`, in order."""
    return [stem(w) for w in _LETTERS.findall(str(text).lower().replace("_", " "))]


def content_words(text: str) -> frozenset[str]:
    """Stems of the words of `text` that carry content (no stop words, no single letters)."""
    return frozenset(w for w in stemmed_words(text) if w not in STOP_WORDS and len(w) > 1)


def is_structure(name: str) -> bool:
    """Whether a name (any case or spelling with underscores) is a building-structure word."""
    return normalise_name(name) in STRUCTURE_WORDS


_MODIFIERS = "|".join(ROOM_MODIFIERS)
_ROOMS = "|".join(sorted(ROOM_NAMES, key=len, reverse=True))
_LOCATION = re.compile(
    rf"\b(?:in|inside)\s+(?:the|my|our|a|your)\s+(?:(?:{_MODIFIERS})\s+)*(?:{_ROOMS})s?\b"
)


def strip_location(text: str) -> str:
    """`text` without its room adjuncts ("brush my teeth in the guest bathroom" -> "brush my teeth"):
    where a task is done says little about what it is, and a room word otherwise draws the match to
    whatever activity names that room. A room that is the object ("clean the bathroom") stays, and
    so does the whole text when nothing else would be left."""
    out = " ".join(_LOCATION.sub(" ", text.lower()).split())
    return out if content_words(out) else text
