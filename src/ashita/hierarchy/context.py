"""Spatially coherent grounding: choose each task's object instances jointly (an extension).

Every item of a task chooses one instance (a connected group of overlapping primitives from the H-IB
clusters labelled with its name) so that the task's choices trade embedding match against a robust
pull towards a common task centre; rooms named in the texts pull items towards their furniture. Why
and how: docs/context-grounding.md; the measurements behind the defaults: docs/benchmark-notes.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from ashita import checks
from ashita.data import PrimitiveSet
from ashita.hierarchy.bottom_up import BottomUp
from ashita.hierarchy.entities import EntityIndex
from ashita.hierarchy.references import Reference
from ashita.hierarchy.relational import room_penalty
from ashita.hierarchy.top_down import Node, NodeTable
from ashita.text.vocab import normalise_name as name_key


@dataclass(frozen=True)
class ContextConfig:
    """Settings of the joint per-task choice of instances."""

    sigma: float = 1.0
    """Spatial scale (metres) of a task's spread."""
    cap: float = 4.5
    """Largest spatial penalty one item pays (nats), so an item elsewhere does not drag the task."""
    temperature: float = 0.05
    """Temperature of the softmax over an item's instances of their cosine similarity."""
    touch: float = 0.05
    """Primitives whose boxes are closer than this (metres) belong to one instance."""
    similarity_floor: float = 0.75
    """Candidates less similar to the name than this fraction of the best candidate are dropped, so
    a support that fell into the cluster (the nightstand under a lamp) is not part of the lamp."""
    global_candidates: int = 0
    """Also consider this many of the scene's primitives most similar to the name, whatever their
    H-IB cluster (0, the default: an item grounds only where H-IB gave its name a cluster; more
    grounds absent items on look-alikes, see docs/benchmark-notes.md)."""
    step_room_weight: float = 2.0
    """Weight of a room named in the step itself, against 1 for a room named only by its task: the
    step's own words ("from the kitchen cupboard") outrank the task's room."""
    refine_steps: int = 5
    """Alternations of centre-mean and choice after the exhaustive centre search."""
    room_anchors: bool = True
    """Room words in a step's (else its task's) text ("the kitchen sink", "in the guest bathroom")
    pull its items towards the furniture that marks such a room (`rooms.json`)."""
    room_ranks: bool = True
    """A rank word before the room word ("the main bathroom", "the guest bedroom") picks one room
    of the kind by its size, found from the map's floor segments or else its furniture
    (`room_cells`): the pull is then towards that room's anchors only. Off: any room of the kind
    pulls alike."""
    distinct_twins: bool = True
    """Items of one task with the same name (two steps each needing "a plant") take different
    instances while there are enough: a task names an object twice for two objects. With
    `coreference` this applies only to same-named items that the step texts do not tie (different
    words that the LLM gave one name); without it, to all (the rule before relations and
    coreference, kept as the `ashita-context-v1` benchmark row)."""
    coreference: bool = True
    """Items of one task that its steps name with the same head noun, or refer back to ("it",
    "there", "back to the desk"), take ONE instance; "the other / another / a second X" takes
    another instance (`hierarchy.relational`)."""
    relations: bool = True
    """Use the relations of a step's text to landmarks ("the lamp on the nightstand"), its
    superlatives ("the nearest bin") and left/right/behind frames (`hierarchy.references`,
    `hierarchy.predicates`); needs the scene's text encoder to find landmarks."""
    text_in_analysis: bool = False
    """Also read relations and coreference from the steps in task-analysis mode, where the step
    texts are the LLM's own ("dry off with a towel on the bath mat" describes the action, not which
    towel). Off: task analysis grounds same-named items as distinct instances, without relations."""
    llm_parse: bool = False
    """Parse the step texts with the pipeline's LLM instead of the rules (`references.
    parse_with_llm`; falls back to the rules per step; the offline reasoner always uses the rules)."""
    relation_weight: float = 1.0
    """Weight of the relation and superlative log-degrees against the instance log-probabilities."""
    landmark_floor: float = 0.9
    """Landmark candidates: primitives at least this fraction as similar to the landmark's name as
    the most similar primitive of the scene."""
    room_coherence: float = 2.0
    """Nats an item pays for an instance in another room than its task centre's (rooms from the
    map's floor segments or furniture, `room_cells`; the centre's room: that of the candidate at
    the centre): a task is mostly done in one room, and a wall is no gap the spatial term sees
    (the cup 1.4 m from the coffee machine but behind the dining-room wall). Needs the scene's
    text encoder; 0 turns it off (the `ashita-context-v1` row). Measured: docs/context-grounding.md."""
    part_kinds: bool = False
    """The parts of one instance share its kind: when the instance's most similar primitive is
    named (by the word bank) as the item's kind, a touching primitive named as another kind (the
    stand under a tv, which "tv" matches at 0.78) is a neighbour, not a part, and leaves the
    instance, whose position then stays on the object. Needs the scene's text encoder. Off by
    default: it raises dev gt grounding by 1.5 points but the shipped step model, a logistic, no
    longer fits the result (held-out gt step ECE 0.020 -> 0.038, docs/context-grounding.md); off,
    every touching candidate is a part."""

    def __post_init__(self) -> None:
        checks.positive("sigma", self.sigma, checks.MAX_METRES)
        checks.finite("sigma", self.sigma, 1e-6)
        checks.finite("cap", self.cap, 0.0, 1e6)
        checks.finite("temperature", self.temperature, 1e-6, 1e6)
        checks.finite("touch", self.touch, 0.0, checks.MAX_METRES)
        checks.unit_interval("similarity_floor", self.similarity_floor)
        checks.integer("global_candidates", self.global_candidates, 0, 1_000_000)
        checks.finite("step_room_weight", self.step_room_weight, 0.0, 1e6)
        checks.integer("refine_steps", self.refine_steps, 0, 10_000)
        checks.finite("relation_weight", self.relation_weight, 0.0, 1e6)
        checks.unit_interval("landmark_floor", self.landmark_floor)
        checks.finite("room_coherence", self.room_coherence, 0.0, 1e6)


