"""Honest absence and calibrated confidence: a step applied after grounding, in every grounding mode.

Grounding picks, for every item, the scene primitive that matches its name best, even when the scene
holds nothing of the item's kind (a "pot" lands on a plant). This step looks at what the chosen
primitive *is*, by the only evidence a real scene offers, its feature, and decides whether the item's
kind is there:

- the primitive's nearest word-bank names (the open vocabulary of ~900 household names): when one of
  them is of the item's kind (`same_kind`, through `ashita.text.kinds` when installed, else the word
  bank's synonym map), the item is present;
- the *margin* between the item's similarity to the primitive and the best word-bank name's: a
  primitive that some other household name explains much better than the item's own name is that
  other thing. Comparing against the bank, not against a fixed similarity, makes the test relative
  to the encoder and to the scene's features (a CLIP map and a text-embedding stand-in have very
  different similarity scales). Optionally (`kinds_decide`, off by default), when the item's kind
  and those of all the nearest names are known and unrelated, a tighter margin
  (`name_tolerance`); measured, it drops present items whose features mix in a confusable
  label as often as it catches absent ones;
- the calibrated probability that the grounding is right (`ashita.hierarchy.calibration`).

An item judged absent keeps `grounding: null` and an `absent` record (`Absence`: nearest name and
similarity); refinement may later name an in-scene substitute. Every kept item grounding gets the
calibrated confidence (P(right object)) and, where the calibration has a kind model, its
`kind_confidence` (P(an object of the item's kind)); subtasks the confidence of their target, tasks
the calibrated probability that all their steps are right. See docs/absence-and-confidence.md.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np

from ashita import checks
from ashita.backends.embedding import TextEncoder
from ashita.data import Absence, Grounding, PrimitiveSet, SceneGraph, TaskHierarchy
from ashita.data.scene_graph import Layer, SceneNode
from ashita.hierarchy.bottom_up import cosine_similarities
from ashita.hierarchy.calibration import Calibration, load_calibration
from ashita.hierarchy.top_down import SceneHierarchy
from ashita.hierarchy.wordbank import WordBank
from ashita.text.vocab import STRUCTURE_WORDS, match_key


@dataclass(frozen=True)
class AbsenceConfig:
    """Settings of the absence decision and of confidence calibration."""

    enabled: bool = True
    """Decide absence (False keeps every grounding the grounding step made)."""
    margin: float = 0.12
    """An item is absent when some word-bank name of another kind is more similar to its primitive
    than the item's own name by more than this (cosine), unless the calibrated probability says
    the grounding is likely right anyway (`keep_probability`)."""
    general_names_confirm: bool = True
    """A nearest name more general than the item's ("towel" for a "dish towel", "box" for a
    "tissue box": `broader`) confirms the item's kind. False: the `margin` rule decides instead
    (off by default: on the dev bench it dropped right groundings of the LLM's specific item names,
    "dish towel", "swivel chair", more than the absent ones it caught)."""
    kinds_decide: bool = False
    """Between known, unrelated kinds (the item's and those of all the primitive's nearest names)
    the item's own name must be within `name_tolerance` of the best name, not `margin`. Off by
    default: on realistic features (an object's feature mixes a confusable label) it dropped more
    present items than it caught absent ones on the dev scenes (docs/absence-and-confidence.md)."""
    keep_probability: float = 1.0
    """A grounding whose calibrated probability of being right is at least this is kept whatever the
    margin says (1.0, the default: the margin alone decides, as when the calibration was fitted)."""
    nearest_names: int = 3
    """Word-bank names of a primitive that count as what it is (the best and those close to it)."""
    name_tolerance: float = 0.05
    """A name counts among a primitive's nearest when within this cosine of its best name."""
    alternatives: int = 10
    """When the chosen primitive is of another kind, look at this many of the scene's primitives
    most similar to the name for one of the item's kind, and ground the item there instead."""
    calibrate: bool = True
    """Replace raw confidences by calibrated probabilities (the shipped `calibration.json`)."""

    def __post_init__(self) -> None:
        checks.finite("margin", self.margin, -2.0, 2.0)  # a difference of cosines
        checks.unit_interval("keep_probability", self.keep_probability)
        checks.integer("nearest_names", self.nearest_names, 1, 10_000)
        checks.finite("name_tolerance", self.name_tolerance, 0.0, 2.0)
        checks.integer("alternatives", self.alternatives, 0, 1_000_000)


@dataclass(frozen=True)
class Evidence:
    """What the decision and the calibration see of one item's grounding (or best candidate)."""

    item_id: str
    name: str
    grounded: bool
    """The grounding step grounded the item (else the evidence is about its best primitive)."""
    similarity: float
    """Cosine of the item's name and its (best) primitive's feature."""
    nearest: str
    """Best word-bank name of that primitive."""
    nearest_similarity: float
    kind_match: bool
    """One of the primitive's nearest word-bank names is of the item's kind."""
    standout: float
    """Best minus median similarity of the item's name over the scene's primitives."""
    twins: int
    """Scene primitives (other than the chosen) within 0.02 cosine of the best similarity."""
    raw_confidence: float
    row: int = -1
    """Scene row of the primitive this evidence is about."""
    clarity: float = 0.0
    """Median over the scene's primitives of their best word-bank cosine: how cleanly the map's
    features name household objects (a clean map's near 1, a noisy one's lower)."""
    kind_conflict: bool = False
    """The item's kind and the kinds of all the primitive's nearest names are known and unrelated
    (`kinds_unrelated`): the primitive reads as another kind of thing."""
    alternative: Evidence | None = None
    """When the chosen primitive is of another kind: evidence about a primitive that is of the
    item's kind (the grounding moves there)."""
    instances: int = 0
    """Instances of the item's kind the map shows: connected groups of touching primitives whose
    nearest word-bank names are of that kind (`kind_instances`)."""
    instance_posterior: float = 1.0
    """Probability of this primitive's instance among those instances, given where the task's
    other steps are and the room its step (else its task) names (`instance_posterior`); 1.0 when
    the primitive is not of the item's kind or is its only instance."""

    @property
    def margin(self) -> float:
        return self.similarity - self.nearest_similarity

    def features(self) -> np.ndarray:
        """The calibration's inputs (see `ashita.hierarchy.calibration.FEATURES`)."""
        raw = min(max(self.raw_confidence, 1e-4), 1 - 1e-4)
        log_instances = float(np.log(max(self.instances, 1)))
        log_posterior = float(np.log(self.instance_posterior + 1e-3))
        return np.array(
            [
                np.log(raw / (1 - raw)),
                self.similarity,
                self.margin,
                float(self.kind_match),
                self.standout,
                np.log1p(self.twins),
                self.clarity,
                log_instances,
                log_posterior,
                log_instances * self.clarity,
                log_posterior * self.clarity,
            ]
        )


@dataclass(frozen=True)
class Assessment:
    """The scene hierarchy after the absence decision and calibration, and what it saw."""

    scene: SceneHierarchy
    absent: dict[str, Absence]
    evidence: dict[str, Evidence] = field(default_factory=dict)
    probability: dict[str, float] = field(default_factory=dict)
    """Calibrated probability per grounded (before the decision) item id."""
    kind_probability: dict[str, float] = field(default_factory=dict)
    """P(on an object of the item's kind) per kept grounded item id (empty without a kind model)."""


def _canonical(name: str) -> str:
    # The HM3D label -> bank name synonym map, for names the kinds tables do not know.
    from ashita.eval.hm3d_vocab import HM3D_SYNONYMS

    key = match_key(name)
    return match_key(HM3D_SYNONYMS.get(key, key))


def same_kind(a: str, b: str) -> bool:
    """Whether two names denote the same kind of object: `ashita.text.kinds` (synsets), else the
    word bank's HM3D synonym map."""
    from ashita.text import kinds

    return kinds.same_kind(a, b) or _canonical(a) == _canonical(b)


def head_related(item: str, name: str) -> bool:
    """One name is the other with modifiers in front: a "dining table" is a table, a "floor lamp"
    request is met by what the map calls a lamp (English compounds name their kind last)."""
    a, b = _canonical(item), _canonical(name)
    return a != b and (a.endswith(" " + b) or b.endswith(" " + a))


def broader(name: str, item: str) -> bool:
    """`name` is more general than `item`: the item's name is `name` with modifiers in front
    ("box" / "tissue box", "lamp" / "floor lamp"), or `item`'s kind is a kind of `name`'s
    ("box" / "toolbox", "furniture" / "sofa"). A map that calls an object by the general name is
    consistent with the item but does not confirm it: a "box" may be anything in a box."""
    from ashita.text import kinds

    a, b = _canonical(name), _canonical(item)
    if a == b:
        return False
    if b.endswith(" " + a):
        return True
    ka, kb = kinds.kind_of(name), kinds.kind_of(item)
    return ka is not None and kb is not None and ka != kb and kinds.is_a(item, name)


def kinds_unrelated(item: str, name: str) -> bool:
    """Both names have kinds the tables know, and they are unrelated: not the same kind, neither a
    kind of the other at any depth (`is_a`), no compound relation (`head_related`). "kettle" and
    "coffee machine" are unrelated; "cup" and "mug", "table" and "coffee table", "furniture" and
    "sofa" are not; a name the tables do not know is never unrelated (nothing is known of it)."""
    from ashita.text import kinds

    if kinds.kind_of(item) is None or kinds.kind_of(name) is None:
        return False
    return not kinds_related(item, name)


def kinds_related(item: str, name: str) -> bool:
    """The same kind, a kind of one another at any depth (`is_a`, either way) or a compound
    relation (`head_related`): "cup" and "mug", "table" and "coffee table", "furniture" and
    "sofa"."""
    from ashita.text import kinds

    return (
        same_kind(item, name)
        or head_related(item, name)
        or kinds.is_a(item, name)
        or kinds.is_a(name, item)
    )


def collect_evidence(
    hierarchy: TaskHierarchy,
    groundings: dict[str, Grounding],
    prims: PrimitiveSet,
    encoder: TextEncoder,
    wordbank: WordBank,
    config: AbsenceConfig,
) -> dict[str, Evidence]:
    """Evidence per item of the hierarchy (null task excluded), in file order."""
    items = [(item.id, item.name) for _, _, item in hierarchy.without_null_task().items()]
    if not items:
        return {}
    names = sorted({name for _, name in items})
    sims = cosine_similarities(prims.unit_features(), encoder.encode(names))  # (N, names)
    column = {name: k for k, name in enumerate(names)}
    bank = wordbank.similarities(prims.features)  # (N, bank)
    clarity = float(np.median(bank.max(axis=1)))
    row_of = prims.index_of()
    nearest_cache: dict[int, list[tuple[str, float]]] = {}

    def nearest(row: int) -> list[tuple[str, float]]:
        if row not in nearest_cache:
            order = np.argsort(-bank[row], kind="stable")[: config.nearest_names]
            nearest_cache[row] = [(wordbank.names[j], float(bank[row, j])) for j in order]
        return nearest_cache[row]

    def evidence_at(item_id: str, name: str, row: int, grounding: Grounding | None) -> Evidence:
        s = sims[:, column[name]]
        best = nearest(row)
        top = best[0][1]
        # Same kind among the nearest names; a compound relation only with the best name (a plant's
        # third-nearest "flower pot" must not make a cooking pot present). Without
        # `general_names_confirm`, a name more general than the item's does not confirm its kind.
        close = [bank_name for bank_name, sim in best if sim >= top - config.name_tolerance]
        kind = any(
            _names_kind(name, n, k == 0, config.general_names_confirm) for k, n in enumerate(close)
        )
        conflict = not kind and all(kinds_unrelated(name, n) for n in close)
        others = np.delete(s, row)
        return Evidence(
            item_id=item_id,
            name=name,
            grounded=grounding is not None,
            similarity=float(s[row]),
            nearest=best[0][0],
            nearest_similarity=float(top),
            kind_match=bool(kind),
            standout=float(s[row] - np.median(s)),
            twins=int(np.sum(others >= s[row] - 0.02)),
            raw_confidence=float(grounding.confidence) if grounding is not None else 0.0,
            row=row,
            clarity=clarity,
            kind_conflict=conflict,
        )

    out: dict[str, Evidence] = {}
    for item_id, name in items:
        s = sims[:, column[name]]
        grounding = groundings.get(item_id)
        if grounding is not None and grounding.primitives:
            rows = np.asarray([row_of[p] for p in grounding.primitives], dtype=np.int64)
            row = int(rows[np.argmax(s[rows])])
        else:
            row = int(np.argmax(s))
        ev = evidence_at(item_id, name, row, grounding)
        if grounding is None and is_there(ev, config):
            ev = replace(ev, alternative=ev)  # ungrounded, yet its kind is there: ground it
        elif not is_there(ev, config) and config.alternatives > 0:
            # The chosen primitive is something else: is the kind elsewhere in the scene?
            for alt in np.argsort(-s, kind="stable")[: config.alternatives].tolist():
                if alt == row:
                    continue
                alt_ev = evidence_at(item_id, name, int(alt), grounding)
                if is_there(alt_ev, config):
                    ev = replace(ev, alternative=alt_ev)
                    break
        out[item_id] = ev
    return _with_instances(hierarchy, groundings, prims, bank, wordbank, config, out)


INSTANCE_TOUCH = 0.05
"""Primitives whose boxes are closer than this (metres) are parts of one instance (as the context
grounding's `ContextConfig.touch`)."""
INSTANCE_SIGMA = 1.0
"""Spatial scale (metres) of `instance_posterior` (as `ContextConfig.sigma`)."""
INSTANCE_CAP = 4.5
"""Largest penalty (nats) one term of `instance_posterior` gives an instance (`ContextConfig.cap`)."""


def kind_instances(kind_rows: np.ndarray, prims: PrimitiveSet) -> tuple[np.ndarray, np.ndarray]:
    """Instances among the primitives of a kind: (component of each row in `kind_rows`, (K, 3)
    instance centres, the mean of their primitives' centres)."""
    from ashita.hierarchy.context import touching_groups

    if kind_rows.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    component = touching_groups(prims, kind_rows, INSTANCE_TOUCH)
    centres = np.stack(
        [prims.centers[kind_rows[component == c]].mean(axis=0) for c in range(component.max() + 1)]
    )
    return component, centres


def instance_posterior(
    centres: np.ndarray, chosen: int, task_centre: np.ndarray | None, anchors: np.ndarray | None
) -> float:
    """P(instance `chosen` among `centres`): a softmax of minus the capped squared distances (in
    units of 2 sigma^2) to the task's centre (the median of its other steps' targets) and to the
    nearest anchor of the named room, the terms that are known."""
    scale = 2 * INSTANCE_SIGMA**2
    score = np.zeros(centres.shape[0])
    if task_centre is not None:
        score -= np.minimum(np.sum((centres - task_centre) ** 2, axis=1) / scale, INSTANCE_CAP)
    if anchors is not None and anchors.shape[0]:
        nearest = np.min(np.linalg.norm(centres[:, None, :] - anchors[None], axis=2), axis=1)
        score -= np.minimum(nearest**2 / scale, INSTANCE_CAP)
    weight = np.exp(score - score.max())
    return float(weight[chosen] / weight.sum())


@functools.lru_cache(maxsize=65536)
def _names_kind(item: str, bank_name: str, first: bool, general_names_confirm: bool) -> bool:
    """A primitive's nearest name `bank_name` makes it of the item's kind (`Evidence.kind_match`):
    the same kind, or the compound relation for its best name only (`first`), and not a more
    general name unless `general_names_confirm`."""
    return (same_kind(item, bank_name) or (first and head_related(item, bank_name))) and (
        general_names_confirm or not broader(bank_name, item)
    )


def _with_instances(
    hierarchy: TaskHierarchy,
    groundings: dict[str, Grounding],
    prims: PrimitiveSet,
    bank: np.ndarray,
    wordbank: WordBank,
    config: AbsenceConfig,
    evidence: dict[str, Evidence],
) -> dict[str, Evidence]:
    """The evidence (and its alternatives) with `instances` and `instance_posterior` set."""
    from ashita.hierarchy.context import (
        RoomCell,
        RoomMention,
        load_rooms,
        room_anchor_rows,
        room_cells,
        room_mention,
        step_mention,
    )

    k = min(config.nearest_names, bank.shape[1])
    order = np.argsort(-bank, axis=1, kind="stable")[:, :k]  # (N, k) nearest names
    near = np.take_along_axis(bank, order, axis=1)
    close = near >= near[:, :1] - config.name_tolerance
    labels = [wordbank.names[j] for j in order[:, 0]]
    rooms = load_rooms()

    def of_kind(name: str, j: int, first: bool) -> bool:
        return _names_kind(name, wordbank.names[j], first, config.general_names_confirm)

    by_name: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def instances_of(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if name not in by_name:
            flags = np.zeros(order.shape, dtype=bool)
            for pos in range(k):
                col = order[:, pos]
                for j in np.unique(col[close[:, pos]]).tolist():
                    flags[:, pos] |= (col == j) & of_kind(name, int(j), pos == 0)
            rows = np.flatnonzero(np.any(flags & close, axis=1))
            component, centres = kind_instances(rows, prims)
            by_name[name] = (rows, component, centres)
        return by_name[name]

    def centre(g: Grounding | None) -> np.ndarray | None:
        return None if g is None else np.asarray(g.center, dtype=np.float64)

    anchor_cache: dict[RoomMention, np.ndarray] = {}
    cells: list[RoomCell] | None = None
    context: dict[str, tuple[np.ndarray | None, np.ndarray | None]] = {}
    for task in hierarchy.without_null_task().tasks:
        targets = {}
        for sub in task.subtasks:
            named = sub.target_item
            if named is not None:
                targets[sub.id] = centre(groundings.get(named.id))
            else:
                grounded = [groundings[i.id] for i in sub.items if i.id in groundings]
                targets[sub.id] = centre(
                    max(grounded, key=lambda g: g.confidence) if grounded else None
                )
        task_room = room_mention(task.description, rooms)
        for sub in task.subtasks:
            others = [c for sid, c in targets.items() if sid != sub.id and c is not None]
            room = step_mention(sub.description, task_room, rooms)
            room = task_room if room is None else room
            anchors = None
            if room is not None:
                if room not in anchor_cache:
                    if room.rank is not None and cells is None:
                        cells = room_cells(prims, labels, rooms)
                    rows = room_anchor_rows(prims, labels, rooms, room, cells)
                    anchor_cache[room] = prims.centers[rows]
                anchors = anchor_cache[room]
            task_centre = np.median(np.stack(others), axis=0) if others else None
            for item in sub.items:
                context[item.id] = (task_centre, anchors)

    def updated(ev: Evidence) -> Evidence:
        rows, component, centres = instances_of(ev.name)
        where = np.flatnonzero(rows == ev.row)
        posterior = 1.0
        if where.size and centres.shape[0] > 1:
            task_centre, anchors = context.get(ev.item_id, (None, None))
            posterior = instance_posterior(centres, int(component[where[0]]), task_centre, anchors)
        return replace(ev, instances=int(centres.shape[0]), instance_posterior=posterior)

    out = {}
    for item_id, ev in evidence.items():
        alt = ev.alternative
        new = updated(ev)
        if alt is not None:
            new = replace(new, alternative=new if alt is ev else updated(alt))
        out[item_id] = new
    return out


def is_there(evidence: Evidence, config: AbsenceConfig) -> bool:
    """Whether the evidence's primitive is of the item's kind: one of its nearest names is, or the
    item's own name is close enough to the best name (`margin`; `name_tolerance` between known,
    unrelated kinds with `kinds_decide`)."""
    if evidence.kind_match:
        return True
    if config.kinds_decide and evidence.kind_conflict:
        return evidence.margin >= -config.name_tolerance
    return evidence.margin >= -config.margin


def is_absent(evidence: Evidence, probability: float | None, config: AbsenceConfig) -> bool:
    """The decision: nothing of the item's kind where it grounded, and another name explains it.

    `probability`: the calibrated probability that the grounding is right (None uncalibrated)."""
    if evidence.kind_match:
        return False
    if evidence.grounded and probability is not None and probability >= config.keep_probability:
        return False
    return not is_there(evidence, config)


def assess_groundings(
    scene: SceneHierarchy,
    hierarchy: TaskHierarchy,
    prims: PrimitiveSet,
    encoder: TextEncoder,
    wordbank: WordBank,
    config: AbsenceConfig | None = None,
    calibration: Calibration | None = None,
    strategy: str = "context",
) -> Assessment:
    """Decide absence, calibrate confidences and return the updated scene hierarchy.

    `strategy` names the grounding mode ("context" or "paper"): their raw confidences differ in
    meaning, so each has its own calibration.
    """
    config = config or AbsenceConfig()
    evidence = collect_evidence(hierarchy, scene.groundings, prims, encoder, wordbank, config)
    if calibration is None and config.calibrate:
        calibration = load_calibration()
    model = calibration.model(strategy) if calibration is not None and config.calibrate else None
    probability = {
        item_id: (model.item_probability(ev.features()) if model else ev.raw_confidence)
        for item_id, ev in evidence.items()
        if ev.grounded
    }
    absent: dict[str, Absence] = {}
    moved: dict[str, Grounding] = {}
    if config.enabled:
        for item_id, ev in evidence.items():
            p = probability.get(item_id, 0.0) if model is not None else None
            if ev.grounded and not is_absent(ev, p, config):
                continue
            if ev.alternative is not None:
                alt = ev.alternative
                evidence[item_id] = alt
                row = alt.row
                moved[item_id] = Grounding(
                    center=tuple(float(v) for v in prims.centers[row]),
                    extent=tuple(float(v) for v in prims.extents[row]),
                    radius=max(float(np.linalg.norm(prims.extents[row])), 1e-3),
                    confidence=alt.raw_confidence,
                    primitives=(int(prims.ids[row]),),
                )
                probability[item_id] = (
                    model.item_probability(alt.features()) if model else alt.raw_confidence
                )
                continue
            if is_absent(ev, p, config):
                absent[item_id] = Absence(nearest=ev.nearest, similarity=round(ev.similarity, 4))
    groundings = dict(scene.groundings)
    groundings.update(moved)
    for item_id in absent:
        groundings.pop(item_id, None)
    kind_probability: dict[str, float] = {}
    for item_id, p in probability.items():
        if item_id in groundings:
            # evidence[item_id] is about the primitive the item is grounded on (moved ones: alt)
            kind = model.kind_probability(evidence[item_id].features()) if model else None
            if kind is not None:
                # On the right object is on an object of its kind: never less likely.
                kind = max(float(kind), float(p))
                kind_probability[item_id] = kind
            groundings[item_id] = replace(
                groundings[item_id], confidence=float(p), kind_confidence=kind
            )
    # The scene's clarity (the same in every item's evidence), an input of the task model.
    clarity = next(iter(evidence.values())).clarity if evidence else None
    groundings = _parents(hierarchy, groundings, scene.groundings, model, clarity)
    names = {item.id: item.name for _, _, item in hierarchy.items()}
    graph = _graph(scene.graph, groundings, moved, names)
    return Assessment(
        scene=replace(scene, graph=graph, groundings=groundings),
        absent=absent,
        evidence=evidence,
        probability=probability,
        kind_probability=kind_probability,
    )


def _parents(
    hierarchy: TaskHierarchy,
    groundings: dict[str, Grounding],
    before: dict[str, Grounding],
    model,
    clarity: float | None = None,
) -> dict[str, Grounding]:
    """Subtask and task groundings after the decision: dropped when nothing under them is left;
    confidences: a subtask's is its target's, a task's the probability that all its steps are right
    (the task model, from the steps' probabilities and the scene's `clarity`)."""
    out = dict(groundings)
    for task in hierarchy.tasks:
        step_probs = []
        for sub in task.subtasks:
            kept = [i for i in sub.items if i.id in out]
            if sub.id in out and not kept:
                del out[sub.id]
            named = sub.target_item
            if named is not None:
                target = out.get(named.id)
            else:
                grounded = [out[i.id] for i in kept]
                target = max(grounded, key=lambda g: g.confidence) if grounded else None
            p = target.confidence if target is not None else 0.0
            step_probs.append(p)
            if sub.id in out and model is not None:
                out[sub.id] = replace(out[sub.id], confidence=float(p))
        if task.id in out:
            if not any(sub.id in out for sub in task.subtasks):
                del out[task.id]
            elif model is not None:
                out[task.id] = replace(
                    out[task.id], confidence=float(model.task_probability(step_probs, clarity))
                )
    return out


def _graph(
    graph: SceneGraph,
    groundings: dict[str, Grounding],
    moved: dict[str, Grounding],
    names: dict[str, str],
) -> SceneGraph:
    """The scene graph without nodes of entities that lost their grounding, moved items' nodes over
    their new primitive, confidences updated."""
    dropped = {
        n.id
        for n in graph.nodes
        if n.layer != Layer.PRIMITIVES and n.entity is not None and n.entity not in groundings
    }
    moved_node = {
        n.entity: n.id for n in graph.nodes if n.layer == Layer.ITEMS and n.entity in moved
    }
    taken = {n.id for n in graph.nodes}
    added = []
    for entity in sorted(set(moved) - set(moved_node)):
        node_id = next(f"i+{k}" for k in range(len(taken) + 1) if f"i+{k}" not in taken)
        taken.add(node_id)
        moved_node[entity] = node_id
        g = moved[entity]
        added.append(
            SceneNode(
                id=node_id,
                layer=Layer.ITEMS,
                name=names.get(entity, entity),
                center=g.center,
                extent=g.extent,
                confidence=g.confidence,
                entity=entity,
            )
        )
    old_parent = set(moved_node.values())
    new_parent = {
        f"p{p}": moved_node[e] for e, g in moved.items() if e in moved_node for p in g.primitives
    }
    nodes = []
    for n in graph.nodes:
        if n.id in dropped:
            continue
        parent = None if n.parent in dropped else n.parent
        if n.layer == Layer.PRIMITIVES:
            if parent in old_parent:
                parent = None
            parent = new_parent.get(n.id, parent)
        if n.entity in moved and n.layer == Layer.ITEMS:
            n = replace(n, center=moved[n.entity].center, extent=moved[n.entity].extent)
        conf = n.confidence
        if n.entity is not None and n.entity in groundings:
            # Every node of an entity carries its calibrated confidence scaled like its grounding's.
            conf = groundings[n.entity].confidence if n.layer != Layer.PRIMITIVES else conf
        nodes.append(replace(n, parent=parent, confidence=float(conf)))
    nodes.extend(replace(n, confidence=groundings[str(n.entity)].confidence) for n in added)
    return replace(graph, nodes=tuple(nodes))


def apply_absence(hierarchy: TaskHierarchy, absent: dict[str, Absence]) -> TaskHierarchy:
    """The hierarchy with every absent item's record set (and its grounding cleared); a substitute
    that refinement recorded on the item earlier is kept, other items lose stale records."""

    def updated(item):
        if item.id not in absent:
            return replace(item, absent=None) if item.absent is not None else item
        record = absent[item.id]
        if record.substitute is None and item.absent is not None:
            record = replace(record, substitute=item.absent.substitute)
        return replace(item, grounding=None, absent=record)

    return TaskHierarchy(
        tasks=tuple(
            replace(
                task,
                subtasks=tuple(
                    replace(
                        sub,
                        items=tuple(updated(item) for item in sub.items),
                    )
                    for sub in task.subtasks
                ),
            )
            for task in hierarchy.tasks
        )
    )


def substitute_for(
    name: str,
    prims: PrimitiveSet,
    encoder: TextEncoder,
    wordbank: WordBank,
    exclude: set[str],
    min_similarity: float = 0.6,
    min_presence: float = 0.0,
) -> str | None:
    """The word-bank name of an in-scene primitive closest in meaning to an absent item's name.

    The scene's vocabulary is what its features say it holds: each primitive's best word-bank name,
    where that name explains the primitive (its cosine at least `min_presence`). Among those, of
    another kind than `name` (the kind is absent) and not in `exclude`, the name most similar to
    `name` in text wins if at least `min_similarity`; else None.
    """
    bank = wordbank.similarities(prims.features)
    best = np.argmax(bank, axis=1)
    present = sorted({int(j) for r, j in enumerate(best.tolist()) if bank[r, j] >= min_presence})
    if not present:
        return None
    query = encoder.encode([name])
    query = query / np.maximum(np.linalg.norm(query, axis=1, keepdims=True), 1e-12)
    text_sim = (wordbank.embeddings[present] @ query[0]).astype(np.float64)
    for k in np.argsort(-text_sim, kind="stable").tolist():
        candidate = wordbank.names[present[k]]
        if text_sim[k] < min_similarity:
            return None
        if (
            candidate.lower() in exclude
            or candidate in STRUCTURE_WORDS
            or same_kind(candidate, name)
        ):
            continue
        return candidate
    return None
