"""The offline reasoner: a deterministic, network-free stand-in for an LLM.

This is a fallback, clearly weaker than a real LLM. It answers the method's questions by retrieval over
a hand-written knowledge file of household activities (`knowledge/household.json`: activities ->
subtasks -> items, item synonyms, item-activity relevance), not by reasoning: a task or step it cannot
relate to a known activity gets a generic or wrong answer, it never invents an activity it does not
know, and its phrasing is the file's. It matches unseen phrasings with a text embedding
(`TextEncoder`, default WordLlama) combined with word overlap, and reads the query's structured fields,
never the prompt, so its answers are JSON that goes through the same validation as a real LLM's.

Per question:
- initial_hierarchy: the best-matching activity's subtasks (two activities when both match about
  equally well), at most `activity_steps` of one activity and `max_subtasks` in all
  (`quick_subtasks` for a "quick" task); an item is listed under its first step only. Activity
  names are matched with word overlap weighted by inverse document frequency (`idf_overlap`).
- score_items: an item required by the best-matching known subtask (or activity, for a task text)
  scores about 0.9, one related through the activity scores between 0.3 and 0.85 depending on how,
  an unrelated one about 0.1; shrunk towards a plain embedding similarity when the action text matches
  nothing known well, so that the 0.8 thresholds of docs/method.md, section 5, keep their meaning.
- new_subtasks: the given items grouped by known subtasks that contain them (activities matching the
  task preferred), leftovers as "put X on Y" (Y a place) or "use the X to <task>"; each item once.
- items_for_subtask: the known items named in the step, in order; else the main item of the nearest
  known subtask.
- ground_objects: the initial-hierarchy subtasks, each item grounded on the object whose label names it
  or embeds closest, ties broken towards the other chosen objects (spatial cohesion).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ashita import checks
from ashita.backends.embedding import DEFAULT_ENCODER, TextEncoder, make_encoder
from ashita.backends.llm.base import Query
from ashita.backends.llm.knowledge import Knowledge, KnownSubtask, load_knowledge
from ashita.errors import BackendError, ConfigError
from ashita.text.vocab import (
    PLURAL_ONLY,
    ROOM_MODIFIERS,
    ROOM_NAMES,
    STOP_WORDS,
    normalise_words,
    singular,
    strip_location,
)
from ashita.text.vocab import content_words as _content
from ashita.text.vocab import stem as _stem
from ashita.text.vocab import stemmed_words as _words

OFFLINE_REVISION = 10
"""Revision of the reasoner's answering code, part of its answers' cache name: bump it whenever
the default answers change without the knowledge changing (a rule, a default setting), so that a
cached answer of the earlier code is never served as the new one's."""


def offline_cache_spec(knowledge_digest: str, encoder_spec: str) -> str:
    """What names the offline reasoner's answers: its code revision, its knowledge file's version
    and its encoder."""
    return f"offline@r{OFFLINE_REVISION}:{knowledge_digest[:16]}+{encoder_spec}"


@dataclass(frozen=True)
class OfflineConfig:
    """Weights and thresholds of the offline reasoner."""

    embedding_weight: float = 0.55
    """Weight of embedding cosine in a text match (the rest is word overlap, Dice on word stems)."""
    subtask_to_activity: float = 0.85
    """An activity also matches a text as well as this share of its best-matching subtask does."""
    merge_ratio: float = 0.92
    """A second activity joins the hierarchy when its match is at least this share of the best one."""
    max_subtasks: int = 6
    """Most subtasks in an initial hierarchy ("concise")."""
    quick_subtasks: int = 3
    """Most subtasks when the task asks for something quick or simple."""
    tie_margin: float = 0.03
    """Matches within this of the best count as equally good."""
    confident_match: tuple[float, float] = (0.3, 0.7)
    """Match scores mapped to confidence 0 and 1: below the first, knowledge is not trusted at all."""
    resolve_min_similarity: float = 0.8
    """Least embedding cosine for an unknown item name to count as a known item."""
    ground_min_similarity: float = 0.55
    """Least label-item cosine for an object to ground an item (ground_objects)."""
    previous_step_similarity: float = 0.9
    """A known subtask matching a previous step this well is not proposed again (new_subtasks)."""
    new_step_activity_ratio: float = 0.5
    """new_subtasks reuses known steps only of activities matching the task at least this share of
    the best match."""
    derived_weight: float = 0.9
    """Match scores of activities derived from bddl are scaled by this: the hand-written ones are
    phrased as people ask and name generic items, so they win a near tie."""
    narrow_penalty: float = 0.3
    """A derived activity none of whose items is an everyday name loses this share of its match."""
    retrieve: int = 3
    """initial_hierarchy considers the this many best-matching activities (merging those that fit)."""
    fit_threshold: float = 0.65
    """An activity whose match to the task is below this does not fit it: the hierarchy is then
    built from the task's own words and the scene's objects (`decompose`)."""
    agree_threshold: float = 0.45
    """When no activity fits (`fit_threshold`), the best retrieved one matching at least this still
    joins if it acts on the scene object most relevant to the task (see `decompose`)."""
    scene_name_similarity: float = 0.8
    """Least item-name / scene-name cosine for a scene object to stand for an item of another kind
    name (kinds from `ashita.text.kinds` are tried first)."""
    support_items: int = 0
    """Most supporting items (tools, places; role "support") listed beside a step's target in
    initial_hierarchy when the scene's objects are given (without them: up to 3, as known).
    0 by default: under the paper's HTA criterion every grounded item counts
    towards a subtask's object set, and a grounded tool makes a one-object step wrong (measured:
    docs/benchmark-notes.md). The knowledge keeps them."""
    fill_relevance: float = 1.0
    """Besides fitting known steps, `decompose` adds a step for each scene object at least this
    relevant to the task (1.0: the task names it)."""
    min_steps: int = 3
    """Fewer fitting steps than this: further retrieved activities, then `decompose`, add more."""
    decompose_min_relevance: float = 0.5
    """Least relevance of a scene object to the task for `decompose` to make a step of it."""
    relevance_step: float = 0.6
    """With the scene's objects given, an object the knowledge lists as serving a chosen activity
    at least this much (its `relevance` table: the cup for making coffee) gets a step of its own
    when the budget allows. 1.0 turns this off."""
    clause_match: bool = True
    """Match each clause of a task of several ("prepare a coffee and bring it to the sofa", split
    at "and" and "then", not at commas; each with two content words or more) as well as the whole
    text, and take the best: extra clauses do not dilute the overlap of the one naming an activity."""
    step_match_is_step: bool = True
    """A task that matches one of an activity's steps better than the activity's names (the step's
    own match, before `subtask_to_activity`; "close the curtains": a step of the bedtime routine)
    gets that step, not the whole activity: no further
    activities, serving objects or merely relevant objects fill it up to `min_steps`."""
    named_suffice: bool = True
    """A task that names objects the scene holds ("put a clean mug in the coffee machine") gets no
    steps on objects that are merely relevant to it (the washing machine for "machine")."""
    idf_overlap: bool = True
    """Word overlap with activity names weighs each word by its inverse document frequency over
    the activities (a word few activities use says more: "film", "supper"; "get", "ready" say
    little), and words no activity uses weigh nothing (they are evidence for none). Off: plain
    Dice on word stems. Subtask matches always use plain Dice."""
    activity_steps: int = 3
    """Most steps one retrieved activity gives an initial hierarchy (its first ones, fetch before
    use); 0: no limit but `max_subtasks` shared between the merged activities."""
    own_words_step: int = 3
    """A command of at most this many content words acting on the one object it names ("turn on
    the lamp by the couch") gives that object's step in the command's own words (its room
    adjuncts left out) instead of a known step's ("dim the lamp"); 0 turns this off."""

    def __post_init__(self) -> None:
        for name in ("embedding_weight", "subtask_to_activity", "merge_ratio", "tie_margin",
                     "resolve_min_similarity", "ground_min_similarity",
                     "previous_step_similarity", "new_step_activity_ratio"):  # fmt: skip
            checks.unit_interval(name, getattr(self, name))
        checks.integer("max_subtasks", self.max_subtasks, 1, 1000)
        checks.integer("quick_subtasks", self.quick_subtasks, 1, 1000)
        for name in ("derived_weight", "narrow_penalty", "fit_threshold", "agree_threshold",
                     "scene_name_similarity",
                     "fill_relevance", "decompose_min_relevance", "relevance_step"):  # fmt: skip
            checks.unit_interval(name, getattr(self, name))
        checks.integer("retrieve", self.retrieve, 1, 1000)
        checks.integer("support_items", self.support_items, 0, 1000)
        checks.integer("min_steps", self.min_steps, 0, 1000)
        checks.integer("own_words_step", self.own_words_step, 0, 1000)
        checks.integer("activity_steps", self.activity_steps, 0, 1000)
        if not isinstance(self.confident_match, (tuple, list)) or len(self.confident_match) != 2:
            raise ConfigError(f"confident_match must be two numbers, got {self.confident_match!r}")
        low, high = self.confident_match
        checks.unit_interval("confident_match[0]", low)
        checks.unit_interval("confident_match[1]", high)
        if not low < high:
            raise ConfigError(f"confident_match must rise, got {self.confident_match}")


