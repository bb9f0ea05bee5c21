"""Relational context grounding: landmarks, coreference and superlatives in a task's choice.

`ashita.hierarchy.context` chooses one instance per item of a task so that the task's items stay
together. This module adds what the step texts say (parsed by `ashita.hierarchy.references`):

  * relations to landmarks: an item that is the head of "the lamp on the nightstand next to the bed"
    scores each of its instances k by  max_l [log p(landmark = l) + w * rel(k, l)]  (the landmark is
    grounded jointly with the item; `ashita.hierarchy.predicates` gives rel); landmarks are found among
    all primitives by their similarity to the landmark's name;
  * coreference: within a task, items with the same name whose steps name them with the same head noun
    (or refer back with "it", "there", ...) form one chain and take ONE instance ("go back to the
    desk"); "the other / another / a second X" starts a new chain that must take another instance
    than the chains of X before it; other same-named items (different words, one LLM name) keep the
    older rule of distinct instances when `distinct_twins` is set;
  * superlatives: "the nearest / closest / farthest X" ranks X's instances by their distance to the
    previous step's object (else the task centre).

The choice is made per task centre as in `context.choose_instances` (exhaustive centre search over
candidate positions, then alternating refinement), with chains chosen in step order so that the
previous step's pick is known when a superlative or a left/right frame needs it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ashita.hierarchy import predicates
from ashita.hierarchy.references import Reference
from ashita.hierarchy.wordbank import match_key


def room_penalty(rooms: np.ndarray, room: int | np.ndarray, weight: float) -> np.ndarray:
    """`weight` nats for each instance in a known room other than the centre's `room` (an instance
    in no known room, -1, pays nothing; nor does any when `room` is -1). `room` may be an array of
    centres' rooms that broadcasts against `rooms`."""
    return weight * ((rooms >= 0) & (rooms != room) & (np.asarray(room) >= 0))


@dataclass
class ItemSlot:
    """One item of a task in the joint choice."""

    step: int
    """Position of its subtask in the task."""
    name: str
    unary: np.ndarray
    """(K,) log-probabilities of its instances (room evidence included)."""
    positions: np.ndarray
    """(K, 3) instance centres."""
    mins: np.ndarray
    maxs: np.ndarray
    reference: Reference | None = None
    is_head: bool = True
    """The item is its step's head object (not a landmark or a carried thing)."""
    relation_term: np.ndarray | None = None
    """(K,) log-degree of the step's relations to landmarks that need no viewer."""
    viewed: list = field(default_factory=list)
    """(kind, landmark boxes and log-probabilities) of relations that need a viewer."""
    rooms: np.ndarray | None = None
    """(K,) index of the room (`context.room_cells`) each instance lies in, -1 for none; None:
    rooms unknown (no room-coherence term)."""


@dataclass(frozen=True)
class Landmarks:
    """Landmark candidates by name: instances' boxes and log-probabilities."""

    boxes: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None]


def head_noun(ref: Reference | None) -> str | None:
    if ref is None or ref.head is None:
        return None
    return ref.head.split()[-1]


def is_head_item(name: str, ref: Reference | None) -> bool:
    """Whether an item named `name` is its step's head (not one of the step's landmarks)."""
    if ref is None:
        return True
    key = match_key(name)
    marks = {m for rel in ref.relations for m in rel.landmarks}
    if ref.carried:
        marks.add(ref.carried)
    if key in marks and key != ref.head:
        return False
    return True


def build_chains(
    slots: Sequence[ItemSlot], coreference: bool, distinct_twins: bool
) -> tuple[list[list[int]], list[set[int]], list[set[int]]]:
    """Chains of coreferent slots, the chains each must differ from (hard: "the other X"), and the
    chains each should differ from while instances remain (`distinct_twins`)."""
    chains: list[list[int]] = []
    must: list[set[int]] = []
    should: list[set[int]] = []
    by_name: dict[str, list[int]] = {}
    for i, slot in enumerate(slots):
        key = match_key(slot.name)
        earlier = by_name.get(key, [])
        ref = slot.reference
        join = None
        if coreference and earlier and slot.is_head and ref is not None and not ref.other:
            latest = earlier[-1]
            first = slots[chains[latest][0]]
            same_words = ref.bare_back_reference or head_noun(ref) == head_noun(first.reference)
            if same_words or ref.revisit:
                join = latest
        if join is not None:
            chains[join].append(i)
            continue
        chains.append([i])
        c = len(chains) - 1
        if coreference and ref is not None and ref.other and slot.is_head:
            must.append(set(earlier))
            should.append(set())
        else:
            must.append(set())
            should.append(set(earlier) if distinct_twins else set())
        by_name.setdefault(key, []).append(c)
    return chains, must, should