def _anchor_tree(marks: np.ndarray):
    """k-d tree of a room's anchor positions (nearest anchor per instance in O(log M))."""
    from scipy.spatial import cKDTree

    return cKDTree(marks)


@dataclass(frozen=True)
class RoomKind:
    """A kind of room: the words that name it, the furniture that marks it, and the fixtures of
    which one such room has one (`seeds`: a bathroom's toilet, a bedroom's bed)."""

    words: tuple[str, ...]
    anchors: tuple[str, ...]
    seeds: tuple[str, ...] = ()


def load_rooms() -> tuple[RoomKind, ...]:
    """The shipped room vocabulary (`hierarchy/rooms.json`)."""
    import json
    from importlib import resources

    doc = json.loads(
        (resources.files("ashita.hierarchy") / "rooms.json").read_text(encoding="utf-8")
    )
    return tuple(
        RoomKind(tuple(r["words"]), tuple(r["anchors"]), tuple(r.get("seeds", ())))
        for r in doc["rooms"]
    )


@dataclass(frozen=True)
class RoomMention:
    """The room a text names: its kind (index into the room vocabulary) and, when the text picks
    one room of the kind by a rank word ("the guest bathroom"), its rank by size."""

    kind: int
    rank: int | None = None


def room_mention(text: str, rooms: tuple[RoomKind, ...]) -> RoomMention | None:
    """The room kind a text names (the longest matching room word wins) and its rank word
    (`RANK_WORDS`): one inside the room word ("guest room"), else the word just before an
    occurrence of it ("the main bedroom", "the guest's bathroom"). A size word ("small") counts
    only when the room word ends the phrase: "the small bathroom mirror" is a small mirror."""
    import re

    from ashita.text.vocab import RANK_WORDS, SIZE_WORDS, STOP_WORDS

    words = [w for w in re.sub(r"[^a-z]+", " ", text.lower()).split() if w != "s"]  # possessives
    best: int | None = None
    best_word: tuple[str, ...] = ()
    for k, room in enumerate(rooms):
        for word in room.words:
            parts = tuple(word.split())
            spans = any(tuple(words[i : i + len(parts)]) == parts for i in range(len(words)))
            if spans and len(word) > len(" ".join(best_word)):
                best, best_word = k, parts
    if best is None:
        return None
    inside = [RANK_WORDS[w] for w in best_word if w in RANK_WORDS]
    if inside:
        return RoomMention(best, inside[0])
    n = len(best_word)
    for i in range(1, len(words) - n + 1):
        if tuple(words[i : i + n]) != best_word or words[i - 1] not in RANK_WORDS:
            continue
        after = words[i + n] if i + n < len(words) else None
        if words[i - 1] in SIZE_WORDS and after is not None and after not in STOP_WORDS:
            continue
        return RoomMention(best, RANK_WORDS[words[i - 1]])
    return RoomMention(best)


def step_mention(
    text: str, task: RoomMention | None, rooms: tuple[RoomKind, ...]
) -> RoomMention | None:
    """The room a step's text names; a room of its task's kind without a rank word is the task's
    ("hang a towel in the bathroom" in "tidy the main bathroom": the main bathroom)."""
    found = room_mention(text, rooms)
    if found is not None and task is not None and found.kind == task.kind and found.rank is None:
        return task
    return found


def mentioned_room(text: str, rooms: tuple[RoomKind, ...]) -> int | None:
    """Index of the room kind a text names (the longest matching room word wins), else None."""
    found = room_mention(text, rooms)
    return None if found is None else found.kind


#: Farthest a primitive lies (metres, in plan) from a room's seed to count as part of that room.
ROOM_REACH = 6.0


@dataclass(frozen=True)
class RoomCell:
    """A room the map shows: its kind (index into the room vocabulary), the rows of the
    primitives in it, its plan area (square metres) and whether that is a floor segment's."""

    kind: int
    rows: np.ndarray
    area: float
    floor: bool


def _seed_instances(prims: PrimitiveSet, rows: np.ndarray, gap: float = 0.05) -> list[np.ndarray]:
    """Plan positions of the groups of primitives among `rows` whose boxes come within `gap`
    metres of each other (touching parts of one object), ordered by position."""
    if rows.size == 0:
        return []
    component = touching_groups(prims, rows, gap)
    found = [
        prims.centers[rows[component == c], :2].mean(axis=0) for c in range(component.max() + 1)
    ]
    return sorted(found, key=lambda p: (float(p[0]), float(p[1])))


