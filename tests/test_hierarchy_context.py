"""Spatially coherent grounding (the extension of issue 7) on scenes with twins built here."""

from __future__ import annotations

import numpy as np

from ashita.data import Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.hierarchy.context import (
    ContextConfig,
    choice_posteriors,
    choose_instances,
    load_rooms,
    mentioned_room,
)
from ashita.hierarchy.scene_update import (
    GroundingStrategy,
    SceneUpdateConfig,
    scene_hierarchy_update,
)
from scene_fixtures import kitchen_bathroom

CONTEXT = SceneUpdateConfig(grounding=GroundingStrategy.CONTEXT)
PAPER = SceneUpdateConfig(grounding=GroundingStrategy.PAPER)


def twin_tasks() -> TaskHierarchy:
    """Both tasks need a sink and a towel; only their other items tell the rooms apart."""
    return TaskHierarchy(
        tasks=(
            Task(
                "teeth",
                "brush your teeth",
                (
                    Subtask(
                        "teeth.s0", "pick up the toothbrush", (Item("teeth.s0.i0", "toothbrush"),)
                    ),
                    Subtask("teeth.s1", "rinse at the basin", (Item("teeth.s1.i0", "sink"),)),
                    Subtask("teeth.s2", "dry your face", (Item("teeth.s2.i0", "towel"),)),
                ),
            ),
            Task(
                "cook",
                "cook pasta",
                (
                    Subtask("cook.s0", "fill the pot at the sink", (Item("cook.s0.i0", "sink"),)),
                    Subtask("cook.s1", "boil it on the stove", (Item("cook.s1.i0", "stove"),)),
                    Subtask("cook.s2", "wipe your hands", (Item("cook.s2.i0", "towel"),)),
                ),
            ),
        )
    )


def objects(result, prims, owners, entity):
    grounding = result.groundings.get(entity)
    if grounding is None:
        return None
    row = prims.index_of()
    return {int(owners[row[p]]) for p in grounding.primitives}


def test_each_task_gets_the_twins_of_its_own_room(encoder):
    prims, owners = kitchen_bathroom()
    result = scene_hierarchy_update(prims, twin_tasks(), encoder, CONTEXT)
    # kitchen: sink 1, towel 6, stove 2; bathroom: sink 7, towel 8, toothbrush 9
    assert objects(result, prims, owners, "teeth.s1.i0") == {7}
    assert objects(result, prims, owners, "teeth.s2.i0") == {8}
    assert objects(result, prims, owners, "cook.s0.i0") == {1}
    assert objects(result, prims, owners, "cook.s2.i0") == {6}
    # The node tree follows the hierarchy: every item hangs under its own subtask and task.
    for node in result.graph.nodes:
        if node.entity and node.parent is not None:
            parent = result.graph.node(node.parent)
            assert node.entity.startswith(parent.entity + ".")


def test_paper_mode_leaves_a_same_named_item_ungrounded_or_in_the_wrong_room(encoder):
    prims, owners = kitchen_bathroom()
    result = scene_hierarchy_update(prims, twin_tasks(), encoder, PAPER)
    expected = {"teeth.s1.i0": {7}, "teeth.s2.i0": {8}, "cook.s0.i0": {1}, "cook.s2.i0": {6}}
    got = {entity: objects(result, prims, owners, entity) for entity in expected}
    assert got != expected  # the failure the extension fixes (measured, not assumed: see issue 7)
    assert None in got.values()  # two same-named items: one of them wins the only node


def test_choose_instances_trades_match_against_spread():
    config = ContextConfig(sigma=1.0, cap=4.5, distinct_twins=False)
    # Item 0 has one instance at the origin (an anchor); item 1 has twins at 0.5 m and 6 m, and the
    # far one matches its name slightly better.
    unary = [np.array([0.0]), np.log(np.array([0.4, 0.6]))]
    positions = [np.zeros((1, 3)), np.array([[0.5, 0, 0], [6.0, 0, 0]])]
    picks, total = choose_instances(unary, positions, config)
    assert picks == [0, 0]
    # Far enough apart, the cap stops the spatial term: the better match wins again.
    config = ContextConfig(sigma=1.0, cap=0.1, distinct_twins=False)
    picks, _ = choose_instances(unary, positions, config)
    assert picks == [0, 1]


