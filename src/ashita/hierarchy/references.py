"""Reference expressions in step texts: the head object, its landmarks and relations.

Real step lists pick objects by their relations and refer back to them: "the chair next to the
window", "the lamp between the bed and the wardrobe", "the shelf with the books", "the other sink",
"the closest trash can", "put it back on the counter". This module turns one step's text into a
`Reference`; `ashita.hierarchy.relational` grounds it (geometry in `ashita.hierarchy.predicates`).

The parser is rule-based and deterministic (measured on the benchmark's relational suite, see
docs/grounding-relations.md); `parse_with_llm` asks an LLM backend for the same structure and falls
back to the rules when its answer is unusable. With `ContextConfig.llm_parse` the pipeline parses the
steps with its LLM (`llm_parses`); the offline reasoner does not know the question, so offline runs
use the rules.

Rules, in order:
  1. Object mentions are the longest runs of words naming a known object (the word bank's names and
     the hierarchy's item names, plural-tolerant); pronouns (it, this, that, them, here, there) are
     mentions too when no object word follows them.
  2. A relation phrase ("on", "on top of", "next to", "between", "to the left of", "with", ...) that
     stands between two mentions attaches the later mention(s) as landmark(s) of the nearest earlier
     mention; "between X and Y" takes two landmarks.
  3. The head is the first mention that is not a landmark, except after a placement verb ("put",
     "place", "bring", "throw", "hang", ...) followed by a destination ("on", "in", "into", "to",
     "back to"): there the destination is the head (the step acts at the destination; the carried
     thing is `carried`) unless the destination is structure (floor, wall, ceiling).
  4. Markers: "other", "another", "a second", "different" (a new instance of a name already used in
     the task); "nearest", "closest", "farthest", "furthest" (a superlative measured from the previous
     step's object, else the task centre); "again", "back to", "return to" (a revisit); a bare pronoun
     head, "here" or "there" (the previous step's object).
  5. Colour and material words in front of the head are kept in `attributes` (as text); only image
     features (CLIP) can use them.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from ashita.hierarchy.wordbank import match_key

RELATION_KINDS = (
    "on",
    "in",
    "under",
    "above",
    "near",
    "between",
    "left_of",
    "right_of",
    "behind",
    "in_front_of",
    "with",
)
"""Relation kinds, read "head <kind> landmark": on = the head rests on the landmark, with = the
landmark rests on or in the head ("the shelf with the books")."""

# Phrase -> kind; matched longest first.
_RELATION_PHRASES: dict[tuple[str, ...], str] = {}
for _kind, _phrases in {
    "on": (
        "on",
        "onto",
        "on top of",
        "upon",
        "sitting on",
        "standing on",
        "lying on",
        "resting on",
    ),
    "in": ("in", "into", "inside", "inside of", "within", "out of", "from"),
    "under": ("under", "underneath", "below", "beneath"),
    "above": ("above", "over", "hanging over", "mounted above"),
    "near": (
        "next to",
        "near",
        "nearby",
        "near to",
        "close to",
        "by",
        "beside",
        "alongside",
        "at the side of",
        "right next to",
        "right by",
    ),
    "between": ("between", "in between"),
    "left_of": ("left of", "to the left of", "on the left of", "on the left side of"),
    "right_of": ("right of", "to the right of", "on the right of", "on the right side of"),
    "behind": ("behind", "in back of", "at the back of"),
    "in_front_of": ("in front of", "facing", "at the front of"),
    "with": ("with", "that has", "which has", "holding", "carrying"),
}.items():
    for _p in _phrases:
        _RELATION_PHRASES[tuple(_p.split())] = _kind
_MAX_PHRASE = max(len(p) for p in _RELATION_PHRASES)

PRONOUNS = ("it", "this", "that", "them", "those", "these", "here", "there")
_DETERMINERS = frozenset(
    "the a an this that these those my your our his her its their some one same".split()
)
_OTHER = ("other", "another", "second", "different")
_NEAREST = ("nearest", "closest")
_FARTHEST = ("farthest", "furthest")
_REVISIT = (("again",), ("back", "to"), ("return", "to"), ("back", "at"), ("returning", "to"))
_PLACEMENT_VERBS = frozenset(
    "put place set lay hang throw toss drop load pour serve bring carry move take return stow "
    "store leave stack tuck slide dump empty park".split()
)
_TO_VERBS = frozenset("take bring carry move return".split())
"""Placement verbs whose destination needs "to" ("take the mug on the table" picks a mug up)."""
_DESTINATION = frozenset({"on", "in"})
_DESTINATION_WORDS = frozenset({"to", "into", "onto", "on", "in", "inside", "back"})
_STRUCTURE = frozenset({"floor", "wall", "ceiling", "ground", "room", "doorway", "hallway"})
COLOURS = frozenset(
    "red green blue yellow white black grey gray brown orange pink purple beige silver golden gold "
    "dark light".split()
)
MATERIALS = frozenset(
    "wooden wood metal metallic glass plastic ceramic leather marble steel stone fabric wicker "
    "porcelain".split()
)


@dataclass(frozen=True)
class Relation:
    """The head stands in `kind` to its landmark(s) (two for "between")."""

    kind: str
    landmarks: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "landmarks": list(self.landmarks)}


@dataclass(frozen=True)
class Reference:
    """What a step's text says about the object it acts on."""

    text: str
    head: str | None
    """Name of the head object as written (normalised, singular), None for a bare pronoun."""
    relations: tuple[Relation, ...] = ()
    """Relations of the head to landmarks (landmarks' own relations are dropped)."""
    pronoun: str | None = None
    """"it", "there", ...: the head refers to the previous step's object."""
    other: bool = False
    """"the other / another / a second X": a different instance of X than the one used before."""
    superlative: str | None = None
    """"nearest" or "farthest": from the previous step's object, else the task centre."""
    revisit: bool = False
    """"again", "back to", "return to": the same object as earlier in the task."""
    attributes: tuple[str, ...] = ()
    """Colour and material words of the head, kept as text (image features only)."""
    carried: str | None = None
    """What a placement step carries to the head ("put the cup in the sink": cup)."""
    others: tuple[str, ...] = ()
    """Other objects the text names (neither head, landmark nor carried)."""

    @property
    def back_reference(self) -> bool:
        """The head is the previous step's object (a bare pronoun, "here", "there")."""
        return self.head is None and self.pronoun is not None

    @property
    def bare_back_reference(self) -> bool:
        """A back-reference that names no object at all ("pick it up", "stay there")."""
        return self.back_reference and not self.relations and not self.others

    @property
    def relational(self) -> bool:
        """The text uses a relation, a superlative, "other", a pronoun or a revisit."""
        return bool(
            self.relations or self.pronoun or self.other or self.superlative or self.revisit
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "text": self.text,
            "head": self.head,
            "relations": [r.to_json() for r in self.relations],
            "pronoun": self.pronoun,
            "other": self.other,
            "superlative": self.superlative,
            "revisit": self.revisit,
            "attributes": list(self.attributes),
            "carried": self.carried,
            "others": list(self.others),
        }