def _on_floors(centres: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per plan point (M, 2), the index of the smallest plan box [lo, hi] (F, 2) holding it, -1
    for none; candidates by a binary search on the sorted x (no (M, F) matrix)."""
    out = np.full(centres.shape[0], -1, dtype=np.int64)
    if lo.shape[0] == 0 or centres.shape[0] == 0:
        return out
    best = np.full(centres.shape[0], np.inf)
    order = np.argsort(centres[:, 0], kind="stable")
    xs = centres[order, 0]
    area = np.prod(hi - lo, axis=1)
    for f in np.argsort(area, kind="stable").tolist():
        start, stop = np.searchsorted(xs, lo[f, 0], "left"), np.searchsorted(xs, hi[f, 0], "right")
        cand = order[start:stop]
        inside = cand[(lo[f, 1] <= centres[cand, 1]) & (centres[cand, 1] <= hi[f, 1])]
        take = inside[area[f] < best[inside]]
        out[take], best[take] = f, area[f]
    return out


def room_cells(
    prims: PrimitiveSet, word_labels: list[str], rooms: tuple[RoomKind, ...]
) -> list[RoomCell]:
    """The rooms a map shows, by kind (floor segments first, then by position).

    Where the map has floor segments (primitives the word bank names "floor"), each floor is a
    room: its members are the primitives over it (over the smallest floor, where floors overlap),
    its kind the room kind most of whose anchors and seeds are among them, its area the floor's.
    A floor under two or more instances of one kind's seed is not one room (a floor that spans
    the house): its primitives count as on no floor. Elsewhere, rooms are estimated from the
    furniture: every instance of a room kind's seed (a connected group of touching primitives
    named so) on no floor starts a room, unless that kind already has floor segments, and every
    other primitive on no floor, building structure aside, joins the nearest seed within
    `ROOM_REACH` in plan (a Voronoi partition by the seeds); the area is the plan bounding box of
    its members. Floor and furniture areas are not compared within a kind.
    """
    from ashita.text.vocab import is_structure

    plan_lo, plan_hi = prims.mins[:, :2], prims.maxs[:, :2]
    floors = np.flatnonzero([label == "floor" for label in word_labels])
    free = np.flatnonzero([not is_structure(label) for label in word_labels])
    on_floor = _on_floors(prims.centers[free, :2], plan_lo[floors], plan_hi[floors])
    marks = [set(room.anchors) | set(room.seeds) for room in rooms]
    out: list[RoomCell] = []
    by_floor = np.argsort(on_floor, kind="stable")
    bounds = np.searchsorted(on_floor[by_floor], np.arange(floors.size + 1))
    for f in np.lexsort((plan_lo[floors, 1], plan_lo[floors, 0])).tolist():
        members = np.sort(free[by_floor[bounds[f] : bounds[f + 1]]])
        if members.size == 0:
            continue
        labels = [word_labels[r] for r in members]
        twins = any(  # seeds over 1 m apart: two rooms' fixtures, not the parts of one
            len(_seed_instances(prims, members[[lab in room.seeds for lab in labels]], 1.0)) > 1
            for room in rooms
            if room.seeds
        )
        votes = [sum(lab in kind_marks for lab in labels) for kind_marks in marks]
        if twins:
            on_floor[np.isin(free, members)] = -1
        elif max(votes) > 0:
            area = float(np.prod(plan_hi[floors[f]] - plan_lo[floors[f]]))
            out.append(RoomCell(int(np.argmax(votes)), members, area, True))
    floored = {cell.kind for cell in out}
    loose = free[on_floor == -1]
    seeds: list[tuple[int, np.ndarray]] = []  # (kind, (2,) plan position)
    for kind, room in enumerate(rooms):
        if kind not in floored:
            rows = loose[[word_labels[r] in room.seeds for r in loose]]
            seeds += [(kind, p) for p in _seed_instances(prims, rows)]
    if seeds:
        from scipy.spatial import cKDTree

        dist, nearest = cKDTree(np.stack([p for _, p in seeds])).query(prims.centers[loose, :2])
        for s, (kind, _) in enumerate(seeds):
            members = loose[(nearest == s) & (dist <= ROOM_REACH)]
            if members.size == 0:  # a seed at the same place as another
                continue
            lo, hi = plan_lo[members].min(axis=0), plan_hi[members].max(axis=0)
            out.append(RoomCell(kind, members, float(np.prod(hi - lo)), False))
    return sorted(out, key=lambda cell: cell.kind)


def ranked_room(cells: list[RoomCell], kind: int, rank: int) -> np.ndarray | None:
    """Member rows of the room of `kind` that has `rank` by area (0 the largest, -1 the smallest;
    clipped to the rooms there are), or None when the map shows fewer than two such rooms."""
    of_kind = [(cell.area, k, cell.rows) for k, cell in enumerate(cells) if cell.kind == kind]
    if len(of_kind) < 2:
        return None
    of_kind.sort(key=lambda t: (-t[0], t[1]))
    pick = min(rank, len(of_kind) - 1) if rank >= 0 else max(len(of_kind) + rank, 0)
    return of_kind[pick][2]


def room_anchor_rows(
    prims: PrimitiveSet,
    word_labels: list[str],
    rooms: tuple[RoomKind, ...],
    mention: RoomMention,
    cells: list[RoomCell] | None = None,
) -> np.ndarray:
    """Rows of the primitives that mark the room a text names: its kind's anchors, and
    with a rank word ("the guest bathroom") only those inside the room of that rank by size, when
    the map shows several rooms of the kind (`room_cells`); its seeds when it holds no anchor."""
    room = rooms[mention.kind]
    marks = set(room.anchors)
    rows = np.flatnonzero([label in marks for label in word_labels])
    if mention.rank is None or not room.seeds:
        return rows
    cells = room_cells(prims, word_labels, rooms) if cells is None else cells
    inside = ranked_room(cells, mention.kind, mention.rank)
    if inside is None:
        return rows
    marked = np.intersect1d(rows, inside)
    if marked.size == 0:  # a room known by its seed only (a couch, no "sofa" anchor): the seed
        seeds = set(room.seeds)
        marked = inside[[word_labels[r] in seeds for r in inside]]
    return marked


@dataclass(frozen=True)
class Instance:
    """Candidate object: scene rows of its primitives, its position and similarity to the name."""

    rows: tuple[int, ...]
    position: np.ndarray
    similarity: float


def candidate_rows(
    index: EntityIndex, bu: BottomUp, similarities: np.ndarray, extra: int = 0
) -> dict[str, np.ndarray]:
    """Per item name: scene rows of kept primitives whose H-IB item cluster carries that name.

    When H-IB gave the name no cluster (its items lost the tie to a same-named item, or were
    absorbed), the kept primitives whose most similar item has the name are used instead.
    """
    level = bu.levels[0]
    cluster_label = np.argmax(level.p_t_given_s, axis=1)
    item_of_primitive = cluster_label[level.assignment]
    names = [name_key(n) for n in index.item_names]
    best_item = np.argmax(similarities[bu.kept_rows], axis=1)
    out: dict[str, np.ndarray] = {}
    for key in sorted(set(names)):
        same = np.asarray([n == key for n in names])
        rows = bu.kept_rows[same[item_of_primitive]]
        if rows.size == 0:
            rows = bu.kept_rows[same[best_item]]
        if extra > 0:
            column = int(np.flatnonzero(same)[0])
            order = np.argsort(-similarities[bu.kept_rows, column], kind="stable")[:extra]
            rows = np.union1d(rows, bu.kept_rows[order])  # only H-IB inputs can hang under nodes
        out[key] = np.asarray(rows, dtype=np.int64)
    return out


def touching_pairs(lo: np.ndarray, hi: np.ndarray) -> sparse.csr_matrix:
    """(M, M) boolean adjacency of the boxes [lo, hi] that overlap (each box with itself).

    Pairs come from a k-d tree of the box centres within the largest possible centre distance
    (Chebyshev), then the exact interval test: memory and time grow with the touching pairs, not
    M^2 (a name with thousands of candidates on a building-scale map).
    """
    from scipy.spatial import cKDTree

    n = lo.shape[0]
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    reach = 2 * float(half.max(initial=0.0))
    pairs = cKDTree(centre).query_pairs(reach * (1 + 1e-9) + 1e-12, p=np.inf, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    keep = np.all(lo[i] <= hi[j], axis=1) & np.all(lo[j] <= hi[i], axis=1)
    i, j = np.r_[i[keep], j[keep], np.arange(n)], np.r_[j[keep], i[keep], np.arange(n)]
    return sparse.csr_matrix((np.ones(i.shape[0], dtype=bool), (i, j)), shape=(n, n))


def touching_groups(prims: PrimitiveSet, rows: np.ndarray, gap: float) -> np.ndarray:
    """(len(rows),) group label of each of `rows`: connected groups of primitives whose boxes come
    within `gap` metres of each other (the parts of one object). `rows` must not be empty."""
    lo, hi = prims.mins[rows] - gap / 2, prims.maxs[rows] + gap / 2
    _, component = connected_components(touching_pairs(lo, hi), directed=False)
    return np.asarray(component, dtype=np.int64)


def instances(
    rows: np.ndarray,
    prims: PrimitiveSet,
    sims: np.ndarray,
    config: ContextConfig,
    parts: PartKinds | None = None,
    name: str = "",
) -> list[Instance]:
    """Connected groups of touching primitive boxes among `rows` (parts of one object).

    sims: (N,) similarity of every scene primitive to the item's name. `parts` (with the item's
    `name`): drop from each group the members of another kind (`PartKinds.keep`).
    """
    if rows.size == 0:
        return []
    best = sims[rows].max()
    if best > 0:
        rows = rows[sims[rows] >= config.similarity_floor * best]
    component = touching_groups(prims, rows, config.touch)
    out = []
    for comp in range(component.max() + 1):
        members = rows[component == comp]
        if parts is not None and members.size > 1:
            members = parts.keep(members, int(members[np.argmax(sims[members])]), name)
        out.append(
            Instance(
                rows=tuple(int(r) for r in members),
                position=prims.centers[members].mean(axis=0),
                similarity=float(sims[members].max()),
            )
        )
    return out


class PartKinds:
    """Which touching candidates are parts of an instance (`ContextConfig.part_kinds`): each
    primitive's nearest word-bank name (computed once per primitive asked about), and whether two
    names are of one kind (`absence.same_kind`, memoised)."""

    def __init__(self, prims: PrimitiveSet, bank):
        self.prims, self.bank = prims, bank
        self.labels: dict[int, str] = {}
        self.kinds: dict[tuple[str, str], bool] = {}

    def _label(self, rows: np.ndarray) -> list[str]:
        new = [int(r) for r in rows if int(r) not in self.labels]
        if new:
            found = self.bank.nearest_labels(self.prims.features[np.asarray(new)])
            self.labels.update(zip(new, found, strict=True))
        return [self.labels[int(r)] for r in rows]

    def _same(self, a: str, b: str) -> bool:
        from ashita.hierarchy.absence import same_kind

        if a == b:
            return True
        key = (a, b) if a < b else (b, a)
        if key not in self.kinds:
            self.kinds[key] = same_kind(a, b)
        return self.kinds[key]

    def keep(self, members: np.ndarray, lead: int, name: str) -> np.ndarray:
        """`members` without those of another kind than the item's `name`, when the `lead`
        primitive (the group's most similar) is of the item's kind; all of them otherwise (the
        group's names say nothing clear). The lead always stays."""
        labels = self._label(members)
        if not name or not self._same(labels[int(np.flatnonzero(members == lead)[0])], name):
            return members
        ok = [r == lead or self._same(lab, name) for r, lab in zip(members, labels, strict=True)]
        return members[np.asarray(ok, dtype=bool)]


def choose_instances(
    unary: list[np.ndarray],
    positions: list[np.ndarray],
    config: ContextConfig,
    groups: list[int] | None = None,
    rooms: list[np.ndarray] | None = None,
) -> tuple[list[int], float]:
    """Per item the chosen instance index maximising unary - rho(distance to a shared centre).

    unary[i]: (K_i,) log-probabilities of item i's instances; positions[i]: (K_i, 3).
    groups[i]: items with equal group share candidates; with `distinct_twins` they take different
    instances (best-scoring item first) while instances remain. rooms[i]: (K_i,) room of each
    instance (`instance_rooms`, -1 none): with `room_coherence`, an instance outside the room of
    the centre (that of the candidate at it) pays that many nats.
    """
    scale = 2 * config.sigma**2
    groups = list(range(len(unary))) if groups is None else groups
    if config.room_coherence <= 0:
        rooms = None

    def best_given(centre: np.ndarray, room: int) -> tuple[list[int], float]:
        scores = [
            u - np.minimum(np.sum((pos - centre) ** 2, axis=1) / scale, config.cap)
            for u, pos in zip(unary, positions, strict=True)
        ]
        if rooms is not None:
            scores = [
                score - room_penalty(r, room, config.room_coherence)
                for score, r in zip(scores, rooms, strict=True)
            ]
        picks = [int(np.argmax(score)) for score in scores]
        if config.distinct_twins:
            taken: dict[int, set[int]] = {}
            order = sorted(range(len(scores)), key=lambda i: (-float(scores[i].max()), i))
            for i in order:
                used = taken.setdefault(groups[i], set())
                free = [k for k in np.argsort(-scores[i], kind="stable").tolist() if k not in used]
                picks[i] = free[0] if free else picks[i]
                used.add(picks[i])
        return picks, float(sum(score[k] for score, k in zip(scores, picks, strict=True)))

    centres = np.concatenate(positions, axis=0)
    centre_rooms = None if rooms is None else np.concatenate(rooms)
    best_picks: list[int] | None = None
    best_total = -np.inf
    best_room = -1
    start = 0
    for block_picks, totals in _scan_centres(
        unary, positions, config, groups, centres, rooms, centre_rooms
    ):
        for c, total in enumerate(totals.tolist()):
            if best_picks is None or total > best_total + 1e-12:
                best_picks, best_total = block_picks[:, c].tolist(), total
                best_room = -1 if centre_rooms is None else int(centre_rooms[start + c])
        start += totals.shape[0]
    assert best_picks is not None  # every item has at least one instance, so one centre
    for _ in range(config.refine_steps):
        centre = np.mean([positions[i][k] for i, k in enumerate(best_picks)], axis=0)
        picks, total = best_given(centre, best_room)
        if total <= best_total + 1e-12:
            break
        best_picks, best_total = picks, total
    return best_picks, best_total


#: Candidate centres scored together by `_scan_centres` (bounds its (centres, instances) blocks).
_CENTRE_BLOCK = 256


def _scan_centres(
    unary: list[np.ndarray],
    positions: list[np.ndarray],
    config: ContextConfig,
    groups: list[int],
    centres: np.ndarray,
    rooms: list[np.ndarray] | None = None,
    centre_rooms: np.ndarray | None = None,
):
    """`choose_instances`'s best_given for every centre, vectorised over blocks of centres
    (`rooms`, `centre_rooms`: the instances' and the centres' rooms, for `room_coherence`).

    Yields per block of centres (picks (items, centres), totals (centres,)), each centre's equal
    to best_given's (the same floating-point operations in the same order): with
    `distinct_twins`, the items of a group take their best instance not yet taken, in order of
    their best score (ties: lower index), as in best_given; total is the sum of the picked scores
    in item order.
    """
    scale = 2 * config.sigma**2
    members: dict[int, list[int]] = {}
    for i, g in enumerate(groups):
        members.setdefault(g, []).append(i)
    twins = [m for m in members.values() if len(m) > 1] if config.distinct_twins else []
    for start in range(0, centres.shape[0], _CENTRE_BLOCK):
        block = centres[start : start + _CENTRE_BLOCK]
        n_block = block.shape[0]
        everyone = np.arange(n_block)
        scores, picks = [], np.empty((len(unary), n_block), dtype=np.int64)
        for i, (u, pos) in enumerate(zip(unary, positions, strict=True)):
            squared = np.sum((pos[None, :, :] - block[:, None, :]) ** 2, axis=2)
            score = u[None, :] - np.minimum(squared / scale, config.cap)
            if rooms is not None and centre_rooms is not None:
                here = centre_rooms[start : start + _CENTRE_BLOCK][:, None]
                score = score - room_penalty(rooms[i][None, :], here, config.room_coherence)
            scores.append(score)
            picks[i] = np.argmax(scores[i], axis=1)
        for group in twins:
            # Rank of the group's items per centre: by best score, descending, lower index first.
            best = np.stack([scores[i].max(axis=1) for i in group])
            order = np.argsort(-best, axis=0, kind="stable")
            taken = np.zeros((n_block, scores[group[0]].shape[1]), dtype=bool)
            for rank in range(len(group)):
                item = np.asarray(group)[order[rank]]  # (n_block,) item of this rank per centre
                for i in group:
                    here = item == i
                    if not here.any():
                        continue
                    free = np.where(taken[here], -np.inf, scores[i][here])
                    choice = np.argmax(free, axis=1)
                    full = ~np.isfinite(free[np.arange(choice.shape[0]), choice])
                    picks[i, here] = np.where(full, picks[i, here], choice)
                    taken[np.flatnonzero(here), picks[i, here]] = True
        total = np.zeros(n_block)
        for i, score in enumerate(scores):
            total = total + score[everyone, picks[i]]
        yield picks, total


def choice_posteriors(
    unary: list[np.ndarray],
    positions: list[np.ndarray],
    picks: list[int],
    config: ContextConfig,
    rooms: list[np.ndarray] | None = None,
) -> list[float]:
    """Per item, the probability of its pick among its instances given the task centre of the
    picks (and, with `rooms` and `room_coherence`, the room most of the picks lie in)."""
    centre = np.mean([positions[i][k] for i, k in enumerate(picks)], axis=0)
    scale = 2 * config.sigma**2
    room = -1
    if rooms is not None and config.room_coherence > 0:
        picked = np.asarray([r[k] for r, k in zip(rooms, picks, strict=True)])
        picked = picked[picked >= 0]
        room = int(np.argmax(np.bincount(picked))) if picked.size else -1
    out = []
    for i, (u, pos, k) in enumerate(zip(unary, positions, picks, strict=True)):
        score = u - np.minimum(np.sum((pos - centre) ** 2, axis=1) / scale, config.cap)
        if rooms is not None:
            score = score - room_penalty(rooms[i], room, config.room_coherence)
        score = np.exp(score - score.max())
        out.append(float(score[k] / score.sum()))
    return out


@dataclass(frozen=True)
class ContextChoice:
    """The chosen instance per item id, with its confidence."""

    rows: dict[str, tuple[int, ...]]
    confidence: dict[str, float]


def item_rooms(
    index: EntityIndex, rooms: tuple[RoomKind, ...], step_weight: float
) -> dict[int, tuple[RoomMention, float]]:
    """Item position -> (room its step, else its task, names; weight of that evidence)."""
    step_room: dict[str, RoomMention | None] = {}
    task_room: dict[str, RoomMention | None] = {}
    for task in index.hierarchy.tasks:
        task_room[task.id] = room_mention(task.description, rooms)
        for sub in task.subtasks:
            step_room[sub.id] = step_mention(sub.description, task_room[task.id], rooms)
    out: dict[int, tuple[RoomMention, float]] = {}
    for j in range(len(index.item_ids)):
        sub_id = index.subtask_ids[index.item_subtask[j]]
        task_id = index.task_ids[index.item_task[j]]
        room_of_step, room_of_task = step_room.get(sub_id), task_room.get(task_id)
        if room_of_step is not None:
            out[j] = (room_of_step, step_weight)
        elif room_of_task is not None:
            out[j] = (room_of_task, 1.0)
    return out


def ground_in_context(
    index: EntityIndex,
    bu: BottomUp,
    prims: PrimitiveSet,
    similarities: np.ndarray,
    relevance: np.ndarray,
    config: ContextConfig,
    encoder=None,
    wordbank=None,
) -> ContextChoice:
    """Choose, per task, one instance for each of its items (null task excluded).

    similarities: (N, T_1) cosine similarities of primitives and items; relevance: p(item | primitive).
    An item's confidence is p(its instance | task context) times max p(item | primitive) over the
    instance: how sure the choice among instances is, and how much the primitive is that item.

    `encoder` (the scene's text encoder) labels primitives with the word bank to find the rooms
    that task and step texts name; without it rooms are ignored.
    """
    candidates = candidate_rows(index, bu, similarities, config.global_candidates)
    banks: list = [wordbank] if wordbank is not None else []

    def the_bank():  # the word bank, built at most once, and only when a rule needs it
        if not banks:
            from ashita.hierarchy.wordbank import WordBank

            banks.append(WordBank.build(encoder))
        return banks[0]

    anchors: dict[RoomMention, np.ndarray] = {}
    trees: dict = {}  # room -> k-d tree of its anchors, built on first use
    rooms_of_items: dict[int, tuple[RoomMention, float]] = {}
    found_labels: list[list[str]] = []
    found_cells: list[list[RoomCell]] = []

    def the_labels() -> list[str]:  # word-bank name of every primitive, made at most once
        if not found_labels:
            found_labels.append(list(the_bank().nearest_labels(prims.features)))
        return found_labels[0]

    def the_cells() -> list[RoomCell]:
        if not found_cells:
            found_cells.append(room_cells(prims, the_labels(), load_rooms()))
        return found_cells[0]

    cell_of_row: np.ndarray | None = None
    if config.room_coherence > 0 and encoder is not None:
        cell_of_row = np.full(len(prims), -1, dtype=np.int64)
        for c, cell in enumerate(the_cells()):
            cell_of_row[cell.rows] = c
    if config.room_anchors and encoder is not None:
        rooms = load_rooms()
        rooms_of_items = item_rooms(index, rooms, config.step_room_weight)
        if not config.room_ranks:
            rooms_of_items = {j: (RoomMention(m.kind), w) for j, (m, w) in rooms_of_items.items()}
        if rooms_of_items:
            labels = the_labels()
            mentions = {room for room, _ in rooms_of_items.values()}
            cells = the_cells() if any(m.rank is not None for m in mentions) else []
            for mention in sorted(
                mentions, key=lambda m: (m.kind, -2 if m.rank is None else m.rank)
            ):
                anchors[mention] = prims.centers[
                    room_anchor_rows(prims, labels, rooms, mention, cells)
                ]
    parts = PartKinds(prims, the_bank()) if config.part_kinds and encoder is not None else None
    scale = 2 * config.sigma**2
    names = [name_key(n) for n in index.item_names]
    null = index.is_null_item()
    references = step_references(index) if (config.coreference or config.relations) else {}
    landmarks = (
        LandmarkFinder(prims, encoder, config) if config.relations and encoder is not None else None
    )
    rows: dict[str, tuple[int, ...]] = {}
    confidence: dict[str, float] = {}
    for task in range(len(index.task_ids)):
        if task == index.null_task:
            continue
        items = [j for j in np.flatnonzero(index.item_task == task) if not null[j]]
        options, unary, positions, groups = [], [], [], []
        for j in items:
            found = instances(
                candidates[names[j]], prims, similarities[:, j], config, parts, names[j]
            )
            if not found:
                continue
            sims = np.asarray([inst.similarity for inst in found])
            logits = sims / config.temperature
            log_p = logits - logits.max() - np.log(np.sum(np.exp(logits - logits.max())))
            pos = np.stack([inst.position for inst in found])
            anchor_penalty = np.zeros(len(found))
            room, weight = rooms_of_items.get(int(j), (None, 0.0))
            marks = anchors.get(room) if room is not None else None
            if marks is not None and marks.shape[0]:
                if room not in trees:
                    trees[room] = _anchor_tree(marks)
                nearest = trees[room].query(pos)[0]
                anchor_penalty = weight * np.minimum(nearest**2 / scale, config.cap)
            options.append((j, found, log_p))
            unary.append(log_p - anchor_penalty)
            positions.append(pos)
            groups.append(sorted(set(names)).index(names[j]))
        if not options:
            continue
        in_rooms = (
            None
            if cell_of_row is None
            else [instance_rooms(found, cell_of_row) for _, found, _ in options]
        )
        if config.coreference or config.relations:
            picks, posteriors = relational_choice(
                options, unary, positions, prims, index, references, landmarks, config, in_rooms
            )
        else:
            picks, _ = choose_instances(unary, positions, config, groups, in_rooms)
            posteriors = choice_posteriors(unary, positions, picks, config, in_rooms)
        for (j, found, _), k, posterior in zip(options, picks, posteriors, strict=True):
            rows[index.item_ids[j]] = found[k].rows
            belief = float(relevance[list(found[k].rows), j].max())
            confidence[index.item_ids[j]] = posterior * belief
    if config.relations and references:
        prefer_heads(index, references, confidence)
    return ContextChoice(rows=rows, confidence=confidence)


def prefer_heads(
    index: EntityIndex, references: dict[str, Reference], confidence: dict[str, float]
) -> None:
    """Make the item a step's text names as its head the step's most confident item.

    A subtask's target is its most confident grounded item; an item that refinement added ("glass"
    for "leave it on the dining table") or a landmark must not outrank the head. Other items keep
    their confidence but are capped just below the head's.
    """
    from ashita.hierarchy.relational import head_noun

    by_subtask: dict[int, list[int]] = {}
    for j, item_id in enumerate(index.item_ids):
        if item_id in confidence:
            by_subtask.setdefault(int(index.item_subtask[j]), []).append(j)
    for sub, members in by_subtask.items():
        ref = references.get(index.subtask_ids[sub])
        noun = head_noun(ref)
        if noun is None or len(members) < 2:
            continue
        heads = [j for j in members if name_key(index.item_names[j]).split()[-1] == noun]
        if not heads or len(heads) == len(members):
            continue
        top = max(confidence[index.item_ids[j]] for j in heads)
        for j in members:
            if j not in heads:
                item_id = index.item_ids[j]
                confidence[item_id] = min(confidence[item_id], 0.999 * top)


def step_references(index: EntityIndex) -> dict[str, Reference]:
    """Subtask id -> the parsed reference of its description (vocabulary: word bank + item names)."""
    from ashita.hierarchy.references import default_vocabulary, step_parse

    vocab = default_vocabulary().add(n for n in index.item_names)
    return {
        sub.id: step_parse(sub.description, vocab)
        for task in index.hierarchy.tasks
        for sub in task.subtasks
    }


class LandmarkFinder:
    """Landmark instances by name: primitives similar to the name, grouped like items' instances."""

    def __init__(self, prims: PrimitiveSet, encoder, config: ContextConfig):
        self.prims, self.encoder, self.config = prims, encoder, config
        self.unit = prims.unit_features()
        self.cache: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}

    def __call__(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if name not in self.cache:
            self.cache[name] = self._find(name)
        return self.cache[name]

    def _find(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if not name:
            return None
        emb = np.asarray(self.encoder.encode([name]), dtype=np.float64)[0]
        emb = emb / max(float(np.linalg.norm(emb)), 1e-12)
        sims = self.unit @ emb
        best = float(sims.max())
        if best <= 0:
            return None
        rows = np.flatnonzero(sims >= self.config.landmark_floor * best)
        found = instances(rows, self.prims, sims, self.config)
        mins = np.stack([self.prims.mins[list(f.rows)].min(axis=0) for f in found])
        maxs = np.stack([self.prims.maxs[list(f.rows)].max(axis=0) for f in found])
        logits = np.asarray([f.similarity for f in found]) / self.config.temperature
        log_p = logits - logits.max() - np.log(np.sum(np.exp(logits - logits.max())))
        return mins, maxs, log_p


def instance_rooms(found: list[Instance], cell_of_row: np.ndarray) -> np.ndarray:
    """(K,) the room cell most of each instance's primitives lie in (lowest index on a tie), -1
    when none lies in one."""
    out = np.full(len(found), -1, dtype=np.int64)
    for k, inst in enumerate(found):
        cells = cell_of_row[list(inst.rows)]
        cells = cells[cells >= 0]
        if cells.size:
            out[k] = int(np.argmax(np.bincount(cells)))
    return out


def relational_choice(
    options, unary, positions, prims, index, references, landmarks, config, in_rooms=None
):
    """Picks and posteriors of one task's items with coreference and relations (`relational`);
    `in_rooms`: per option its instances' rooms (`instance_rooms`), or None."""
    from ashita.hierarchy.relational import (
        ItemSlot,
        choose_with_relations,
        is_head_item,
        relation_terms,
    )

    task_subtasks: list[str] = []
    slots = []
    for (j, found, _), u, pos in zip(options, unary, positions, strict=True):
        sub_id = index.subtask_ids[index.item_subtask[j]]
        if sub_id not in task_subtasks:
            task_subtasks.append(sub_id)
        ref = references.get(sub_id)
        mins = np.stack([prims.mins[list(f.rows)].min(axis=0) for f in found])
        maxs = np.stack([prims.maxs[list(f.rows)].max(axis=0) for f in found])
        slot = ItemSlot(
            step=int(index.item_subtask[j]),
            name=index.item_names[j],
            unary=u,
            positions=pos,
            mins=mins,
            maxs=maxs,
            reference=ref,
            is_head=is_head_item(index.item_names[j], ref),
            rooms=None if in_rooms is None else in_rooms[len(slots)],
        )
        if not config.coreference:
            slot.reference = None if ref is None else replace(ref, other=False)
        if config.relations and landmarks is not None:
            slot.relation_term, slot.viewed = relation_terms(slot, landmarks)
        elif not config.relations and slot.reference is not None:
            slot.reference = replace(slot.reference, superlative=None, relations=())
        slots.append(slot)
    return choose_with_relations(
        slots,
        config.sigma,
        config.cap,
        config.refine_steps,
        coreference=config.coreference,
        distinct_twins=config.distinct_twins,
        weight=config.relation_weight,
        room_coherence=config.room_coherence,
    )


def context_nodes(index: EntityIndex, bu: BottomUp, choice: ContextChoice) -> NodeTable:
    """Scene-graph nodes of the context choice: item -> own subtask -> own task, consistent labels."""
    position_of = {int(r): k for k, r in enumerate(bu.kept_rows.tolist())}
    nodes: list[Node] = []
    subtask_children: dict[int, list[int]] = {}
    for j, item_id in enumerate(index.item_ids):
        if item_id not in choice.rows:
            continue
        rows = choice.rows[item_id]
        nodes.append(
            Node(
                level=1,
                label=j,
                mass=0.0,
                p_t=np.zeros(len(index.item_ids)),
                children=tuple(position_of[r] for r in rows),
                primitives=tuple(sorted(rows)),
                fixed_confidence=choice.confidence[item_id],
            )
        )
        subtask_children.setdefault(int(index.item_subtask[j]), []).append(len(nodes) - 1)
    # Subtask nodes over their items, then task nodes over their subtasks.
    children_of = subtask_children
    for level, owner, n_labels in (
        (2, index.subtask_task, len(index.subtask_ids)),
        (3, None, len(index.task_ids)),
    ):
        above: dict[int, list[int]] = {}
        for label, children in sorted(children_of.items()):
            key = len(nodes)
            nodes.append(
                Node(
                    level=level,
                    label=label,
                    mass=0.0,
                    p_t=np.zeros(n_labels),
                    children=tuple(children),
                    primitives=tuple(sorted(p for c in children for p in nodes[c].primitives)),
                    fixed_confidence=float(
                        np.mean(
                            np.array([nodes[c].fixed_confidence for c in children], dtype=float)
                        )
                    ),
                )
            )
            for c in children:
                nodes[c] = replace(nodes[c], parent=key)
            if owner is not None:
                above.setdefault(int(owner[label]), []).append(key)
        children_of = above
    return NodeTable(enumerate(nodes))
