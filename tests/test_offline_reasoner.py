"""The offline reasoner: plausible, schema-valid, deterministic answers from the knowledge file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ashita.backends.llm import make_llm, validate_answer
from ashita.backends.llm.knowledge import (
    default_knowledge_path,
    default_knowledge_paths,
    load_knowledge,
)
from ashita.backends.llm.offline import OfflineReasoner
from ashita.backends.llm.questions import (
    DEFAULT_EXAMPLE,
    build_query,
    ground_objects,
    initial_hierarchy,
    items_for_subtask,
    new_subtasks,
    score_items,
)
from ashita.errors import FormatError


def _items(hierarchy):
    return {item for sub in hierarchy for item in sub["items"]}


def test_knowledge_file_is_consistent():
    kb = load_knowledge(default_knowledge_path())
    assert 40 <= len(kb.activities) <= 80
    assert all(a.source == "hand-written" for a in kb.activities)
    texts = kb.all_texts()
    assert "cook dinner" in texts and "wipe the mirror with a cloth" in texts
    assert len(texts) == sum(1 + len(a.aliases) + len(a.subtasks) for a in kb.activities)
    names = kb.name_table()
    assert names["couch"] == "sofa" and names["fridge"] == "refrigerator"
    for sub in kb.subtasks():
        assert all(item in kb.synonyms for item in sub.items)


def test_bddl_knowledge_is_derived_and_merged():
    hand = load_knowledge(default_knowledge_path())
    bddl = load_knowledge(default_knowledge_paths()[1])
    assert len(bddl.activities) > 800
    assert all(a.source.startswith("bddl:") for a in bddl.activities)
    about = json.loads(Path(bddl.source).read_text(encoding="utf-8"))["about"]
    assert "bddl 3.6.0" in about and "MIT" in about
    merged = load_knowledge()
    names = [a.name for a in merged.activities]
    assert len(names) == len(set(names)) and names[: len(hand.activities)] == [
        a.name for a in hand.activities
    ]
    # Goal conditions became steps: a dust goal is wiping with the activity's cleaning tools.
    windows = merged.activity("cleaning windows")
    assert windows.source == "bddl:cleaning_windows"
    wipe = windows.subtasks[0]
    assert wipe.description == "wipe the dust off the window" and wipe.items[0] == "window"
    assert set(wipe.items[1:]) <= {"cloth", "towel", "hand towel", "sponge", "scrub brush"}
    assert len(wipe.items) > 1
    for sub in merged.subtasks():
        assert all(item in merged.synonyms for item in sub.items)


def test_bad_knowledge_file_is_a_one_line_format_error(tmp_path):
    good = json.loads(default_knowledge_path().read_text(encoding="utf-8"))
    good["activities"][0]["subtasks"][0]["items"].append("flux capacitor")
    path = tmp_path / "kb.json"
    path.write_text(json.dumps(good))
    with pytest.raises(FormatError, match=r"kb.json: .*item 'flux capacitor' is not listed"):
        load_knowledge(path)
    path.write_text(json.dumps({"format": "ashita.knowledge/0"}))
    with pytest.raises(FormatError, match="expected 'ashita.knowledge/1'"):
        load_knowledge(path)


def test_prepare_for_dinner(reasoner):
    hierarchy = initial_hierarchy(reasoner, "prepare for dinner", DEFAULT_EXAMPLE)
    assert 2 <= len(hierarchy) <= 6
    items = _items(hierarchy)
    assert {"stove", "pot", "refrigerator"} <= items  # cooking it (one activity: its first steps)
    assert not items & {"toothbrush", "toilet", "washing machine", "bed"}
    table = _items(initial_hierarchy(reasoner, "set the table for dinner", DEFAULT_EXAMPLE))
    assert {"plate", "fork"} <= table
    assert not table & {"toothbrush", "toilet", "washing machine", "bed"}


def test_other_spec_tasks_get_plausible_items(reasoner):
    bathroom = initial_hierarchy(reasoner, "quick bathroom cleaning")
    assert len(bathroom) <= 3  # "quick" asks for a short hierarchy
    assert {"toilet", "sink", "mirror"} <= _items(bathroom)
    assert {"washing machine", "laundry basket"} <= _items(
        initial_hierarchy(reasoner, "do the laundry")
    )
    assert {"toothbrush", "bed"} <= _items(initial_hierarchy(reasoner, "get ready for bed"))


def test_score_items_is_calibrated(reasoner):
    items = ["toothbrush", "plate", "fork", "sofa", "toilet_brush"]
    teeth = score_items(reasoner, items, "brush teeth")
    table = score_items(reasoner, items, "set the table")
    assert teeth["toothbrush"] >= 0.8 and table["toothbrush"] <= 0.2
    assert table["plate"] >= 0.8 and table["fork"] >= 0.8 and teeth["plate"] <= 0.2
    assert max(teeth["sofa"], table["sofa"], table["toilet_brush"]) < 0.5
    # An item named in the step is required; a sibling item of the activity is only related.
    step = score_items(
        reasoner, ["mirror", "toilet brush", "plate"], "wipe the mirror with a cloth"
    )
    assert step["mirror"] >= 0.9 and 0.3 < step["toilet brush"] < 0.8 and step["plate"] < 0.2
    # Word-bank style labels and synonyms resolve to known items.
    assert score_items(reasoner, ["dining_chair", "couch"], "eat dinner")["dining_chair"] >= 0.8


def test_unknown_action_stays_below_threshold(reasoner):
    scores = score_items(reasoner, ["plate", "toothbrush", "sofa"], "calibrate the spectrometer")
    assert max(scores.values()) < 0.8


def test_items_for_subtask(reasoner):
    assert items_for_subtask(reasoner, "quick bathroom cleaning", "wipe the mirror")[0] == "mirror"
    assert items_for_subtask(reasoner, "get ready for bed", "brush your teeth") == ["toothbrush"]
    assert items_for_subtask(reasoner, "make lunch", "open the fridge") == ["refrigerator"]
    assert items_for_subtask(reasoner, "eat", "put the book back on the couch") == ["book", "sofa"]


def test_new_subtasks_use_each_given_item_once(reasoner):
    given = ["plate", "fork", "napkin", "candle", "side_table"]
    steps = new_subtasks(
        reasoner, "prepare for dinner", ["cook the food in a pot on the stove"], given
    )
    used = [item for step in steps for item in step["items"]]
    assert sorted(used) == sorted(given)  # every item placed, none twice
    assert any(set(step["items"]) >= {"plate", "fork"} for step in steps)
    assert {
        "description": "put the candle on the side table",
        "items": ["candle", "side_table"],
    } in steps


def test_ground_objects_prefers_cohesive_objects(reasoner):
    objects = [
        {"id": 1, "label": "toilet", "center": [0.0, 0.0, 0.4]},
        {"id": 2, "label": "mirror", "center": [9.0, 6.0, 1.5]},  # a mirror in another room
        {"id": 3, "label": "mirror", "center": [0.8, 0.1, 1.5]},
        {"id": 4, "label": "washbasin", "center": [0.8, 0.3, 0.8]},
        {"id": 5, "label": "toilet_brush", "center": [0.2, 0.2, 0.1]},
        {"id": 6, "label": "couch", "center": [9.0, 5.0, 0.4]},
        {"id": 7, "label": "faucet", "center": [0.8, 0.4, 1.0]},
    ]
    steps = ground_objects(reasoner, "quick bathroom cleaning", objects)
    ids = [i for step in steps for i in step["object_ids"]]
    assert {1, 3, 4, 5} <= set(ids) and 2 not in ids and 6 not in ids


def test_answers_validate_and_are_deterministic(reasoner):
    queries = [
        build_query("initial_hierarchy", {"task": "water the flowers", "example": DEFAULT_EXAMPLE}),
        build_query(
            "score_items",
            {"items": ["watering_can", "plant", "zebra"], "action": "water the plants"},
        ),
        build_query(
            "new_subtasks",
            {
                "task": "tidy up",
                "previous_steps": ["fold the blanket"],
                "items": ["toy", "book", "vase"],
            },
        ),
        build_query("items_for_subtask", {"task": "read", "subtask": "find something to read"}),
        build_query(
            "ground_objects",
            {"task": "watch a film", "objects": [{"id": 3, "label": "tv", "center": [1, 2, 1]}]},
        ),
        build_query("initial_hierarchy", {"task": "xyzzy plugh", "example": DEFAULT_EXAMPLE}),
    ]
    fresh = OfflineReasoner()
    for query in queries:
        text = reasoner.answer(query)
        validate_answer(json.loads(text), query.schema)
        assert fresh.answer(query) == text


def test_offline_through_the_cache(tmp_path):
    path = tmp_path / "offline.sqlite"
    first = initial_hierarchy(make_llm("offline", cache_path=path), "vacuum the rug")
    assert first == initial_hierarchy(make_llm("replay", cache_path=path), "vacuum the rug")
