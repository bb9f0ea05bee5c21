"""Rank words that pick one room of several ("the guest bathroom", "the main bedroom")."""

import numpy as np
import pytest

from ashita.data import PrimitiveSet
from ashita.hierarchy.context import (
    RoomMention,
    load_rooms,
    ranked_room,
    room_anchor_rows,
    room_cells,
    room_mention,
    step_mention,
)

ROOMS = load_rooms()
BATH = next(k for k, r in enumerate(ROOMS) if "bathroom" in r.words)
BED = next(k for k, r in enumerate(ROOMS) if "bedroom" in r.words)


def test_rank_words_give_the_rank_by_size():
    assert room_mention("the guest's bathroom needs towels", ROOMS) == RoomMention(BATH, -1)
    assert room_mention("vacuum the first bedroom", ROOMS) == RoomMention(BED, 0)
    assert room_mention("from the bathroom to the guest bathroom", ROOMS) == RoomMention(BATH, -1)
    assert room_mention("wipe the small bathroom mirror", ROOMS) == RoomMention(BATH)  # the mirror
    assert room_mention("tidy the small bathroom", ROOMS) == RoomMention(BATH, -1)
    assert room_mention("tidy the small bathroom and the hall", ROOMS) == RoomMention(BATH, -1)
    assert room_mention("the bathroom's main light", ROOMS) == RoomMention(BATH)
    assert room_mention("give the guest bathroom a good scrub", ROOMS) == RoomMention(BATH, -1)
    assert room_mention("get the main bedroom ready for the night", ROOMS) == RoomMention(BED, 0)
    assert room_mention("make up the bed in the master bedroom", ROOMS) == RoomMention(BED, 0)
    assert room_mention("vacuum the second bedroom", ROOMS) == RoomMention(BED, 1)
    assert room_mention("air out the spare room", ROOMS) == RoomMention(BED, -1)  # in the word
    assert room_mention("rinse the plates at the kitchen sink", ROOMS).rank is None
    assert room_mention("clean the bathroom", ROOMS) == RoomMention(BATH, None)
    assert room_mention("wipe the mirror", ROOMS) is None


def _scene(extra: list[tuple[str, tuple[float, float, float], tuple[float, float, float]]]):
    """Two bathrooms: a large one around (0, 0) (furniture over 3 x 3 m) and a small one around
    (6, 0) (1.5 x 1.5 m); each has a toilet, a bathtub and a towel; plus `extra` primitives."""
    rows = [
        ("toilet", (0.0, 0.0, 0.4), (0.5, 0.7, 0.8)),
        ("bathtub", (1.2, 1.2, 0.3), (0.8, 1.6, 0.6)),
        ("towel", (-1.3, -1.3, 1.0), (0.4, 0.1, 0.6)),
        ("toilet", (6.0, 0.0, 0.4), (0.5, 0.7, 0.8)),
        ("bathtub", (6.6, 0.6, 0.3), (0.6, 0.6, 0.6)),
        ("towel", (5.4, -0.6, 1.0), (0.4, 0.1, 0.6)),
        *extra,
    ]
    n = len(rows)
    rng = np.random.default_rng(0)
    prims = PrimitiveSet(
        ids=np.arange(n, dtype=np.int64),
        centers=np.asarray([r[1] for r in rows], dtype=np.float64),
        extents=np.asarray([r[2] for r in rows], dtype=np.float64),
        features=rng.normal(size=(n, 8)).astype(np.float32),
        encoder="test",
    )
    return prims, [r[0] for r in rows]


def test_main_is_the_largest_room_and_guest_the_smallest():
    prims, labels = _scene([])
    cells = room_cells(prims, labels, ROOMS)
    assert [(cell.kind, sorted(cell.rows.tolist()), cell.floor) for cell in cells] == [
        (BATH, [0, 1, 2], False),
        (BATH, [3, 4, 5], False),
    ]
    assert sorted(ranked_room(cells, BATH, 0).tolist()) == [0, 1, 2]
    assert sorted(ranked_room(cells, BATH, -1).tolist()) == [3, 4, 5]
    assert sorted(ranked_room(cells, BATH, 5).tolist()) == [3, 4, 5]  # clipped to the last
    assert ranked_room(cells, BED, 0) is None  # no bedroom at all
    # The pull of "the guest bathroom" is towards the small room's anchors only; no rank: both.
    guest = room_anchor_rows(prims, labels, ROOMS, RoomMention(BATH, -1))
    assert guest.tolist() == [3, 4]
    assert room_anchor_rows(prims, labels, ROOMS, RoomMention(BATH)).tolist() == [0, 1, 3, 4]


def test_a_ranked_room_without_anchors_is_marked_by_its_seed():
    living = next(k for k, r in enumerate(ROOMS) if "living room" in r.words)
    assert "couch" in ROOMS[living].seeds and "couch" not in ROOMS[living].anchors
    prims, labels = _scene([])
    labels = ["couch", "chair", "lamp", "sofa", "chair", "lamp"]  # two living rooms
    assert room_anchor_rows(prims, labels, ROOMS, RoomMention(living, 0)).tolist() == [0]
    assert room_anchor_rows(prims, labels, ROOMS, RoomMention(living, -1)).tolist() == [3]
    assert room_anchor_rows(prims, labels, ROOMS, RoomMention(living)).tolist() == [3]  # anchors