REQUIRED = 0.92
"""Score of an item a matched subtask (or named in the action text) requires."""
ACTIVITY_REQUIRED = 0.9
"""Score of an item some subtask of the matched activity requires, for a task-level action."""
UNRELATED = 0.08

_QUICK = frozenset("quick quickly fast brief short simple".split())


def _readable(name: str) -> str:
    return " ".join(name.replace("_", " ").split())


def _dice(query: frozenset[str], targets: Sequence[frozenset[str]]) -> np.ndarray:
    if not query:
        return np.zeros(len(targets))
    return np.array([2.0 * len(query & t) / (len(query) + len(t)) if t else 0.0 for t in targets])


def _weight_sum(words: frozenset[str], weight: dict[str, float]) -> float:
    """w(words): exactly rounded (no set-order effect); a word `weight` lacks weighs 0."""
    return math.fsum(weight.get(t, 0.0) for t in words)


def _weighted_dice(
    query: frozenset[str],
    targets: Sequence[frozenset[str]],
    weight: dict[str, float],
    target_weights: Sequence[float] | None = None,
) -> np.ndarray:
    """Dice with word weights: 2 w(Q & T) / (w(Q) + w(T)); `target_weights`: the targets' w(T)
    when known (`_weight_sum`; the reasoner computes them once per knowledge)."""
    wq = _weight_sum(query, weight)
    if wq <= 0.0:
        return np.zeros(len(targets))
    if target_weights is None:
        target_weights = [_weight_sum(t, weight) for t in targets]
    out = np.zeros(len(targets))
    for k, (t, wt) in enumerate(zip(targets, target_weights, strict=True)):
        if t:
            out[k] = 2.0 * _weight_sum(query & t, weight) / (wq + wt)
    return out


@dataclass(frozen=True)
class _TextMatch:
    """A text's match to the knowledge (`OfflineReasoner._text_match`); arrays are read-only."""

    by_name: np.ndarray
    """(n_activities,) match to each activity's names (IDF-weighted overlap with `idf_overlap`)."""
    by_name_plain: np.ndarray
    """(n_activities,) the same with plain word overlap, comparable with `by_step`."""
    by_step: np.ndarray
    """(n_activities,) match to each activity's best subtask (before `subtask_to_activity`)."""
    subtasks: np.ndarray
    """(n_subtasks,) match to each known subtask description."""


_MATCH_CACHE = 256
"""Texts whose matches an `OfflineReasoner` keeps."""


_NOT_AN_OBJECT = frozenset("set watch match drink work lock collection can".split())
"""Words that name an object kind but in task texts are mostly verbs or senses of no object ("set up
the room" is no television set, "watch the match" no wristwatch)."""


_PLACE_WORDS = frozenset({_stem("room"), *(_stem(w) for w in ROOM_MODIFIERS)})
"""Words that say which room, not what is done ("the guest room", "the main bathroom"): left out of
the word overlap of a text match, so that "tidy the dining room" does not match "tidy your room"
for sharing "room" (room names themselves stay: "clean the bathroom")."""


_ROOM_PHRASES = tuple(sorted((tuple(r.split()) for r in ROOM_NAMES), key=lambda r: (-len(r), r)))
"""Room names as word sequences, longest first."""


_WHOLES: dict[str, tuple[str, ...]] = {"tap": ("sink", "bathtub", "shower")}
"""Known items that are parts of others (the knowledge's item names): a map that shows no tap
holds it in the sink's object."""


_LANDMARK = tuple(
    tuple(p.split())
    for p in ("next to", "close to", "in front of", "by", "near", "beside", "behind", "opposite")
)
"""Locative prepositions: the object after them says where another one is."""
_DAYLIGHT = re.compile(
    r"\b(?:(?:morning|natural|day|sun|afternoon)\s+light|daylight|sunlight"
    r"|let\s+(?:in\s+)?(?:the\s+|some\s+|more\s+)?light)s?\b"
)
"""Light that comes in through a window, not a lamp ("open the curtains to let in the morning
light"): no object acted on (`OfflineReasoner.without_landmarks`)."""
_DETERMINERS = frozenset("the a an my your our their his her this that".split())
_LETTERS_ONLY = re.compile(r"[a-z]+")

_SWITCHED = re.compile(
    r"\b(?:turn|switch|power|flick)(?:s|es|ed|ing)?\s+(?:[a-z]+\s+){0,3}?(on|off|up|down)\b"
)
"""A switching verb (any of its forms, not another word it begins: no "turnips on the plate") and
its particle ("turn off the lights", "switch the lamp on")."""


_OPPOSITE = {"~on": "~off", "~off": "~on", "~up": "~down", "~down": "~up"}


def _opposite_switch(mine: frozenset[str], theirs: frozenset[str]) -> bool:
    """Whether two texts' match words (`_match_words`) switch the opposite way ("turn off" /
    "turn on") and share no switching particle."""
    flipped = {_OPPOSITE[p] for p in mine if p in _OPPOSITE}
    return bool(flipped & theirs) and not (mine & theirs & _OPPOSITE.keys())


def _match_words(text: str) -> frozenset[str]:
    """Content words of `text` for a text match (`_match`): without `_PLACE_WORDS`, with the
    particle of a switching verb as a word of its own ("~on", "~off"), so that "turn on the light"
    no longer matches "turn off the lights" word for word (particles are stop words otherwise)."""
    particles = {f"~{m}" for m in _SWITCHED.findall(text.lower())}
    return (_content(text) - _PLACE_WORDS) | particles


def _says_word(said: str, name: str) -> bool:
    """Whether the text's word `said` is the name's word `name` or a plural of it ("towels",
    "dishes", "potatoes"; not "clothes" for "cloth", "glasses" for "glass": plural-only words)."""
    if said == name:
        return True
    if said in PLURAL_ONLY:
        return False
    return singular(said) == name or said in (name + "s", name + "es")


def _says(said: str, name: str) -> bool:
    """Whether the words `said` (a text's, lower case) are the name `name` word for word, up to
    plurals (`_says_word`)."""
    a, b = said.split(), _LETTERS_ONLY.findall(name.lower())
    return len(a) == len(b) and all(_says_word(x, y) for x, y in zip(a, b, strict=True))


