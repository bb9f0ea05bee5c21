"""The household-activity knowledge the offline reasoner stands on (`knowledge/*.json`).

Format `ashita.knowledge/1`: `activities` (name, aliases, subtasks with items, main target first,
optional `source`), `items` (canonical name -> synonyms), `relevance` (item -> activity -> weight in
[0, 1] for items that serve an activity without being in one of its subtasks) and `places` (surfaces
and receptacles); an optional top-level `source` says where entries without their own come from.

Two files ship and are read together (`load_knowledge()`):
- `household.json`: written by hand from general household knowledge (source "hand-written"),
- `bddl.json`: derived by `tools/build_knowledge.py` from the BEHAVIOR-1K activity definitions of
  the `bddl` package (MIT licence); each activity's `source` is `bddl:<activity folder>`.
Where both know an activity name or item, the hand-written entry wins.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

from ashita.data.io import read_json, require
from ashita.data.schema import check_document

KNOWLEDGE_FORMAT = "ashita.knowledge/1"


@dataclass(frozen=True)
class KnownSubtask:
    """One step of a known activity and the items it needs (main target first)."""

    description: str
    items: tuple[str, ...]
    activity: str


@dataclass(frozen=True)
class Activity:
    """A household activity: its name, other phrasings, and its steps."""

    name: str
    aliases: tuple[str, ...]
    subtasks: tuple[KnownSubtask, ...]
    source: str = "hand-written"
    """Where the entry comes from: "hand-written", or "bddl:<activity>" (BEHAVIOR-1K)."""

    @property
    def texts(self) -> tuple[str, ...]:
        return (self.name, *self.aliases)

    @property
    def items(self) -> tuple[str, ...]:
        """Every item of its subtasks, first appearance order."""
        return tuple(dict.fromkeys(item for sub in self.subtasks for item in sub.items))


@dataclass(frozen=True)
class Knowledge:
    """Activities, items with synonyms, item-activity relevance and places, as loaded from a file."""

    activities: tuple[Activity, ...]
    synonyms: Mapping[str, tuple[str, ...]]
    """Canonical item name -> its synonyms."""
    relevance: Mapping[str, Mapping[str, float]]
    """Item -> activity name -> weight in [0, 1] (only relations beyond subtask membership)."""
    places: frozenset[str]
    source: str
    """The file it was read from."""
    digest: str
    """sha256 hex of the file's bytes (part of the offline reasoner's cache identity)."""

    def all_texts(self) -> list[str]:
        """Every task and subtask text in the file: activity names, aliases, subtask descriptions."""
        texts: list[str] = []
        for activity in self.activities:
            texts.extend(activity.texts)
            texts.extend(sub.description for sub in activity.subtasks)
        return texts

    def items(self) -> list[str]:
        """Canonical item names, sorted."""
        return sorted(self.synonyms)

    def subtasks(self) -> list[KnownSubtask]:
        """Every subtask of every activity, file order."""
        return [sub for activity in self.activities for sub in activity.subtasks]

    def activity(self, name: str) -> Activity:
        for activity in self.activities:
            if activity.name == name:
                return activity
        raise KeyError(name)

    def name_table(self) -> dict[str, str]:
        """Every item name and synonym (lower case) -> canonical item name."""
        table: dict[str, str] = {}
        for item, synonyms in self.synonyms.items():
            for name in (item, *synonyms):
                table[name.lower()] = item
        return table


KNOWLEDGE_FILES = ("household.json", "bddl.json")
"""The shipped knowledge files, in order of precedence."""


def default_knowledge_path() -> Path:
    """The hand-written file (the first of `KNOWLEDGE_FILES`)."""
    return default_knowledge_paths()[0]


def default_knowledge_paths() -> tuple[Path, ...]:
    base = resources.files("ashita.backends.llm") / "knowledge"
    return tuple(Path(str(base / name)) for name in KNOWLEDGE_FILES)


def load_knowledge(
    path: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
) -> Knowledge:
    """Read and check knowledge file(s) (default: every shipped file, merged)."""
    if path is None:
        paths: Sequence[str | os.PathLike] = default_knowledge_paths()
    elif isinstance(path, (str, os.PathLike)):
        paths = [path]
    else:
        paths = list(path)
    parts = [_load(str(Path(p).resolve())) for p in paths]
    return parts[0] if len(parts) == 1 else merge_knowledge(parts)


def merge_knowledge(parts: Sequence[Knowledge]) -> Knowledge:
    """One knowledge from several; an earlier part wins on shared activity names and item names."""
    activities: list[Activity] = []
    names: set[str] = set()
    synonyms: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    relevance: dict[str, Mapping[str, float]] = {}
    places: set[str] = set()
    for part in parts:
        for item, syns in part.synonyms.items():
            if item in synonyms:
                continue
            free = tuple(s for s in syns if s.lower() not in owner)
            if item.lower() in owner:
                continue  # a name another item already owns: the earlier file's meaning stands
            synonyms[item] = free
            for name in (item, *free):
                owner[name.lower()] = item
        for activity in part.activities:
            if activity.name in names:
                continue
            names.add(activity.name)
            activities.append(activity)
        for item, weights in part.relevance.items():
            relevance.setdefault(item, weights)
        places |= part.places
    # An item another file already owned under a synonym is renamed to its owner.
    fixed = []
    for activity in activities:
        subs = tuple(
            KnownSubtask(
                sub.description,
                tuple(dict.fromkeys(owner.get(i.lower(), i) for i in sub.items)),
                sub.activity,
            )
            for sub in activity.subtasks
        )
        fixed.append(Activity(activity.name, activity.aliases, subs, activity.source))
    digest = hashlib.sha256("+".join(p.digest for p in parts).encode()).hexdigest()
    return Knowledge(
        activities=tuple(fixed),
        synonyms=MappingProxyType(synonyms),
        relevance=MappingProxyType(relevance),
        places=frozenset(owner.get(p.lower(), p) for p in places),
        source="+".join(p.source for p in parts),
        digest=digest,
    )


@functools.lru_cache(maxsize=4)
def _load(path: str) -> Knowledge:
    raw = read_json(path)
    require(isinstance(raw, dict), path, "knowledge file must be a JSON object")
    require(
        raw.get("format") == KNOWLEDGE_FORMAT,
        path,
        f"format is {raw.get('format')!r}, expected {KNOWLEDGE_FORMAT!r}",
    )
    check_document(raw, "knowledge", path)
    items_raw = raw.get("items")
    require(isinstance(items_raw, dict) and items_raw, path, "'items' must be a non-empty object")
    synonyms: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    for item, syns in items_raw.items():
        require(_is_text(item), path, f"item name {item!r} must be a non-empty string")
        require(
            isinstance(syns, list) and all(_is_text(s) for s in syns),
            path,
            f"items['{item}'] must be a list of synonym strings",
        )
        for name in (item, *syns):
            key = name.lower()
            require(
                key not in owner,
                path,
                f"name '{name}' is used by both '{owner.get(key)}' and '{item}'",
            )
            owner[key] = item
        synonyms[item] = tuple(syns)

    file_source = raw.get("source", "hand-written")
    require(_is_text(file_source), path, "'source' must be a non-empty string")
    acts_raw = raw.get("activities")
    require(isinstance(acts_raw, list) and acts_raw, path, "'activities' must be a non-empty list")
    activities: list[Activity] = []
    for k, act in enumerate(acts_raw):
        where = f"activities[{k}]"
        require(
            isinstance(act, dict) and _is_text(act.get("name")), path, f"{where} needs a 'name'"
        )
        name = act["name"]
        aliases = act.get("aliases", [])
        require(
            isinstance(aliases, list) and all(_is_text(a) for a in aliases),
            path,
            f"{where} ('{name}'): 'aliases' must be a list of strings",
        )
        subs_raw = act.get("subtasks")
        require(
            isinstance(subs_raw, list) and subs_raw,
            path,
            f"{where} ('{name}'): 'subtasks' must be a non-empty list",
        )
        subtasks = []
        for j, sub in enumerate(subs_raw):
            swhere = f"{where}.subtasks[{j}]"
            require(
                isinstance(sub, dict) and _is_text(sub.get("description")),
                path,
                f"{swhere} needs a 'description'",
            )
            items = sub.get("items")
            require(
                isinstance(items, list) and items and all(_is_text(i) for i in items),
                path,
                f"{swhere}: 'items' must be a non-empty list of item names",
            )
            for item in items:
                require(
                    item in synonyms, path, f"{swhere}: item '{item}' is not listed under 'items'"
                )
            subtasks.append(KnownSubtask(sub["description"], tuple(items), name))
        source = act.get("source", file_source)
        require(_is_text(source), path, f"{where} ('{name}'): 'source' must be a non-empty string")
        activities.append(Activity(name, tuple(aliases), tuple(subtasks), source))
    names = [a.name for a in activities]
    require(len(set(names)) == len(names), path, "activity names must be unique")

    rel_raw = raw.get("relevance", {})
    require(isinstance(rel_raw, dict), path, "'relevance' must be an object")
    relevance: dict[str, Mapping[str, float]] = {}
    for item, weights in rel_raw.items():
        require(item in synonyms, path, f"relevance: item '{item}' is not listed under 'items'")
        require(isinstance(weights, dict), path, f"relevance['{item}'] must be an object")
        for act_name, weight in weights.items():
            require(act_name in names, path, f"relevance['{item}']: unknown activity '{act_name}'")
            require(
                isinstance(weight, (int, float)) and 0.0 <= weight <= 1.0,
                path,
                f"relevance['{item}']['{act_name}'] must be a number in [0, 1]",
            )
        relevance[item] = MappingProxyType({a: float(w) for a, w in weights.items()})

    places_raw = raw.get("places", [])
    require(isinstance(places_raw, list), path, "'places' must be a list of item names")
    for place in places_raw:
        require(place in synonyms, path, f"places: item '{place}' is not listed under 'items'")

    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return Knowledge(
        activities=tuple(activities),
        synonyms=MappingProxyType(synonyms),
        relevance=MappingProxyType(relevance),
        places=frozenset(places_raw),
        source=path,
        digest=digest,
    )


def _is_text(value: object) -> bool:
    return isinstance(value, str) and bool(value.strip())