def test_one_room_of_the_kind_keeps_all_its_anchors():
    prims, labels = _scene([])
    labels[3] = "chair"  # the second toilet is gone: one bathroom
    cells = room_cells(prims, labels, ROOMS)
    assert ranked_room(cells, BATH, -1) is None
    assert room_anchor_rows(prims, labels, ROOMS, RoomMention(BATH, -1)).tolist() == [0, 1, 4]


def test_a_floor_segment_is_a_room_with_the_floors_area():
    # Each bathroom has its floor; the small room's says it is 4 x 4 m. A floor without any
    # room's furniture (a hallway, y 3..5) is no room.
    prims, labels = _scene(
        [
            ("floor", (6.0, 0.0, 0.0), (4.0, 4.0, 0.02)),
            ("floor", (0.0, 0.3, 0.0), (3.4, 3.6, 0.02)),
            ("floor", (3.0, 4.0, 0.0), (8.0, 2.0, 0.02)),
            ("chair", (3.0, 4.5, 0.45), (0.5, 0.5, 0.9)),
        ]
    )
    cells = room_cells(prims, labels, ROOMS)
    assert sorted((sorted(c.rows.tolist()), c.kind, c.area, c.floor) for c in cells) == [
        ([0, 1, 2], BATH, pytest.approx(3.4 * 3.6), True),
        ([3, 4, 5], BATH, 16.0, True),  # the floor itself is structure, no member
    ]
    assert sorted(ranked_room(cells, BATH, 0).tolist()) == [3, 4, 5]


def test_floor_and_furniture_areas_are_not_compared():
    # Only the small bathroom has a floor segment, so the other toilet starts no furniture room
    # of the same kind (its box area would be compared with a floor's): one bathroom, no rank.
    prims, labels = _scene([("floor", (6.0, 0.0, 0.0), (4.0, 4.0, 0.02))])
    cells = room_cells(prims, labels, ROOMS)
    assert [(c.kind, sorted(c.rows.tolist())) for c in cells] == [(BATH, [3, 4, 5])]
    assert ranked_room(cells, BATH, -1) is None


def test_a_floor_under_two_seeds_is_not_one_room():
    # One floor spans both bathrooms: the furniture decides, as without floors.
    prims, labels = _scene([("floor", (3.0, 0.0, 0.0), (12.0, 6.0, 0.02))])
    cells = room_cells(prims, labels, ROOMS)
    assert [(sorted(c.rows.tolist()), c.floor) for c in cells] == [
        ([0, 1, 2], False),
        ([3, 4, 5], False),
    ]
    guest = room_anchor_rows(prims, labels, ROOMS, RoomMention(BATH, -1))
    assert guest.tolist() == [3, 4]


def test_overlapping_floors_give_a_primitive_to_the_smallest():
    prims, labels = _scene(
        [
            ("floor", (6.0, 0.0, 0.0), (2.0, 2.0, 0.02)),
            ("floor", (4.0, 0.0, 0.0), (12.0, 6.0, 0.02)),  # covers both rooms
        ]
    )
    cells = room_cells(prims, labels, ROOMS)
    assert sorted((sorted(c.rows.tolist()), c.area) for c in cells) == [
        ([0, 1, 2], 72.0),
        ([3, 4, 5], 4.0),
    ]


def test_a_step_naming_its_tasks_room_without_rank_keeps_the_tasks_rank():
    task = room_mention("tidy the main bathroom", ROOMS)
    assert step_mention("hang a fresh towel in the bathroom", task, ROOMS) == RoomMention(BATH, 0)
    assert step_mention("hang a fresh towel", task, ROOMS) is None  # the task's room applies
    assert step_mention("fetch a towel from the guest bathroom", task, ROOMS) == RoomMention(
        BATH, -1
    )
    assert step_mention("then the bedroom", task, ROOMS) == RoomMention(BED)


def test_rank_words_reach_the_grounding(encoder):
    from ashita.data import Item, Subtask, Task, TaskHierarchy
    from ashita.hierarchy.context import ContextConfig
    from ashita.hierarchy.scene_update import (
        GroundingStrategy,
        SceneUpdateConfig,
        scene_hierarchy_update,
    )

    prims, labels = _scene([])
    rng = np.random.default_rng(0)
    features = encoder.encode(labels) + 0.02 * rng.normal(size=(len(labels), encoder.dim))
    prims = PrimitiveSet(
        ids=prims.ids,
        centers=prims.centers,
        extents=prims.extents,
        features=features.astype(np.float32),
        encoder=encoder.spec,
    )

    def towel(text: str, ranks: bool = True) -> list[int]:
        sub = Subtask("t.s0", text, (Item("t.s0.i0", "towel"),))
        hierarchy = TaskHierarchy(tasks=(Task("t", "tidy up", (sub,)),))
        config = SceneUpdateConfig(
            grounding=GroundingStrategy.CONTEXT, context=ContextConfig(room_ranks=ranks)
        )
        return sorted(
            scene_hierarchy_update(prims, hierarchy, encoder, config)
            .groundings["t.s0.i0"]
            .primitives
        )

    assert towel("hang a fresh towel in the main bathroom") == [2]
    assert towel("hang a fresh towel in the guest bathroom") == [5]
    # Ranks off: the rank word is ignored, as if the text named a bathroom only.
    plain = towel("hang a fresh towel in the bathroom")
    assert towel("hang a fresh towel in the guest bathroom", ranks=False) == plain
    assert towel("hang a fresh towel in the main bathroom", ranks=False) == plain