@dataclass(frozen=True)
class _Mention:
    start: int
    end: int
    name: str | None  # None for a pronoun
    pronoun: str | None = None


@dataclass
class Vocabulary:
    """Object names the parser recognises, by `match_key` (longest names first)."""

    names: dict[str, str] = field(default_factory=dict)
    longest: int = 1

    @classmethod
    def build(cls, names: Iterable[str]) -> Vocabulary:
        out = cls()
        for name in names:
            key = match_key(name)
            if key and key not in out.names:
                out.names[key] = key
                out.longest = max(out.longest, len(key.split()))
        return out

    def add(self, names: Iterable[str]) -> Vocabulary:
        extra = Vocabulary.build(names)
        merged = Vocabulary(dict(self.names), self.longest)
        for key in extra.names:
            merged.names.setdefault(key, key)
        merged.longest = max(merged.longest, extra.longest)
        return merged


_DEFAULT_VOCABULARY: Vocabulary | None = None
EVERYDAY_NAMES = ("tv", "couch", "dryer", "fridge", "basin", "telly", "cooker", "hob")
"""Short everyday names the word bank spells out ("television", "sofa", "refrigerator")."""


def default_vocabulary() -> Vocabulary:
    """The word bank's names (several hundred household objects, structure included)."""
    global _DEFAULT_VOCABULARY
    if _DEFAULT_VOCABULARY is None:
        from ashita.hierarchy.wordbank import load_wordbank

        _DEFAULT_VOCABULARY = Vocabulary.build((*load_wordbank(), *EVERYDAY_NAMES))
    return _DEFAULT_VOCABULARY


def words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", str(text).lower().replace("_", " "))