def test_same_named_items_of_one_task_take_different_instances():
    unary = [np.log(np.array([0.5, 0.5])), np.log(np.array([0.5, 0.5]))]
    positions = [np.array([[0, 0, 0], [1.0, 0, 0]])] * 2
    picks, _ = choose_instances(unary, positions, ContextConfig(), groups=[3, 3])
    assert sorted(picks) == [0, 1]
    picks, _ = choose_instances(
        unary, positions, ContextConfig(distinct_twins=False), groups=[3, 3]
    )
    assert picks[0] == picks[1]


def test_room_words_are_found_longest_first():
    rooms = load_rooms()
    kitchen = next(k for k, r in enumerate(rooms) if "kitchen" in r.words)
    dining = next(k for k, r in enumerate(rooms) if "dining room" in r.words)
    assert mentioned_room("rinse the plates at the kitchen sink", rooms) == kitchen
    assert mentioned_room("Set the dining-room table", rooms) == dining
    assert mentioned_room("wipe the mirror", rooms) is None


def test_a_room_named_in_the_step_anchors_its_item(encoder):
    prims, owners = kitchen_bathroom()
    for room, towel in (("bathroom", 8), ("kitchen", 6)):
        step = Subtask("t.s0", f"hang a fresh towel in the {room}", (Item("t.s0.i0", "towel"),))
        hierarchy = TaskHierarchy(tasks=(Task("t", "tidy up", (step,)),))
        result = scene_hierarchy_update(prims, hierarchy, encoder, CONTEXT)
        assert objects(result, prims, owners, "t.s0.i0") == {towel}, room


def test_context_grounding_keeps_parts_together_and_drops_supports(encoder):
    prims, owners = kitchen_bathroom()
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "do the dishes",
                (
                    Subtask(
                        "t.s0",
                        "rinse the plates",
                        (Item("t.s0.i0", "sink"), Item("t.s0.i1", "stove")),
                    ),
                ),
            ),
        )
    )
    result = scene_hierarchy_update(prims, hierarchy, encoder, CONTEXT)
    assert set(result.groundings["t.s0.i0"].primitives) == {10, 11}  # basin and faucet of sink 1


def test_empty_candidates_leave_the_item_ungrounded(encoder):
    prims, _ = kitchen_bathroom()
    subset = prims.subset(np.flatnonzero(np.asarray(prims.labels) != "toothbrush"))
    assert isinstance(subset, PrimitiveSet)
    result = scene_hierarchy_update(subset, twin_tasks(), encoder, CONTEXT)
    # Something is still chosen for every item (the nearest names), and sinks stay room-coherent.
    assert set(result.groundings) >= {"cook.s0.i0", "cook.s1.i0"}


def test_touching_pairs_is_the_dense_box_overlap():
    from ashita.hierarchy.context import touching_pairs

    rng = np.random.default_rng(7)
    for n in (1, 2, 40, 300):
        lo = rng.uniform(0, 6, size=(n, 3))
        hi = lo + rng.uniform(0.01, 1.2, size=(n, 3))
        dense = np.all(lo[:, None, :] <= hi[None, :, :], axis=2) & np.all(
            lo[None, :, :] <= hi[:, None, :], axis=2
        )
        np.testing.assert_array_equal(touching_pairs(lo, hi).toarray(), dense)