def _says_words(text_words: Sequence[str], name: str) -> bool:
    """Whether each content word of `name` is one of `text_words` (`_says_word`): the text names
    the scene's "glass", not its "glasses", by "a glass of water"."""
    wanted = [w for w in _LETTERS_ONLY.findall(name.lower()) if _stem(w) not in STOP_WORDS]
    return all(any(_says_word(t, w) for t in text_words) for w in wanted)


def _other_kind(name: str, item: str) -> bool:
    """Whether `name` is a kind of its own (`exact_kind_of`) that is neither `item`'s kind nor a
    kind of it, nor the reverse: a "flower pot" is no "pot" (a cooking pot), a "coffee table" is a
    "table"."""
    from ashita.text.kinds import exact_kind_of, is_a, kind_of

    mine, theirs = exact_kind_of(name), kind_of(item)
    if mine is None or theirs is None or mine == theirs:
        return False
    return not (is_a(name, theirs) or is_a(item, mine))


def _verb_first(words: Sequence[str]) -> bool:
    """Whether the first of `words` is a verb by its particle: "switch on the light", "turn off
    the tv" (the switch and the turn are no items)."""
    return words[1:2] in (["on"], ["off"])


_VERB_SENSE = frozenset("switch dress plug".split())
"""Words that name an object kind and are also imperative verbs acting on another object."""
_OBJECT_OPENERS = frozenset(
    "the a an my your our their this that these those every all each everything "
    "it them on off".split()
)
"""Words that open a verb's object (or its particle): after them the word before is a verb."""


_CLAUSE_SPLIT = re.compile(r"\s*(?:\band then\b|\band\b|\bthen\b)\s*")


def _clauses(text: str) -> list[str]:
    """The clauses of a text of several ("make a coffee and bring it to the sofa" -> "make a
    coffee", "bring it to the sofa"), each with at least two content words; none for one clause."""
    parts = [p for p in _CLAUSE_SPLIT.split(text.lower()) if len(_content(p)) >= 2]
    return parts if len(parts) >= 2 else []


_CLAUSE_OPENERS = frozenset("and then please to or also just now first next so".split())
"""Words after which an imperative verb opens a clause ("lock up *and* switch every light off")."""


def _verb_at(raw: Sequence[str], k: int) -> bool:
    """Whether the word at `k` of `raw` (lower-case words of a text) is used as a verb: one of
    `_VERB_SENSE` opening a clause (first, or after `_CLAUSE_OPENERS`) and followed by a
    determiner, quantifier, pronoun or particle ("lock up and switch every light off": no switch
    to find; "switch the lamp on": the lamp; but "hang the dress on the hanger", "press the switch
    on the wall": the dress, the switch)."""
    return (
        raw[k] in _VERB_SENSE
        and (k == 0 or raw[k - 1] in _CLAUSE_OPENERS)
        and k + 1 < len(raw)
        and raw[k + 1] in _OBJECT_OPENERS
    )


def _kinds_in(text: str) -> frozenset[str]:
    """Kinds (`ashita.text.kinds`) of the two- and one-word phrases of `text`, longest first: a word
    of a two-word name ("dining table") does not name a kind of its own ("table")."""
    from ashita.text.kinds import exact_kind_of

    raw = re.findall(r"[a-z]+", text.lower())
    if _verb_first(raw):
        raw = raw[1:]
    words = [w for k, w in enumerate(raw) if w not in STOP_WORDS and not _verb_at(raw, k)]
    kinds: set[str] = set()
    used = [False] * len(words)
    for k in range(len(words) - 1):
        kind = exact_kind_of(f"{words[k]} {words[k + 1]}")
        if kind is not None:
            kinds.add(kind)
            used[k] = used[k + 1] = True
    for k, word in enumerate(words):
        if not used[k] and word not in _NOT_AN_OBJECT:
            kind = exact_kind_of(word)
            if kind is not None:
                kinds.add(kind)
    return frozenset(kinds)


def _names_kind(name: str, kinds: frozenset[str]) -> bool:
    """Whether `name` is of one of `kinds` (itself or a hyponym: a laptop for "computer")."""
    from ashita.text.kinds import is_a

    return any(is_a(name, k) for k in kinds)