def _mentions(tokens: Sequence[str], vocab: Vocabulary) -> list[_Mention]:
    out: list[_Mention] = []
    k = 0
    while k < len(tokens):
        found = None
        for n in range(min(vocab.longest, len(tokens) - k), 0, -1):
            key = match_key(" ".join(tokens[k : k + n]))
            if key in vocab.names:
                # Extend over a following name word ("dining table" when only "table" is known is
                # already longest-first; here: "kitchen counter" + known "counter top").
                found = _Mention(k, k + n, key)
                break
        if found is None and tokens[k] in PRONOUNS:
            nxt = tokens[k + 1] if k + 1 < len(tokens) else ""
            following = any(
                match_key(" ".join(tokens[k + 1 : k + 1 + n])) in vocab.names
                for n in range(1, vocab.longest + 1)
            )
            # "this shelf" is a demonstrative; "that" after a noun is a relative pronoun.
            relative = tokens[k] == "that" and bool(out) and out[-1].end == k
            if not following and not relative and nxt not in ("is", "was", "are"):
                found = _Mention(k, k + 1, None, tokens[k])
        if found is not None:
            out.append(found)
            k = found.end
        else:
            k += 1
    return out


def _relation_at(tokens: Sequence[str], lo: int, hi: int) -> tuple[str, int] | None:
    """The relation phrase in tokens[lo:hi] (skipping determiners and adjectives after it)."""
    for start in range(lo, hi):
        for n in range(min(_MAX_PHRASE, hi - start), 0, -1):
            phrase = tuple(tokens[start : start + n])
            if phrase in _RELATION_PHRASES:
                return _RELATION_PHRASES[phrase], start
    return None


def parse_reference(text: str, vocabulary: Vocabulary | None = None) -> Reference:
    """The `Reference` of one step text (rules in the module docstring)."""
    vocab = default_vocabulary() if vocabulary is None else vocabulary
    tokens = words(text)
    mentions = _mentions(tokens, vocab)
    landmark_of: dict[int, tuple[int, str]] = {}  # mention -> (its anchor mention, kind)
    relations: dict[int, list[Relation]] = {}
    k = 1
    while k < len(mentions):
        prev, cur = mentions[k - 1], mentions[k]
        rel = _relation_at(tokens, prev.end, cur.start)
        if rel is None:
            k += 1
            continue
        kind = rel[0]
        # Attach to the nearest earlier mention that is not itself in a coordination.
        anchor = k - 1
        names = [cur]
        if kind == "between" and k + 1 < len(mentions):
            gap = tokens[cur.end : mentions[k + 1].start]
            if "and" in gap:
                names.append(mentions[k + 1])
        landmarks = tuple(m.name or (m.pronoun or "") for m in names)
        relations.setdefault(anchor, []).append(Relation(kind, landmarks))
        for offset in range(len(names)):
            landmark_of[k + offset] = (anchor, kind)
        k += len(names)
    free = [i for i in range(len(mentions)) if i not in landmark_of]
    head_index = free[0] if free else None
    carried = None
    verb_at = next((i for i, t in enumerate(tokens) if t in _PLACEMENT_VERBS), None)
    if verb_at is not None and mentions:
        # "put X on Y": the destination Y (a landmark of X by the rules above) is the head.
        first = next((i for i, m in enumerate(mentions) if m.start > verb_at), None)
        if first is not None:
            gap_end = mentions[first + 1].start if first + 1 < len(mentions) else len(tokens)
            gap = tokens[mentions[first].end : gap_end]
            dest_index = first + 1 if first + 1 < len(mentions) else None
            is_destination = (
                dest_index is not None
                and bool(gap)
                and (
                    gap[0] in _DESTINATION_WORDS or (len(gap) > 1 and gap[1] in _DESTINATION_WORDS)
                )
                and landmark_of.get(dest_index, (None, ""))[1] in _DESTINATION | {""}
                and not set(gap) & {"from", "out", "off"}
                and (tokens[verb_at] not in _TO_VERBS or bool(set(gap) & {"to", "into", "onto"}))
            )
            if is_destination:
                assert dest_index is not None
                dest = mentions[dest_index]
                if dest.name is None or dest.name.split()[-1] not in _STRUCTURE:
                    carried = mentions[first].name or mentions[first].pronoun
                    landmark_of.pop(dest_index, None)
                    # the carried thing's relation to its destination is not a locator
                    rels = relations.get(first, [])
                    relations[first] = [r for r in rels if r.landmarks[:1] != (dest.name,)]
                    head_index = dest_index
    if head_index is None:
        return Reference(text=text, head=None, **_markers(tokens, None, None))
    head = mentions[head_index]
    own = tuple(relations.get(head_index, ()))
    markers = _markers(tokens, head, mentions)
    carried_index = (
        None
        if carried is None
        else next(i for i, m in enumerate(mentions) if (m.name or m.pronoun) == carried)
    )
    others = tuple(
        m.name
        for i, m in enumerate(mentions)
        if i not in landmark_of and i not in (head_index, carried_index) and m.name is not None
    )
    return Reference(
        text=text,
        head=head.name,
        relations=own,
        pronoun=head.pronoun,
        carried=carried,
        others=others,
        **markers,
    )


