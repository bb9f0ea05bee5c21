"""Kinds and synonyms (`ashita.text.kinds`): bddl's synset tables plus the hand-written aliases."""

from __future__ import annotations

from ashita.hierarchy.wordbank import load_wordbank
from ashita.text import kinds
from ashita.text.kinds import (
    exact_kind_of,
    is_a,
    kind_coverage,
    kind_name,
    kind_of,
    prefer_scene_name,
    same_kind,
    synonyms,
)


def test_everyday_names_find_their_kind():
    assert kind_of("mug") == kind_of("cup") == "cup.n.01"
    assert kind_of("telly") == kind_of("TV") == kind_of("television") == "television_receiver.n.01"
    assert kind_of("bin") == kind_of("trash_can") == kind_of("Trash Can") == "ashcan.n.01"
    assert kind_of("tap") == kind_of("faucet") == "faucet.n.01"
    assert kind_of("couch") == kind_of("sofa")
    assert kind_of("mugs") == "cup.n.01"  # plural
    assert kind_of("flux capacitor") is None and kind_of("") is None


def test_same_kind_and_is_a():
    assert same_kind("mug", "cup") and same_kind("telly", "tv") and same_kind("bin", "trash can")
    assert same_kind("coffee table", "table")  # a coffee table is a table
    assert is_a("armchair", "chair") and is_a("armchair", "chair.n.01")
    assert not is_a("chair", "armchair")
    assert not same_kind("cup", "plate") and not same_kind("toilet", "toilet paper")
    assert not same_kind("cup", "furniture")  # too general to make two things one kind
    assert not same_kind("tv stand", "nightstand")
    # A compound the tables lack is its head noun's kind, but not exactly.
    assert kind_of("dining chair") == "chair.n.01" and exact_kind_of("dining chair") is None


def test_names_synonyms_and_scene_names():
    assert kind_name("ashcan.n.01") == "ashcan" or kind_name("ashcan.n.01") == "trash can"
    assert {"telly", "television"} <= set(synonyms("tv"))
    assert "bin" in synonyms("trash can") and synonyms("flux capacitor") == ()
    scene = ["cup", "dining table", "trash_can", "tv"]
    assert prefer_scene_name("mug", scene) == "cup"
    assert prefer_scene_name("bin", scene) == "trash_can"
    assert prefer_scene_name("telly", scene) == "tv"
    assert prefer_scene_name("table", scene) == "dining table"
    assert prefer_scene_name("kettle", scene) == "kettle"  # nothing of its kind: unchanged


def test_word_bank_labels_map_into_the_same_space():
    bank = load_wordbank()
    # Most of the bank's household names resolve to a kind (the rest are fixtures and decor
    # that bddl does not model: "skylight", "doorbell").
    assert kind_coverage(bank) >= 0.75
    assert kind_of("trash can") == kind_of("dustbin")  # a word-bank name and an HM3D label


def test_tables_state_their_provenance():
    import json
    from importlib import resources

    raw = json.loads((resources.files("ashita.text") / kinds.KINDS_RESOURCE).read_text())
    assert raw["format"] == "ashita.kinds/1"
    assert "bddl 3.6.0" in raw["about"] and "MIT" in raw["licence"]


def test_a_light_is_a_lamp():
    from ashita.text.kinds import same_kind

    assert same_kind("light", "lamp") and same_kind("ceiling light", "ceiling lamp")
    assert not same_kind("light switch", "lamp")