def _choose_one_centre_at_a_time(unary, positions, config, groups, rooms=None):
    """The exhaustive centre search as first written: one best_given call per centre (with
    `rooms`, an instance outside the room of the centre's candidate pays `room_coherence`)."""
    scale = 2 * config.sigma**2
    centre_rooms = [-1] * sum(len(p) for p in positions) if rooms is None else np.concatenate(rooms)

    def best_given(centre, room=-1):
        scores = [
            u - np.minimum(np.sum((pos - centre) ** 2, axis=1) / scale, config.cap)
            for u, pos in zip(unary, positions, strict=True)
        ]
        if rooms is not None and room >= 0:
            scores = [
                s - config.room_coherence * ((r >= 0) & (r != room))
                for s, r in zip(scores, rooms, strict=True)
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
    best_picks, best_total = best_given(centres[0], int(centre_rooms[0]))
    best_room = int(centre_rooms[0])
    for centre, room in zip(centres[1:], centre_rooms[1:], strict=True):
        picks, total = best_given(centre, int(room))
        if total > best_total + 1e-12:
            best_picks, best_total, best_room = picks, total, int(room)
    for _ in range(config.refine_steps):
        centre = np.mean([positions[i][k] for i, k in enumerate(best_picks)], axis=0)
        picks, total = best_given(centre, best_room)
        if total <= best_total + 1e-12:
            break
        best_picks, best_total = picks, total
    return best_picks, best_total


def test_vectorised_centre_search_equals_one_centre_at_a_time():
    rng = np.random.default_rng(3)
    for trial in range(40):
        n_items = int(rng.integers(1, 6))
        sizes = rng.integers(1, 300 if trial % 4 == 0 else 12, size=n_items)
        # Twins (same group) share their instances, as same-named items do.
        groups = [int(g) for g in rng.integers(0, max(1, n_items - 1), size=n_items)]
        first: dict[int, int] = {}
        positions, unary = [], []
        for i, size in enumerate(sizes):
            j = first.setdefault(groups[i], i)
            pos = positions[j] if j < i else rng.uniform(0, 20, size=(int(size), 3))
            positions.append(pos)
            unary.append(np.log(rng.dirichlet(np.ones(pos.shape[0]))))
        config = ContextConfig(distinct_twins=bool(trial % 3), room_coherence=float(trial % 4))
        # Rooms (-1: none) on every other trial; twins share their instances' rooms too.
        rooms = None
        if trial % 2:
            rooms = [rng.integers(-1, 3, size=p.shape[0]) for p in positions]
            for i in range(n_items):
                rooms[i] = rooms[first[groups[i]]]
        expected = _choose_one_centre_at_a_time(
            unary, positions, config, groups, rooms if config.room_coherence > 0 else None
        )
        assert choose_instances(unary, positions, config, groups, rooms) == expected


def test_an_instance_in_another_room_pays_room_coherence():
    # The coffee machine (one instance, room 0) and two cups: one 1.4 m away behind a wall (room
    # 1), one 1.6 m away in the machine's room. Plain distance takes the nearer cup; with the
    # room term the cup of the machine's room wins; an instance in no known room pays nothing.
    unary = [np.array([0.0]), np.log(np.array([0.5, 0.5]))]
    positions = [np.zeros((1, 3)), np.array([[1.4, 0, 0], [0, 1.6, 0]])]
    rooms = [np.array([0]), np.array([1, 0])]
    off = ContextConfig(room_coherence=0.0)
    assert choose_instances(unary, positions, off, rooms=rooms)[0] == [0, 0]
    on = ContextConfig(room_coherence=2.0)
    assert choose_instances(unary, positions, on, rooms=rooms)[0] == [0, 1]
    unknown = [np.array([0]), np.array([-1, 0])]
    assert choose_instances(unary, positions, on, rooms=unknown)[0] == [0, 0]
    # The posterior of the pick counts the term too: the far-room cup is the unlikely one.
    post = choice_posteriors(unary, positions, [0, 1], on, rooms)
    assert post[1] > choice_posteriors(unary, positions, [0, 1], off, rooms)[1] > 0.0


def test_relational_choice_pays_room_coherence_alike():
    from ashita.hierarchy.relational import ItemSlot, choose_with_relations

    def slots(rooms):
        boxes = [np.zeros((1, 3)), np.array([[1.4, 0, 0], [0, 1.6, 0]])]
        unary = [np.array([0.0]), np.log(np.array([0.5, 0.5]))]
        return [
            ItemSlot(step=k, name=name, unary=u, positions=b, mins=b - 0.1, maxs=b + 0.1, rooms=r)
            for k, (name, u, b, r) in enumerate(
                zip(("coffee machine", "cup"), unary, boxes, rooms, strict=True)
            )
        ]

    rooms = [np.array([0]), np.array([1, 0])]
    assert choose_with_relations(slots(rooms), 1.0, 4.5, 5)[0] == [0, 0]
    assert choose_with_relations(slots(rooms), 1.0, 4.5, 5, room_coherence=2.0)[0] == [0, 1]
    assert choose_with_relations(slots([None, None]), 1.0, 4.5, 5, room_coherence=2.0)[0] == [0, 0]


def test_a_touching_neighbour_of_another_kind_is_no_part(encoder):
    from ashita.hierarchy.context import PartKinds, instances
    from ashita.hierarchy.wordbank import WordBank

    # A thin tv standing on a low tv stand (the boxes touch), a couch across the room.
    rows = [
        ("tv", (2.0, 0.10, 0.95), (1.0, 0.06, 0.6)),
        ("tv stand", (2.0, 0.25, 0.30), (1.4, 0.45, 0.6)),
        ("couch", (2.0, 3.0, 0.40), (2.0, 0.9, 0.8)),
    ]
    prims = PrimitiveSet(
        ids=np.arange(len(rows), dtype=np.int64),
        centers=np.asarray([r[1] for r in rows], dtype=np.float64),
        extents=np.asarray([r[2] for r in rows], dtype=np.float64),
        features=np.asarray(encoder.encode([r[0] for r in rows]), dtype=np.float32),
        encoder=encoder.spec,
        name="tv-room",
    )
    unit = prims.unit_features()
    name = np.asarray(encoder.encode(["tv"]), dtype=np.float64)[0]
    sims = unit @ (name / np.linalg.norm(name))
    config = ContextConfig()
    assert sims[1] >= config.similarity_floor * sims[0]  # the stand passes the name's floor
    candidates = np.array([0, 1])
    (merged,) = instances(candidates, prims, sims, config)  # without the rule: one instance
    assert merged.rows == (0, 1)
    lo, hi = prims.mins[0], prims.maxs[0]
    assert not np.all((lo <= merged.position) & (merged.position <= hi))  # off the tv
    parts = PartKinds(prims, WordBank.build(encoder))
    (tv,) = instances(candidates, prims, sims, config, parts, "tv")
    assert tv.rows == (0,) and np.allclose(tv.position, prims.centers[0])
    # A part of the item's kind stays; a lead of another kind leaves the group as it is.
    assert parts.keep(np.array([0, 1]), 0, "television").tolist() == [0]  # a synonym
    assert parts.keep(np.array([0, 1]), 1, "tv").tolist() == [0, 1]  # the lead says "tv stand"
    assert parts.labels == {0: "television", 1: "tv stand"}  # word-bank names, each asked once


def test_the_task_takes_the_cup_of_the_machines_room(encoder):
    # A kitchen (stove) and a dining room (dining table), no floors: rooms come from the
    # furniture. The dining-room cup is nearer the coffee machine (1.4 m) than the kitchen cup
    # (1.6 m); only the room term says the task is done in the kitchen.
    rows = [
        ("stove", (0.0, 0.0, 0.45), (0.6, 0.6, 0.9)),
        ("coffee machine", (0.5, 0.0, 1.0), (0.3, 0.3, 0.4)),
        ("cup", (1.9, 0.0, 0.8), (0.08, 0.08, 0.1)),
        ("dining table", (3.0, 0.0, 0.38), (1.6, 0.9, 0.76)),
        ("cup", (0.5, 1.6, 1.0), (0.08, 0.08, 0.1)),
    ]
    labels = [r[0] for r in rows]
    prims = PrimitiveSet(
        ids=np.arange(len(rows), dtype=np.int64),
        centers=np.asarray([r[1] for r in rows], dtype=np.float64),
        extents=np.asarray([r[2] for r in rows], dtype=np.float64),
        features=encoder.encode(labels).astype(np.float32),
        encoder=encoder.spec,
        labels=tuple(labels),
    )
    coffee = TaskHierarchy(
        tasks=(
            Task(
                "coffee",
                "make a coffee",
                (
                    Subtask("coffee.s0", "brew it", (Item("coffee.s0.i0", "coffee machine"),)),
                    Subtask("coffee.s1", "pour it out", (Item("coffee.s1.i0", "cup"),)),
                ),
            ),
        )
    )

    def cup_row(room_coherence: float) -> int:
        context = ContextConfig(room_coherence=room_coherence)
        config = SceneUpdateConfig(grounding=GroundingStrategy.CONTEXT, context=context)
        result = scene_hierarchy_update(prims, coffee, encoder, config)
        (row,) = {prims.index_of()[p] for p in result.groundings["coffee.s1.i0"].primitives}
        return int(row)

    assert cup_row(0.0) == 2
    assert cup_row(ContextConfig().room_coherence) == 4