def _markers(
    tokens: Sequence[str], head: _Mention | None, mentions: Sequence[_Mention] | None
) -> dict[str, Any]:
    before = tokens[: head.start] if head is not None else list(tokens)
    near_head = before[-3:]
    other = any(w in near_head for w in _OTHER)
    if "second" in near_head and "a" not in near_head and "the" in near_head:
        other = True
    superlative = None
    if any(w in near_head for w in _NEAREST):
        superlative = "nearest"
    elif any(w in near_head for w in _FARTHEST):
        superlative = "farthest"
    revisit = any(tuple(tokens[i : i + len(p)]) == p for p in _REVISIT for i in range(len(tokens)))
    attributes = tuple(w for w in near_head if w in COLOURS or w in MATERIALS)
    return {
        "other": other,
        "superlative": superlative,
        "revisit": revisit,
        "attributes": attributes,
    }


# --------------------------------------------------------------------------------------------------
# LLM-backed parse

PARSE_QUESTION = "parse_reference"
PARSE_PROMPT = (
    "Parse a robot's step into the object it acts on (the head), the landmark objects that locate "
    "it and their relations. Relation kinds: {kinds} (read 'head KIND landmark'; 'with': the "
    "landmark is on or in the head). 'pronoun': the word when the head is only 'it', 'this', "
    "'there', ... (then head is null); 'other': the text says other / another / a second; "
    "'superlative': nearest / farthest; 'revisit': again / back to / return to; 'attributes': "
    "colour and material words of the head.\n\nStep: {text}\n\nAnswer as JSON: "
    '{{"head": str or null, "relations": [{{"kind": str, "landmarks": [str, ...]}}], '
    '"pronoun": str or null, "other": bool, "superlative": "nearest" or "farthest" or null, '
    '"revisit": bool, "attributes": [str]}}'
)

_PARSE_SCHEMA = {
    "type": "object",
    "properties": {
        "head": {"type": ["string", "null"]},
        "relations": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "kind": {"type": "string", "enum": list(RELATION_KINDS)},
                    "landmarks": {
                        "type": "array",
                        "minItems": 1,
                        "maxItems": 2,
                        "items": {"type": "string", "minLength": 1},
                    },
                },
                "required": ["kind", "landmarks"],
            },
        },
        "pronoun": {"type": ["string", "null"]},
        "other": {"type": "boolean"},
        "superlative": {"type": ["string", "null"]},
        "revisit": {"type": "boolean"},
        "attributes": {"type": "array", "items": {"type": "string"}},
    },
    "required": ["head", "relations"],
}


def parse_with_llm(text: str, llm: Any, vocabulary: Vocabulary | None = None) -> Reference:
    """Ask an LLM backend (`ashita.backends.llm.LLM`) for the parse; the rules when it fails.

    The answer is schema-checked and then validated field by field; an invalid answer, an unknown
    relation kind, a backend error or a backend that does not know the question (the offline
    reasoner) falls back to `parse_reference`.
    """
    from ashita.backends.llm.base import Query, ask
    from ashita.errors import AshitaError

    rules = parse_reference(text, vocabulary)
    query = Query(
        name=PARSE_QUESTION,
        prompt=PARSE_PROMPT.format(kinds=", ".join(RELATION_KINDS), text=json.dumps(text)),
        schema=_PARSE_SCHEMA,
        fields={"text": text},
    )
    try:
        answer = ask(llm, query, retries=1)
    except (AshitaError, ValueError, TypeError, KeyError):
        return rules
    parsed = reference_from_json(answer, text)
    if parsed is None:
        return rules
    return replace(parsed, carried=rules.carried, others=rules.others)


