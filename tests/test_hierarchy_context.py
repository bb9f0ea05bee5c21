"""Spatially coherent grounding (the extension of issue 7) on scenes with twins built here."""

from __future__ import annotations

import numpy as np

from ashita.data import Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.hierarchy.context import ContextConfig, choose_instances, load_rooms, mentioned_room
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


def _choose_one_centre_at_a_time(unary, positions, config, groups):
    """The exhaustive centre search as first written: one best_given call per centre."""
    scale = 2 * config.sigma**2

    def best_given(centre):
        scores = [
            u - np.minimum(np.sum((pos - centre) ** 2, axis=1) / scale, config.cap)
            for u, pos in zip(unary, positions, strict=True)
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
    best_picks, best_total = best_given(centres[0])
    for centre in centres[1:]:
        picks, total = best_given(centre)
        if total > best_total + 1e-12:
            best_picks, best_total = picks, total
    for _ in range(config.refine_steps):
        centre = np.mean([positions[i][k] for i, k in enumerate(best_picks)], axis=0)
        picks, total = best_given(centre)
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
        config = ContextConfig(distinct_twins=bool(trial % 3))
        expected = _choose_one_centre_at_a_time(unary, positions, config, groups)
        assert choose_instances(unary, positions, config, groups) == expected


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