class OfflineReasoner:
    """Answers queries from the household knowledge file; deterministic and offline."""

    def __init__(
        self,
        knowledge: Knowledge | None = None,
        *,
        encoder_spec: str = DEFAULT_ENCODER,
        config: OfflineConfig = OfflineConfig(),
    ):
        self.knowledge = knowledge if knowledge is not None else load_knowledge()
        self.encoder_spec = encoder_spec
        self.config = config
        self.spec = "offline"
        # Cached answers stay valid only for the same knowledge file and encoder.
        self.cache_spec = offline_cache_spec(self.knowledge.digest, encoder_spec)
        if config != OfflineConfig():  # other settings, other answers: never share their cache
            self.cache_spec += "+" + hashlib.sha256(repr(config).encode()).hexdigest()[:12]
        self._encoder: TextEncoder | None = None  # made by _build
        self._built = False

    # ------------------------------------------------------------------ index

    def _build(self) -> None:
        if self._built:
            return
        self._encoder = make_encoder(self.encoder_spec)
        kb = self.knowledge
        self._activities = list(kb.activities)
        self._act_of_variant: list[int] = []
        variant_texts: list[str] = []
        for a, activity in enumerate(self._activities):
            for text in activity.texts:
                self._act_of_variant.append(a)
                variant_texts.append(text)
        self._variant_words = [_match_words(t) for t in variant_texts]
        self._variant_emb = self._encode(variant_texts)
        self._act_of_variant_arr = np.array(self._act_of_variant)

        self._subtasks: list[KnownSubtask] = kb.subtasks()
        act_index = {a.name: k for k, a in enumerate(self._activities)}
        self._act_of_subtask = np.array([act_index[s.activity] for s in self._subtasks])
        self._subtask_words = [_match_words(s.description) for s in self._subtasks]
        self._subtask_emb = self._encode([s.description for s in self._subtasks])
        # Inverse document frequency of match words, an activity's names and steps its document.
        docs: dict[int, set[str]] = {}
        for a, ws in zip(self._act_of_variant, self._variant_words, strict=True):
            docs.setdefault(a, set()).update(ws)
        for a, ws in zip(self._act_of_subtask.tolist(), self._subtask_words, strict=True):
            docs.setdefault(a, set()).update(ws)
        df: dict[str, int] = {}
        for words in docs.values():
            for t in words:
                df[t] = df.get(t, 0) + 1
        n_docs = len(docs)
        self._idf = {t: float(np.log((n_docs + 1) / (c + 0.5))) for t, c in sorted(df.items())}
        self._variant_idf = [_weight_sum(ws, self._idf) for ws in self._variant_words]

        self._names = kb.name_table()  # lower-case name/synonym -> canonical
        self._item_names = sorted(self._names)
        self._item_name_emb = self._encode(self._item_names)
        # Phrases as stem sequences, longest first, for finding items named in a text.
        phrases = [(tuple(_words(n)), item) for n, item in self._names.items()]
        self._phrases = sorted(
            dict.fromkeys((p, item) for p, item in phrases if p),
            key=lambda pi: (-len(pi[0]), pi[0], pi[1]),
        )
        # Names whose stems collide ("clothes" and "cloth" both stem to "cloth"): the text's own
        # words decide between them.
        self._surface: dict[tuple[str, ...], dict[str, set[str]]] = {}
        for n, item in self._names.items():
            said = " ".join(_LETTERS_ONLY.findall(n))
            self._surface.setdefault(tuple(_words(n)), {}).setdefault(item, set()).add(said)
        self._activity_items = [set(a.items) for a in self._activities]
        self._act_weight = np.array([self._source_weight(a) for a in self._activities])
        # item -> indices of known subtasks that act on it (it is their target), file order.
        self._steps_on: dict[str, list[int]] = {}
        for j, sub in enumerate(self._subtasks):
            self._steps_on.setdefault(sub.items[0], []).append(j)
        self._match_cache: dict[str, _TextMatch] = {}
        self._built = True

    def _source_weight(self, activity) -> float:
        """1 for a hand-written activity; for a derived one `derived_weight`, lowered further by
        the share of its items that are not everyday household names (word bank or hand-written
        items): "drape the blouse over the hanger" is a narrower answer than "load the washer"."""
        if not activity.source.startswith("bddl:"):
            return 1.0
        if not hasattr(self, "_everyday"):
            from ashita.hierarchy.wordbank import load_wordbank

            hand = {i for a in self._activities if a.source == "hand-written" for i in a.items}
            self._everyday = {n.lower() for n in load_wordbank()} | hand
        items = activity.items
        share = sum(i.lower() in self._everyday for i in items) / max(len(items), 1)
        return self.config.derived_weight * (1.0 - self.config.narrow_penalty * (1.0 - share))

    def _encode(self, texts: Sequence[str]) -> np.ndarray:
        assert self._encoder is not None  # set by _build
        return np.asarray(self._encoder.encode(list(texts)), dtype=np.float64)

    def _text_match(self, text: str) -> _TextMatch:
        """How `text` matches every activity and subtask, computed once per text (the reasoner
        asks about the same task or step many times; the last `_MATCH_CACHE` texts are kept)."""
        self._build()
        hit = self._match_cache.get(text)
        if hit is not None:
            return hit
        stripped = self.without_room_modifiers(strip_location(text))
        w = self.config.embedding_weight
        emb = self._encode([stripped])[0]
        query = _match_words(stripped)
        cosine = self._variant_emb @ emb
        plain = w * cosine + (1.0 - w) * _dice(query, self._variant_words)
        weighted = (
            w * cosine
            + (1.0 - w) * _weighted_dice(query, self._variant_words, self._idf, self._variant_idf)
            if self.config.idf_overlap
            else plain
        )
        subtasks = w * (self._subtask_emb @ emb) + (1.0 - w) * _dice(query, self._subtask_words)

        def per_activity(of: np.ndarray, values: np.ndarray) -> np.ndarray:
            out = np.full(len(self._activities), -np.inf)
            np.maximum.at(out, of, values)
            out.setflags(write=False)
            return out

        subtasks.setflags(write=False)
        match = _TextMatch(
            by_name=per_activity(self._act_of_variant_arr, weighted),
            by_name_plain=per_activity(self._act_of_variant_arr, plain),
            by_step=per_activity(self._act_of_subtask, subtasks),
            subtasks=subtasks,
        )
        if len(self._match_cache) >= _MATCH_CACHE:
            self._match_cache.pop(next(iter(self._match_cache)))
        self._match_cache[text] = match
        return match

    def _activity_score(self, by_name: np.ndarray, by_step: np.ndarray) -> np.ndarray:
        """An activity's match: its names', or its best subtask's discounted, source-weighted."""
        return np.maximum(by_name, self.config.subtask_to_activity * by_step) * self._act_weight

    def activity_scores(self, text: str) -> np.ndarray:
        """(n_activities,) match of `text` to each activity (its names, or its best subtask); with
        `clause_match`, the best of the whole text's and each of its clauses' ("make a coffee and
        bring it to the sofa": the clause "make a coffee" is making coffee, whatever the rest)."""
        match = self._text_match(text)
        scores = self._activity_score(match.by_name, match.by_step)
        if self.config.clause_match:
            for clause in _clauses(text):
                part = self._text_match(clause)
                scores = np.maximum(scores, self._activity_score(part.by_name, part.by_step))
        return scores

    def subtask_scores(self, text: str) -> np.ndarray:
        """(n_subtasks,) match of `text` to each known subtask description."""
        return self._text_match(text).subtasks

    def resolve_item(self, name: str) -> str | None:
        """The known item a name denotes: exact name or synonym, head noun (unless the name is a
        kind of its own that is not the head's: a "flower pot" is no cooking pot), or close
        embedding."""
        self._build()
        key = normalise_words(name)
        if key in self._names:
            return self._names[key]
        words = key.split()
        stems = tuple(_stem(w) for w in words)
        for phrase, item in self._phrases:
            if phrase == stems:
                return item
        if len(words) > 1 and words[-1] in self._names:
            head = self._names[words[-1]]
            if not _other_kind(key, head):
                return head
        if not key:
            return None
        cosine = self._item_name_emb @ self._encode([key])[0]
        best = int(np.argmax(cosine))
        if cosine[best] >= self.config.resolve_min_similarity:
            return self._names[self._item_names[best]]
        return None

    def mentioned_items(self, text: str) -> list[str]:
        """Known items named in `text` (names or synonyms, plural-tolerant), in order of appearance."""
        self._build()
        words = _words(text)
        raw = _LETTERS_ONLY.findall(str(text).lower().replace("_", " "))
        taken = [False] * len(words)
        found: list[tuple[int, str]] = []
        for phrase, item in self._phrases:
            n = len(phrase)
            if n == 1 and phrase[0] in _NOT_AN_OBJECT:
                continue
            for start in range(len(words) - n + 1):
                if n == 1 and (start == 0 and _verb_first(words) or _verb_at(raw, start)):
                    continue
                if tuple(words[start : start + n]) == phrase and not any(taken[start : start + n]):
                    said = " ".join(raw[start : start + n])
                    names = self._surface[phrase]
                    if not any(_says(said, n) for n in names[item]):
                        # Stems alike, words not: the text says another name ("clean clothes"
                        # is no "clean cloth", "bedding" no "bed").
                        continue
                    taken[start : start + n] = [True] * n
                    found.append((start, item))
        found.sort()
        return list(dict.fromkeys(item for _, item in found))

    def _short_command(self, task: str) -> bool:
        """At most `own_words_step` content words once landmarks are left out."""
        return 0 < len(_content(self.without_landmarks(task))) <= self.config.own_words_step

    def acted_on_items(self, text: str) -> list[str]:
        """`mentioned_items` of `text` but for landmarks: an object named only to say where
        another one is ("turn on the lamp *by the couch*") is not acted on."""
        return self.mentioned_items(self.without_landmarks(text))

    def without_room_modifiers(self, text: str) -> str:
        """`text` without the room names that only say which object ("clean the *bathroom*
        mirror", "sweep the *kitchen* floor", "the *living room* rug": the mirror, the floor, the
        rug), so that the room does not draw the match to the room's activity; a room name
        followed by no object name stays ("clean the bathroom"), and so does one that is part of
        a known item's own name ("kitchen counter"; a mere synonym such as "bathroom mirror" for
        the mirror does not keep it). `text` itself when nothing is left out."""
        self._build()
        from ashita.text.kinds import exact_kind_of

        words = _LETTERS_ONLY.findall(text.lower())

        def object_word(word: str) -> bool:
            one = singular(word)
            return word not in _NOT_AN_OBJECT and (
                one in self._names or exact_kind_of(one) is not None
            )

        out: list[str] = []
        dropped = False
        k = 0
        while k < len(words):
            room = next((r for r in _ROOM_PHRASES if tuple(words[k : k + len(r)]) == r), None)
            j = k + len(room) if room else k
            if (
                room is not None
                and j < len(words)
                and object_word(words[j])
                and not self._item_named(" ".join([*words[k:j], singular(words[j])]))
            ):
                dropped = True
                k = j
                continue
            out.append(words[k])
            k += 1
        return " ".join(out) if dropped and _content(" ".join(out)) else text

    def _item_named(self, name: str) -> bool:
        """Whether `name` is a known item's own name (not a synonym of another item's)."""
        return self._names.get(name) == name

    def without_landmarks(self, text: str) -> str:
        """`text` without its landmark phrases: a locative preposition ("by", "next to", "near",
        ...), a determiner, and the object name after it (two words when they name an object;
        plurals too: "near the books"); and without daylight ("let in the morning light": no
        lamp to act on). Lower case."""
        self._build()
        words = _LETTERS_ONLY.findall(_DAYLIGHT.sub(" ", text.lower()))

        def named(phrase: list[str]) -> bool:
            return bool(phrase) and (
                " ".join(phrase) in self._names
                or " ".join([*phrase[:-1], singular(phrase[-1])]) in self._names
            )

        out: list[str] = []
        k = 0
        while k < len(words):
            prep = next((p for p in _LANDMARK if words[k : k + len(p)] == list(p)), None)
            if prep is None:
                out.append(words[k])
                k += 1
                continue
            j = k + len(prep)
            if j < len(words) and words[j] in _DETERMINERS:
                j += 1
            span = 2 if j + 1 < len(words) and named(words[j : j + 2]) else 1
            if j >= len(words) or (span == 1 and not named(words[j : j + 1])):
                out.extend(words[k:j])  # no object after it: keep the words
                k = j
                continue
            k = j + span
        return " ".join(out)

    # ---------------------------------------------------------------- answers

    def answer(self, query: Query) -> str:
        handlers = {
            "initial_hierarchy": self._initial_hierarchy,
            "score_items": self._score_items,
            "new_subtasks": self._new_subtasks,
            "items_for_subtask": self._items_for_subtask,
            "ground_objects": self._ground_objects,
            "pick_objects": self._pick_objects,  # the object-picker baseline, eval.object_picker
        }
        handler = handlers.get(query.name)
        if handler is None:
            raise BackendError(f"offline reasoner cannot answer question '{query.name}'")
        try:
            value = handler(query.fields)
        except KeyError as exc:
            raise BackendError(
                f"offline reasoner: query '{query.name}' lacks field {exc}"
            ) from None
        return json.dumps(value, ensure_ascii=False)

    def plan(self, task: str, scene: Sequence[str] | None = None) -> list[KnownSubtask]:
        """Known subtasks for `task`: the best-fitting activities' (see `initial_hierarchy`)."""
        return [
            KnownSubtask(s["description"], tuple(s["items"]), s["activity"])
            for s in self.initial_steps(task, scene)
        ]

    def retrieve(self, task: str, k: int | None = None) -> list[tuple[str, float]]:
        """The `k` best-matching activities for `task` with their match scores, best first."""
        scores = self.activity_scores(task)
        order = np.argsort(-scores, kind="stable")[: k or self.config.retrieve]
        return [(self._activities[int(a)].name, float(scores[a])) for a in order]

    def _plan(self, task: str, limit: int | None) -> list[KnownSubtask]:
        """Known subtasks of the best activity (plus a close second), at most `limit`."""
        cfg = self.config
        scores = self.activity_scores(task)
        order = np.argsort(-scores, kind="stable")
        chosen = [int(order[0])]
        if len(order) > 1 and scores[order[1]] >= cfg.merge_ratio * scores[order[0]]:
            chosen.append(int(order[1]))
        if limit is None:
            limit = cfg.quick_subtasks if _QUICK & set(_words(task)) else cfg.max_subtasks
        share = [-(-limit // len(chosen))] * len(chosen)  # ceil split between activities
        picked: list[KnownSubtask] = []
        for a, quota in zip(chosen, share, strict=True):
            taken = 0
            for sub in self._activities[a].subtasks:
                if taken >= quota or len(picked) >= limit:
                    break
                if any(sub.description == p.description for p in picked):
                    continue
                picked.append(sub)
                taken += 1
        return picked

    # ------------------------------------------------------------ initial hierarchy

    def scene_name(self, item: str, scene: Sequence[str]) -> str | None:
        """The scene's name for what `item` denotes: the same name, else a name of the same kind
        (`ashita.text.kinds`: the kind's own name; for an item the tables know by its whole name
        also a name of its kind through the head noun, then a kind of it: a "coffee table" for
        "table"; never a broader name: not "furniture" for "sofa"), else, when the kinds cannot
        tell, a name whose embedding is close; None when the scene holds nothing of its kind."""
        from ashita.text.kinds import exact_kind_of, is_a, kind_of

        key = _readable(item).lower()
        by_key = {_readable(n).lower(): n for n in scene}
        if key in by_key:
            return by_key[key]
        exact, mine = exact_kind_of(key), kind_of(key)
        if mine is not None:
            # The plain name of the kind first ("lamp" for "bedside lamp", not "ceiling lamp").
            for name in scene:
                if exact_kind_of(name) == mine:
                    return name
            if exact is not None:
                # Of a kind the tables know by the whole name: a name of that kind through its
                # head noun, then a kind of it (a "coffee table" for "table"). An item known only
                # by its head noun takes neither: a bedside lamp is no ceiling lamp, a toilet
                # brush no toothbrush, an exercise mat no bath mat.
                for name in scene:
                    if kind_of(name) == mine:
                        return name
                for name in scene:
                    if is_a(name, mine):
                        return name
        unknown = [k for k, n in enumerate(scene) if mine is None or kind_of(n) is None]
        if not unknown:
            return None
        cos = self._scene_emb(scene)[unknown] @ self._encode([key])[0]
        best = int(np.argmax(cos))
        return scene[unknown[best]] if cos[best] >= self.config.scene_name_similarity else None

    def _scene_emb(self, scene: Sequence[str]) -> np.ndarray:
        key = tuple(scene)
        if getattr(self, "_scene_key", None) != key:
            self._scene_key = key
            self._scene_cache = self._encode([_readable(n) for n in scene])
        return self._scene_cache

    def initial_steps(self, task: str, scene: Sequence[str] | None = None) -> list[dict]:
        """Steps {"description", "items" (target first), "activity"} for `task`.

        The `retrieve` best activities are read in order of match; the best joins when it fits
        (match >= `fit_threshold`), another when its match is >= `merge_ratio` of the best (and >=
        `agree_threshold`), each adding at most `activity_steps` of its steps whose target is not
        yet acted on; a weaker one does not join a task that names objects the scene holds
        (`named_suffice`). With `scene` (names of objects the scene holds), items are renamed to
        the scene's names for their kinds, a step whose target the scene lacks is left out and so
        is a supporting item it lacks; objects the knowledge lists as serving a chosen activity
        get steps of their own (`relevance_step`). When no activity fits, or none of the fitting
        steps is possible in the scene, the steps come from `decompose`.
        """
        self._build()
        cfg = self.config
        limit = cfg.quick_subtasks if _QUICK & set(_words(task)) else cfg.max_subtasks
        scores = self.activity_scores(task)
        order = [int(a) for a in np.argsort(-scores, kind="stable")[: max(cfg.retrieve, 1)]]
        best = float(scores[order[0]])
        steps: list[dict] = []
        seen_targets: set[str] = set()
        seen_texts: set[str] = set()
        decomposition: list[list[dict]] = []  # `decompose(task, scene)`, made once when needed

        def decomposed() -> list[dict]:
            if not decomposition:
                decomposition.append(self.decompose(task, scene))
            return decomposition[0]

        most_relevant: list[list[dict]] = []  # the one object most relevant, however weakly

        def most_relevant_step() -> list[dict]:
            if not most_relevant:
                most_relevant.append(self.decompose(task, scene, min_relevance=-np.inf)[:1])
            return most_relevant[0]

        def add(step: dict) -> bool:
            target = step["items"][0]
            if target in seen_targets and step["description"] not in seen_texts:
                # A step on an object already acted on: it acts on its next item instead ("brush
                # your teeth at the sink" after "put toothpaste on the toothbrush": the sink).
                rest = [i for i in step["items"][1:] if i not in seen_targets]
                if rest:
                    target = rest[0]
                    step = {**step, "items": [target, *(i for i in step["items"] if i != target)]}
            if target in seen_targets or step["description"] in seen_texts:
                return False
            seen_targets.add(target)
            seen_texts.add(step["description"])
            steps.append(step)
            return True

        # Names against steps, both matched alike (plain word overlap): which of the two the task
        # reads as.
        match = self._text_match(task)
        by_name, by_step = match.by_name_plain, match.by_step
        # The task matches one of the best activity's steps (undiscounted) better than the
        # activity's names ("close the curtains", a step of the bedtime routine): it asks for that
        # step, so the routine's other steps, its serving objects and further activities stay out.
        one_step = cfg.step_match_is_step and by_step[order[0]] > by_name[order[0]]
        enough = 1 if one_step else cfg.min_steps
        acted = self.acted_on_items(task) if scene else []
        in_scene = [self.scene_name(item, scene) for item in acted] if scene else []
        absent_named = [item for item, name in zip(acted, in_scene, strict=True) if name is None]
        named_absent = bool(absent_named)
        named_present = any(name is not None for name in in_scene)
        chosen: list[int] = []
        for rank, a in enumerate(order):
            # The best activity must fit; the others join by their share of its match (below).
            if scores[a] < (cfg.fit_threshold if rank == 0 else cfg.agree_threshold):
                break
            if rank > 0 and scores[a] < cfg.merge_ratio * best and len(chosen) > 0:
                # Not a close match: only when the closer ones leave too few possible steps, and
                # not when the task names objects the scene holds (`named_suffice`: they are
                # what it asks for, not another activity's steps).
                if (cfg.named_suffice and named_present) or sum(
                    self._fit_step(s, scene) is not None
                    for c in chosen
                    for s in self._activities[c].subtasks
                ) >= enough:
                    break
            chosen.append(a)
        if cfg.named_suffice and named_present and len(chosen) > 1:
            # The task names objects the scene holds ("tidy up the kids' toys"): of the activities
            # that match it, those acting on one of them (tidying the living room: the toys into
            # the basket), not the one that merely matches the words (tidying the bedroom).
            present = {item for item, name in zip(acted, in_scene, strict=True) if name is not None}
            on_named = [a for a in chosen if present & self._activity_items[a]]
            if on_named:
                chosen = on_named
        if not chosen and scene and not named_absent:
            # The object most relevant to the task, however weakly (as the last resort below);
            # not when the task names an object the scene lacks: the most relevant object left
            # then stands in for it, and an activity agreeing with a stand-in is no evidence.
            top = decomposed()[:1] or most_relevant_step()
            chosen = (
                self._agreeing_activity(scene, order, scores, top[0]["items"][0]) if top else []
            )
        quota = -(-limit // max(len(chosen), 1))  # ceil split between merged activities
        step_fit = self.subtask_scores(task)
        task_words = _match_words(task)
        if cfg.activity_steps:
            quota = min(quota, cfg.activity_steps)
        for a in chosen:
            taken = 0
            subs = self._activities[a].subtasks
            if cfg.step_match_is_step and by_step[a] > by_name[a]:
                # Matched through a step: that step (and any as good), not the whole activity.
                mine = np.flatnonzero(self._act_of_subtask == a)
                best_fit = float(step_fit[mine].max())
                # Not the opposite act ("turn off the tv" is no "turn on the TV ..." step).
                subs = tuple(
                    self._subtasks[j]
                    for j in mine
                    if step_fit[j] >= best_fit - cfg.tie_margin
                    and not _opposite_switch(task_words, self._subtask_words[j])
                )
            for sub in subs:
                if taken >= quota:
                    break
                step = self._fit_step(sub, scene)
                if step is not None and add(step):
                    taken += 1
        if chosen and scene and len(steps) < limit and not one_step:
            for step in self._serving_steps(task, chosen, scene, scores):
                if len(steps) >= limit:
                    break
                add(step)
        # Objects the task names that the scene lacks get a step of their own (reported absent),
        # unless a chosen activity uses them only beside its targets (the tea of "make tea":
        # what the kettle and the mug are for, not an object to fetch).
        props = {
            i for a in chosen for sub in self._activities[a].subtasks for i in sub.items[1:]
        } - {sub.items[0] for a in chosen for sub in self._activities[a].subtasks}
        missing = self._missing_named(
            task, [item for item in absent_named if item not in props], len(acted), scores, step_fit
        )
        for step in missing:
            add(step)
        if len(steps) < limit:
            # Objects the task itself names (or that are very relevant to it) get their steps
            # too; when too few steps fit, any object relevant enough does -- unless the task
            # names an object the scene lacks: then no look-alike stands in for it.
            for step in decomposed():
                if len(steps) >= limit:
                    break
                if (
                    missing or (cfg.named_suffice and named_present) or len(steps) >= enough
                ) and step["relevance"] < cfg.fill_relevance:
                    break
                add(step)
        if not steps and scene:
            # Nothing known fits the scene: the scene object most relevant to the task.
            steps = list(most_relevant_step())
        if not steps:
            # No scene given: the best activity as known.
            for sub in self._activities[order[0]].subtasks:
                add(
                    {
                        "description": sub.description,
                        "items": list(sub.items),
                        "activity": sub.activity,
                    }
                )
        return steps[:limit]

    def _missing_named(
        self,
        task: str,
        absent: Sequence[str],
        n_acted: int,
        scores: np.ndarray,
        step_fit: np.ndarray,
    ) -> list[dict]:
        """A step for each of `absent`, the known objects the task names (of its `n_acted`) that
        the scene holds nothing of the kind of ("do some work on the computer" in a house without
        one): its item keeps the task's name, so grounding reports it absent instead of acting on
        a look-alike."""
        steps = []
        for item in absent:
            if n_acted == 1 and self._short_command(task):
                description = strip_location(task)  # "pick up the phone": the command itself
            else:
                # A known step on it reads right only when its activity matches the task.
                description = self._describe(
                    task, item, None, scores, step_fit, self.config.agree_threshold
                )
            steps.append({"description": description, "items": [item], "activity": ""})
        return steps

    def _agreeing_activity(
        self, scene: Sequence[str], order: Sequence[int], scores: np.ndarray, target: str
    ) -> list[int]:
        """No activity fits by its match alone: the best of the retrieved ones (`order`, matches
        `scores`) that matches at least `agree_threshold` and acts on `target`, the object
        `decompose` finds most relevant to the task (two independent signals, the text match and
        the task's object, agree), or none."""
        cfg = self.config
        for a in order:
            if scores[a] < cfg.agree_threshold:
                break
            for sub in self._activities[a].subtasks:
                step = self._fit_step(sub, scene)
                if step is not None and step["items"][0] == target:
                    return [int(a)]
        return []

    def _fit_step(self, sub: KnownSubtask, scene: Sequence[str] | None) -> dict | None:
        if scene is None:
            return {
                "description": sub.description,
                "items": list(sub.items),
                "activity": sub.activity,
            }
        names = [self.scene_name(item, scene) for item in sub.items]
        if names[0] is None:
            # A part the map does not show: the step acts on the whole it belongs to, when that
            # is one of the step's own items ("turn on the tap at the sink": the sink).
            whole = next(
                (
                    k
                    for k, (item, name) in enumerate(zip(sub.items, names, strict=True))
                    if k and name is not None and item in _WHOLES.get(sub.items[0], ())
                ),
                None,
            )
            if whole is None:
                return None
            order = [whole, *(k for k in range(len(names)) if k != whole)]
            sub = KnownSubtask(sub.description, tuple(sub.items[k] for k in order), sub.activity)
            names = [names[k] for k in order]
        description = sub.description
        items: list[str] = []
        keep = 1 + self.config.support_items
        for item, name in zip(sub.items, names, strict=True):
            if name is None or name in items:
                continue
            items.append(name)
            shown = _readable(name)
            if shown != item and len(items) <= keep:
                description = re.sub(rf"\b{re.escape(item)}\b", shown, description)
        return {"description": description, "items": items, "activity": sub.activity}

    def _describe(
        self,
        task: str,
        name: str,
        scene: Sequence[str] | None,
        scores: np.ndarray,
        step_fit: np.ndarray,
        least: float = -np.inf,
    ) -> str:
        """A step acting on the object `name`: the known step on its item that fits the task best
        (its activity's match in `scores` plus its own match in `step_fit`), its object renamed;
        "use the X" when none reads true in the scene or none's activity matches the task at
        least `least`; never one switching the other way ("turn on the TV ..." for "switch off the
        telly")."""
        item = self.resolve_item(name)
        words = _match_words(task)
        candidates = [
            j
            for j in (self._steps_on.get(item, []) if item is not None else [])
            if scores[self._act_of_subtask[j]] >= least
            and not _opposite_switch(words, self._subtask_words[j])
        ]
        if scene is not None:
            # Only a known step whose other items the scene holds reads true in it.
            candidates = [
                j
                for j in candidates
                if all(self.scene_name(i, scene) is not None for i in self._subtasks[j].items[1:])
            ]
        if not candidates:
            return f"use the {_readable(name)}"
        fit = [float(scores[self._act_of_subtask[j]]) + float(step_fit[j]) for j in candidates]
        sub = self._subtasks[candidates[int(np.argmax(fit))]]
        return re.sub(rf"\b{re.escape(sub.items[0])}\b", _readable(name), sub.description)

    def _serving_steps(
        self, task: str, chosen: Sequence[int], scene: Sequence[str], scores: np.ndarray
    ) -> list[dict]:
        """Steps on the scene's objects that serve a chosen activity without being in one of its
        subtasks (the knowledge's `relevance`, at least `relevance_step`): the cup for making
        coffee, the trash can for clearing the table. Strongest first; none when `relevance_step`
        is 1.0."""
        cfg = self.config
        if cfg.relevance_step >= 1.0:
            return []
        names = {self._activities[a].name for a in chosen}
        weight = {
            item: max(w.get(n, 0.0) for n in names) for item, w in self.knowledge.relevance.items()
        }
        ranked = sorted((-w, item) for item, w in weight.items() if w >= cfg.relevance_step)
        step_fit = self.subtask_scores(task)
        steps = []
        for _, item in ranked:
            name = self.scene_name(item, scene)
            if name is not None:
                # Only a step of an activity that matches the task reads right here (not "wash
                # your face at the sink" for tidying the kitchen).
                description = self._describe(
                    task, name, scene, scores, step_fit, cfg.agree_threshold
                )
                steps.append({"description": description, "items": [name], "activity": ""})
        return steps

    def decompose(
        self, task: str, scene: Sequence[str] | None = None, min_relevance: float | None = None
    ) -> list[dict]:
        """Steps built from the task's own words and the scene's objects, for a task no known
        activity fits: each object the task names, then each scene object relevant to the task
        (relevance: named in the task, in a retrieved activity, or close in embedding), acted on by
        the known step that fits the task best among those acting on it ("use the X" when none)."""
        self._build()
        cfg = self.config
        named = self.acted_on_items(task)
        pool = (
            list(scene)
            if scene is not None
            else list(
                dict.fromkeys(
                    [
                        *named,
                        *(
                            i
                            for a, _ in self.retrieve(task)
                            for i in self.knowledge.activity(a).items
                        ),
                    ]
                )
            )
        )
        if not pool:
            return []
        scores = self.activity_scores(task)
        task_emb = self._encode([task])[0]
        pool_emb = self._encode([_readable(n) for n in pool])
        cosine = pool_emb @ task_emb
        acted = self.without_landmarks(task)
        words = _content(acted)
        from ashita.text.kinds import kind_of

        # A kind the task names through an object the scene holds by that very name ("the dining
        # table") does not make every object of the kind named (not the desk, not the coffee table).
        items = [self.resolve_item(n) for n in pool]
        text_words = _LETTERS_ONLY.findall(acted.lower())
        said = {
            k
            for k, n in enumerate(pool)
            if _content(n) and _content(n) <= words and _says_words(text_words, n)
        }
        by_name = {kind_of(pool[k]) for k in said}
        task_kinds = _kinds_in(acted) - by_name
        # Likewise a known item the task names that the scene holds by the task's own words ("wipe
        # the kitchen counter") is that object, not every scene object whose name resolves to the
        # same item (the bathroom counter, by its head noun "counter").
        named_by_name = {items[k] for k in said} - {None}
        # A kind the task names by its general word ("put the apple on the table") is one object
        # of that kind, the scene name closest to the task (the dining table), not every table,
        # desk and counter.
        chosen_for_kind = set()
        for kind in sorted(task_kinds):
            of_kind = [k for k, n in enumerate(pool) if _names_kind(n, frozenset({kind}))]
            if of_kind:
                chosen_for_kind.add(max(of_kind, key=lambda k: (float(cosine[k]), -k)))
        relevance = []
        for k, item in enumerate(items):
            in_text = (
                k in said
                or (item is not None and item in named and item not in named_by_name)
                or k in chosen_for_kind
            )
            known = 0.0
            if item is not None:
                acts = [self._act_of_subtask[j] for j in self._steps_on.get(item, [])]
                known = max((float(scores[a]) for a in acts), default=0.0)
            relevance.append(max(1.0 if in_text else 0.0, 0.5 * known + 0.5 * float(cosine[k])))
        ranked = sorted(range(len(pool)), key=lambda k: (-relevance[k], pool[k]))
        step_fit = self.subtask_scores(task)
        # A short command acting on one object it names ("turn on the lamp by the couch") is
        # that object's step, in the task's own words.
        own = [k for k in range(len(pool)) if relevance[k] >= 1.0]
        own_words = self._short_command(task) and len(own) == 1
        steps: list[dict] = []
        for k in ranked[: cfg.max_subtasks]:
            least = cfg.decompose_min_relevance if min_relevance is None else min_relevance
            if relevance[k] < least:
                break
            name = pool[k]
            if own_words and k == own[0]:
                description = strip_location(task)
            else:
                description = self._describe(task, name, scene, scores, step_fit)
            steps.append(
                {
                    "description": description,
                    "items": [name],
                    "activity": "",
                    "relevance": round(relevance[k], 4),
                }
            )
        return steps

    def _initial_hierarchy(self, fields: dict) -> dict:
        scene = fields.get("scene_objects")
        scene = [str(n) for n in scene] if scene else None
        subtasks = []
        used: set[str] = set()
        for step in self.initial_steps(str(fields["task"]), scene):
            # An item already owned by an earlier step is left out (same name, same embedding: H-IB
            # could not tell the two apart), unless the step would be left with nothing.
            target = step["items"][0]
            support = [i for i in step["items"][1:] if i not in used and i != target]
            keep = self.config.support_items if scene else 3
            items = [target, *support[:keep]]
            used.update(items)
            subtasks.append(
                {"description": step["description"], "items": items, "target": items[0]}
            )
        return {"subtasks": subtasks}

    def score_items_for(self, items: Sequence[str], action: str) -> dict[str, float]:
        """Score of each item being required for `action` (see the module docstring)."""
        cfg = self.config
        match = self._text_match(action)
        act = self._activity_score(match.by_name, match.by_step)
        sub = match.subtasks
        # Step against activity, both matched alike (plain word overlap, as in `initial_steps`):
        # the weighted names' match runs higher and would draw explicit steps to whole activities.
        plain = self._activity_score(match.by_name_plain, match.by_step)
        best_sub, best_plain = float(sub.max()), float(plain.max())
        low, high = cfg.confident_match
        confidence = float(np.clip((max(best_sub, best_plain) - low) / (high - low), 0.0, 1.0))
        mentioned = set(self.mentioned_items(action))
        action_words = _content(action)
        subtask_mode = best_sub >= best_plain
        if subtask_mode:
            top = [int(j) for j in np.flatnonzero(sub >= best_sub - cfg.tie_margin)]
            required = {i for j in top for i in self._subtasks[j].items}
            activities = sorted({int(self._act_of_subtask[j]) for j in top})
        else:
            best_act = float(act.max())
            activities = [int(a) for a in np.flatnonzero(act >= best_act - cfg.tie_margin)]
            required = set()
        names = [self._activities[a].name for a in activities]
        item_texts = [str(i) for i in items]
        cosine = self._encode(item_texts) @ self._encode([action])[0]
        scores: dict[str, float] = {}
        for text, cos in zip(item_texts, cosine, strict=True):
            fallback = 0.7 * float(np.clip(cos, 0.0, 1.0))
            item = self.resolve_item(text)
            if item is None:
                score = fallback
            else:
                weight = max(self.knowledge.relevance.get(item, {}).get(n, 0.0) for n in names)
                in_activity = any(item in self._activity_items[a] for a in activities)
                if subtask_mode:
                    if item in required:
                        known = REQUIRED
                    elif in_activity:
                        known = 0.6
                    elif weight > 0:
                        known = 0.3 + 0.3 * weight
                    else:
                        known = UNRELATED
                else:
                    if in_activity:
                        known = ACTIVITY_REQUIRED
                    elif weight > 0:
                        known = 0.45 + 0.4 * weight
                    else:
                        known = UNRELATED
                score = confidence * known + (1.0 - confidence) * fallback
            words = _content(text)
            named = (item is not None and item in mentioned) or (
                bool(words) and words <= action_words
            )
            if named:
                score = max(score, 0.95)
            scores[text] = round(float(np.clip(score, 0.0, 1.0)), 4)
        return scores

    def _score_items(self, fields: dict) -> dict:
        return {"scores": self.score_items_for(list(fields["items"]), str(fields["action"]))}

    def _new_subtasks(self, fields: dict) -> dict:
        cfg = self.config
        task = str(fields["task"])
        given = [str(i) for i in fields["items"]]
        previous = [str(s) for s in fields.get("previous_steps", [])]
        resolved = {g: self.resolve_item(g) for g in given}
        act = self.activity_scores(task)
        # Steps of activities far from the task would read as nonsense in it ("brush your teeth" in
        # a dinner); their items fall through to the generic steps below.
        done = act[self._act_of_subtask] < cfg.new_step_activity_ratio * act.max()
        for step in previous:
            done |= self.subtask_scores(step) >= cfg.previous_step_similarity
        unassigned = list(given)
        steps: list[dict] = []
        while unassigned:
            best_key, best_j, best_cover = None, -1, []
            for j, sub in enumerate(self._subtasks):
                if done[j]:
                    continue
                cover = [g for g in unassigned if resolved[g] in sub.items]
                if not cover:
                    continue
                key = (len(cover) * (0.5 + max(float(act[self._act_of_subtask[j]]), 0.0)), -j)
                if best_key is None or key > best_key:
                    best_key, best_j, best_cover = key, j, cover
            if best_key is None:
                break
            order = self._subtasks[best_j].items
            best_cover.sort(key=lambda g: order.index(resolved[g]))
            steps.append({"description": self._subtasks[best_j].description, "items": best_cover})
            done[best_j] = True
            unassigned = [g for g in unassigned if g not in best_cover]
        places = [g for g in unassigned if resolved[g] in self.knowledge.places]
        things = [g for g in unassigned if g not in places]
        for thing in things:
            if places:
                place = places.pop(0)
                description = f"put the {_readable(thing)} on the {_readable(place)}"
                steps.append({"description": description, "items": [thing, place]})
            else:
                description = f"use the {_readable(thing)} to {task}"
                steps.append({"description": description, "items": [thing]})
        for place in places:
            steps.append({"description": f"use the {_readable(place)} to {task}", "items": [place]})
        return {"subtasks": steps}

    def _items_for_subtask(self, fields: dict) -> dict:
        subtask = str(fields["subtask"])
        named = self.mentioned_items(subtask)
        if not named:
            # An object named by a word of its kind the knowledge lists under another name ("the
            # bathroom light": a lamp). A step's first word is its verb ("brush your teeth").
            from ashita.text.kinds import kind_name

            rest = subtask.split(None, 1)[1] if len(subtask.split()) > 1 else ""
            named = [
                item
                for item in dict.fromkeys(
                    self.resolve_item(kind_name(k)) for k in sorted(_kinds_in(rest))
                )
                if item is not None
            ]
        if named:
            return {"items": named[:3]}
        task = str(fields.get("task", ""))
        score = self.subtask_scores(subtask)
        if task:
            # Prefer steps of activities that fit the task ("rinse" in cooking vs in bathing).
            score = score + 0.2 * self.activity_scores(task)[self._act_of_subtask]
        best = int(np.argmax(score))
        return {"items": [self._subtasks[best].items[0]]}

    def _pick_objects(self, fields: dict) -> dict:
        from ashita.eval.object_picker import offline_picks

        return {"object_ids": offline_picks(self, fields)}

    def _ground_objects(self, fields: dict) -> dict:
        cfg = self.config
        task = str(fields["task"])
        objects = list(fields["objects"])
        if not objects:
            return {"subtasks": []}
        ids = [int(o["id"]) for o in objects]
        labels = [str(o["label"]) for o in objects]
        centers = np.array([[float(c) for c in o["center"]] for o in objects], dtype=np.float64)
        label_items = [self.resolve_item(label) for label in labels]
        label_emb = self._encode(labels)

        def similarity(item: str) -> np.ndarray:
            sim = label_emb @ self._encode([item])[0]
            exact = np.array([li == item for li in label_items])
            return np.where(exact, 1.0, sim)

        limit = cfg.quick_subtasks if _QUICK & set(_words(task)) else cfg.max_subtasks
        plan = self._plan(task, limit=10**6)  # every subtask of the chosen activities
        grounded: list[tuple[str, list[tuple[str, np.ndarray]]]] = []
        for sub in plan:
            per_item = []
            for item in sub.items:
                sim = similarity(item)
                if sim.max() >= cfg.ground_min_similarity:
                    per_item.append((item, sim))
            if per_item:
                grounded.append((sub.description, per_item))
            if len(grounded) >= limit:
                break
        if not grounded:
            sim = label_emb @ self._encode([task])[0]
            best = int(np.argmax(sim))
            return {
                "subtasks": [
                    {"description": f"go to the {labels[best]}", "object_ids": [ids[best]]}
                ]
            }

        # First pass: best label per item; second: among near-ties, the object nearest the others.
        first = [[int(np.argmax(sim)) for _, sim in per_item] for _, per_item in grounded]
        chosen_all = np.array([k for row in first for k in row])
        result = []
        for (description, per_item), row in zip(grounded, first, strict=True):
            picks: list[int] = []
            for (_, sim), k0 in zip(per_item, row, strict=True):
                ties = np.flatnonzero(sim >= sim[k0] - 0.02)
                if len(ties) > 1:
                    others = chosen_all[chosen_all != k0]
                    anchor = centers[others].mean(axis=0) if len(others) else centers[k0]
                    dist = np.linalg.norm(centers[ties] - anchor, axis=1)
                    k0 = int(ties[np.lexsort((np.array(ids)[ties], np.round(dist, 6)))[0]])
                if ids[k0] not in picks:
                    picks.append(ids[k0])
            result.append({"description": description, "object_ids": picks})
        return {"subtasks": result}