# Parses given by an LLM for the current run (text -> Reference); `step_parses` reads them.
_LLM_PARSES: contextvars.ContextVar[dict[str, Reference] | None] = contextvars.ContextVar(
    "ashita_llm_parses", default=None
)


@contextlib.contextmanager
def llm_parses(hierarchy, llm: Any) -> Iterator[dict[str, Reference]]:
    """Within the block, step texts of `hierarchy` parse with `llm` (`parse_with_llm`), once each."""
    parses = {}
    vocab = default_vocabulary().add(i.name for _, _, i in hierarchy.items())
    for _, sub in hierarchy.subtasks():
        if sub.description not in parses:
            parses[sub.description] = parse_with_llm(sub.description, llm, vocab)
    token = _LLM_PARSES.set(parses)
    try:
        yield parses
    finally:
        _LLM_PARSES.reset(token)


def step_parse(text: str, vocabulary: Vocabulary | None = None) -> Reference:
    """The LLM's parse of `text` inside `llm_parses`, else the rules'."""
    given = _LLM_PARSES.get()
    if given is not None and text in given:
        return given[text]
    return parse_reference(text, vocabulary)


def reference_from_json(obj: Any, text: str) -> Reference | None:
    """A `Reference` from an LLM's JSON answer, None when it is malformed."""
    if not isinstance(obj, dict):
        return None
    head = obj.get("head")
    if head is not None and not isinstance(head, str):
        return None
    relations = []
    for rel in obj.get("relations", []) or []:
        if not isinstance(rel, dict) or rel.get("kind") not in RELATION_KINDS:
            return None
        marks = rel.get("landmarks", [])
        if not isinstance(marks, list) or not marks or not all(isinstance(m, str) for m in marks):
            return None
        relations.append(Relation(rel["kind"], tuple(match_key(m) for m in marks)))
    superlative = obj.get("superlative")
    if superlative not in (None, "nearest", "farthest"):
        return None
    pronoun = obj.get("pronoun")
    if pronoun is not None and pronoun not in PRONOUNS:
        return None
    attributes = obj.get("attributes", []) or []
    if not isinstance(attributes, list) or not all(isinstance(a, str) for a in attributes):
        return None
    return Reference(
        text=text,
        head=None if head is None or not head.strip() else match_key(head),
        relations=tuple(relations),
        pronoun=pronoun if head is None else None,
        other=bool(obj.get("other", False)),
        superlative=superlative,
        revisit=bool(obj.get("revisit", False)),
        attributes=tuple(attributes),
    )


# --------------------------------------------------------------------------------------------------
# Back references across a task's steps


def antecedents(references: Sequence[Reference]) -> list[int | None]:
    """Per step of one task, the earlier step whose object a back-reference means (else None).

    A bare pronoun / "here" / "there" that names no other object means the previous step's object
    (the previous step's own antecedent when that step was itself a back-reference).
    """
    out: list[int | None] = []
    for k, ref in enumerate(references):
        if ref.bare_back_reference and k > 0:
            prev = k - 1
            out.append(out[prev] if out[prev] is not None else prev)
        else:
            out.append(None)
    return out


def bind_back_references(hierarchy, vocabulary: Vocabulary | None = None):
    """Give each step whose object is a back-reference ("pick it up") its antecedent's item name.

    Grounding mode asks the LLM for a step's items one step at a time, so "pick it up" gets a guess;
    here its items become the antecedent step's first item (same name, so coreference in context
    grounding ties them to one instance). Steps with their own head noun are left alone.
    """
    from ashita.data.hierarchy import Item, TaskHierarchy

    vocab = default_vocabulary() if vocabulary is None else vocabulary
    vocab = vocab.add(i.name for _, _, i in hierarchy.items())
    tasks = []
    for task in hierarchy.tasks:
        refs = [step_parse(sub.description, vocab) for sub in task.subtasks]
        links = antecedents(refs)
        subtasks = list(task.subtasks)
        for k, link in enumerate(links):
            if link is None or not subtasks[link].items:
                continue
            name = subtasks[link].items[0].name
            sub = subtasks[k]
            if sub.items and match_key(sub.items[0].name) == match_key(name):
                continue
            subtasks[k] = replace(sub, items=(Item(id=f"{sub.id}.i0", name=name),))
        tasks.append(replace(task, subtasks=tuple(subtasks)))
    return TaskHierarchy(tasks=tuple(tasks))