def choose_with_relations(
    slots: Sequence[ItemSlot],
    sigma: float,
    cap: float,
    refine_steps: int,
    coreference: bool = True,
    distinct_twins: bool = True,
    weight: float = 1.0,
    room_coherence: float = 0.0,
) -> tuple[list[int], list[float]]:
    """Per slot the chosen instance and its posterior among its chain's instances.

    `room_coherence` (nats): with the slots' `rooms` known, an instance in another room than the
    task centre's pays this (the centre's room: that of the candidate instance at the centre;
    an instance or centre in no known room pays nothing)."""
    scale = 2 * sigma**2
    chains, must, should = build_chains(slots, coreference, distinct_twins)
    order = sorted(range(len(chains)), key=lambda c: (slots[chains[c][0]].step, c))
    step_slot: dict[int, int] = {}
    for i, slot in enumerate(slots):
        if slot.is_head:
            step_slot.setdefault(slot.step, i)
    chain_of = {i: c for c, members in enumerate(chains) for i in members}

    def chain_scores(c: int, centre: np.ndarray, picks: dict[int, int], room: int) -> np.ndarray:
        total = 0.0
        for i in chains[c]:
            s = slots[i]
            d2 = np.sum((s.positions - centre) ** 2, axis=1)
            score = s.unary - np.minimum(d2 / scale, cap)
            if room_coherence > 0 and s.rooms is not None:
                score = score - room_penalty(s.rooms, room, room_coherence)
            if s.relation_term is not None:
                score = score + weight * s.relation_term
            ref = s.reference
            if s.is_head and ref is not None and (ref.superlative or s.viewed):
                prev = step_slot.get(s.step - 1)
                point = centre
                if prev is not None and chain_of[prev] in picks:
                    point = slots[prev].positions[picks[chain_of[prev]]]
                if ref.superlative:
                    dist = np.linalg.norm(s.positions[:, :2] - point[:2], axis=1)
                    gap = dist - dist.min() if ref.superlative == "nearest" else dist.max() - dist
                    tol = 0.1 + 0.1 * float(np.median(dist))
                    score = score - weight * np.minimum(gap / tol, predicates.CAP)
                for kind, boxes in s.viewed:
                    score = score + weight * _viewed_term(kind, s, boxes, point)
            total = total + score
        return np.asarray(total, dtype=np.float64)

    def best_given(
        centre: np.ndarray, room: int = -1
    ) -> tuple[dict[int, int], float, dict[int, np.ndarray]]:
        picks: dict[int, int] = {}
        scores: dict[int, np.ndarray] = {}
        total = 0.0
        for c in order:
            score = chain_scores(c, centre, picks, room)
            masked = score.copy()
            banned = {picks[o] for o in must[c] if o in picks}
            if banned and len(banned) < len(score):
                masked[list(banned)] = -np.inf
            avoid = {picks[o] for o in should[c] if o in picks} - banned
            if avoid and len(avoid | banned) < len(score):
                masked[list(avoid)] = -np.inf
            k = int(np.argmax(masked))
            picks[c] = k
            scores[c] = masked
            total += float(score[k])
        return picks, total, scores

    centres = np.concatenate([s.positions for s in slots], axis=0)
    centre_rooms = np.concatenate(
        [np.full(len(s.positions), -1) if s.rooms is None else s.rooms for s in slots]
    )
    best = best_given(centres[0], int(centre_rooms[0]))
    best_room = int(centre_rooms[0])
    for centre, room in zip(centres[1:], centre_rooms[1:].tolist(), strict=True):
        cand = best_given(centre, room)
        if cand[1] > best[1] + 1e-12:
            best, best_room = cand, room
    for _ in range(refine_steps):
        centre = np.mean(
            [slots[i].positions[best[0][chain_of[i]]] for i in range(len(slots))], axis=0
        )
        cand = best_given(centre, best_room)
        if cand[1] <= best[1] + 1e-12:
            break
        best = cand
    picks, _, scores = best
    out_picks, posteriors = [], []
    for i in range(len(slots)):
        c = chain_of[i]
        score = scores[c]
        finite = np.isfinite(score)
        p = np.exp(score[finite] - score[finite].max())
        out_picks.append(picks[c])
        posteriors.append(float(np.exp(score[picks[c]] - score[finite].max()) / p.sum()))
    return out_picks, posteriors


def _viewed_term(kind: str, slot: ItemSlot, boxes, viewer: np.ndarray) -> np.ndarray:
    lmin, lmax, logp = boxes
    rel = predicates.relation_scores(kind, (slot.mins, slot.maxs), [(lmin, lmax)], viewer=viewer)
    return np.max(rel + logp[None, :], axis=1)


def relation_terms(slot: ItemSlot, landmark_boxes) -> tuple[np.ndarray | None, list]:
    """The slot's viewer-free relation term (K,) and its viewer-dependent relations.

    landmark_boxes(name) -> (mins (L, 3), maxs (L, 3), log p (L,)) or None when the landmark is not
    found in the scene (the relation is then ignored).
    """
    ref = slot.reference
    if ref is None or not slot.is_head or not ref.relations:
        return None, []
    term = np.zeros(len(slot.unary))
    used = False
    viewed = []
    for rel in ref.relations:
        found = [landmark_boxes(name) for name in rel.landmarks]
        if any(f is None for f in found) or not found:
            continue
        if rel.kind in predicates.VIEWED:
            viewed.append((rel.kind, found[0]))
            continue
        pairs = [(f[0], f[1]) for f in found]
        if rel.kind == "between":
            if len(found) < 2:
                continue
            scores = predicates.relation_scores("between", (slot.mins, slot.maxs), pairs)
            scores = scores + found[0][2][None, :, None] + found[1][2][None, None, :]
            term = term + scores.reshape(len(slot.unary), -1).max(axis=1)
        else:
            scores = predicates.relation_scores(rel.kind, (slot.mins, slot.maxs), pairs[:1])
            term = term + np.max(scores + found[0][2][None, :], axis=1)
        used = True
    return (term if used else None), viewed
