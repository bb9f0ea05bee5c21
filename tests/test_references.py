"""Reference expressions (issue 13): the rule-based parse of step texts, the LLM parse, back-references."""

from __future__ import annotations

import json

import pytest

from ashita.data import Item, Subtask, Task, TaskHierarchy
from ashita.hierarchy.references import (
    Relation,
    antecedents,
    bind_back_references,
    llm_parses,
    parse_reference,
    parse_with_llm,
    reference_from_json,
    step_parse,
)

CASES = [
    # text, head, relations, pronoun, other, superlative, revisit, carried
    (
        "go to the chair next to the window",
        "chair",
        [("near", ("window",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "walk over to the lamp between the bed and the wardrobe",
        "lamp",
        [("between", ("bed", "wardrobe"))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "find the shelf with the books",
        "shelf",
        [("with", ("book",))],
        None,
        False,
        None,
        False,
        None,
    ),
    ("pick up the mug on this shelf", "mug", [("on", ("shelf",))], None, False, None, False, None),
    ("go to the other sink", "sink", [], None, True, None, False, None),
    ("use another towel", "towel", [], None, True, None, False, None),
    ("find the closest trash can", "trash can", [], None, False, "nearest", False, None),
    ("walk to the farthest chair", "chair", [], None, False, "farthest", False, None),
    ("bring it back to the counter", "counter", [], None, False, None, True, "it"),
    ("go back to the desk", "desk", [], None, False, None, True, None),
    ("check the desk again", "desk", [], None, False, None, True, None),
    (
        "put it in the sink by the window",
        "sink",
        [("near", ("window",))],
        None,
        False,
        None,
        False,
        "it",
    ),
    ("pick it up", None, [], "it", False, None, False, None),
    ("stay there for a moment", None, [], "there", False, None, False, None),
    ("fill the kettle and switch it on", "kettle", [], None, False, None, False, None),
    ("throw the used tissue in the bin", "bin", [], None, False, None, False, "tissue"),
    (
        "take a mug down from the cupboard",
        "mug",
        [("in", ("cupboard",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "lay the bath mat on the floor",
        "bath mat",
        [("on", ("floor",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "head to the lamp to the left of the bed",
        "lamp",
        [("left_of", ("bed",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "look at the chair in front of the tv",
        "chair",
        [("in_front_of", ("tv",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "look at the plant behind the couch",
        "plant",
        [("behind", ("couch",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "find the rug under the table",
        "rug",
        [("under", ("table",))],
        None,
        False,
        None,
        False,
        None,
    ),
    (
        "check the clock above the desk",
        "clock",
        [("above", ("desk",))],
        None,
        False,
        None,
        False,
        None,
    ),
]


@pytest.mark.parametrize("text,head,relations,pronoun,other,superlative,revisit,carried", CASES)
def test_rule_parse(text, head, relations, pronoun, other, superlative, revisit, carried):
    ref = parse_reference(text)
    assert ref.head == head
    assert [(r.kind, r.landmarks) for r in ref.relations] == relations
    assert ref.pronoun == pronoun
    assert ref.other is other
    assert ref.superlative == superlative
    assert ref.revisit is revisit
    assert ref.carried == carried


def test_colours_and_materials_are_kept_as_text():
    ref = parse_reference("take the red mug on the wooden table")
    assert ref.head == "mug" and ref.attributes == ("red",)
    assert ref.relations == (Relation("on", ("table",)),)


def test_relational_flag():
    assert not parse_reference("go to the sink").relational
    assert parse_reference("go to the sink by the window").relational
    assert parse_reference("pick it up").relational


def test_pronoun_with_a_landmark_is_not_a_bare_back_reference():
    ref = parse_reference("boil it on the stove")
    assert ref.back_reference and not ref.bare_back_reference


def test_antecedents_follow_chains_of_pronouns():
    refs = [
        parse_reference(t)
        for t in ("go to the desk", "wipe it down", "dust it off", "find the lamp")
    ]
    assert antecedents(refs) == [None, 0, 0, None]


def test_bind_back_references_gives_the_antecedent_item():
    h = TaskHierarchy(
        tasks=(
            Task(
                "t",
                "tidy up",
                (
                    Subtask("t.s0", "go to the desk", (Item("t.s0.i0", "desk"),)),
                    Subtask("t.s1", "wipe it down", (Item("t.s1.i0", "towel"),)),
                    Subtask("t.s2", "boil it on the stove", (Item("t.s2.i0", "stove"),)),
                ),
            ),
        )
    )
    out = bind_back_references(h)
    names = [s.items[0].name for s in out.tasks[0].subtasks]
    assert names == ["desk", "desk", "stove"]


class _FakeLLM:
    spec = "fake"

    def __init__(self, answer: str):
        self.reply = answer
        self.prompts: list[str] = []

    def answer(self, query) -> str:
        self.prompts.append(query.prompt)
        return self.reply


def test_llm_parse_is_used_when_valid_and_rules_otherwise():
    good = {"head": "lamp", "relations": [{"kind": "on", "landmarks": ["nightstands"]}]}
    llm = _FakeLLM(json.dumps(good))
    ref = parse_with_llm("the lamp that sits on the nightstand", llm)
    assert ref.head == "lamp" and ref.relations == (Relation("on", ("nightstand",)),)
    assert "the lamp that sits on the nightstand" in llm.prompts[0]
    bad = _FakeLLM('{"head": "lamp", "relations": [{"kind": "levitating", "landmarks": ["x"]}]}')
    text = "go to the lamp by the bed"
    assert parse_with_llm(text, bad) == parse_reference(text)
    assert parse_with_llm("go to the sink", _FakeLLM("not json")).head == "sink"


def test_offline_reasoner_falls_back_to_the_rules():
    from ashita.backends.llm import make_llm

    llm = make_llm("offline")
    text = "walk over to the lamp between the bed and the wardrobe"
    assert parse_with_llm(text, llm) == parse_reference(text)


def test_llm_parses_are_used_by_step_parse_inside_the_block():
    h = TaskHierarchy(tasks=(Task("t", "x", (Subtask("t.s0", "go to the odd thing"),)),))
    llm = _FakeLLM(json.dumps({"head": "lamp", "relations": []}))
    with llm_parses(h, llm):
        assert step_parse("go to the odd thing").head == "lamp"
    assert step_parse("go to the odd thing").head != "lamp"


@pytest.mark.parametrize(
    "answer",
    [
        [],
        {"head": 3},
        {"head": "x", "superlative": "biggest"},
        {"head": None, "pronoun": "xyz"},
        {"head": "x", "relations": [{"kind": "on", "landmarks": []}]},
        {"head": "x", "attributes": [1]},
    ],
)
def test_malformed_llm_answers_are_rejected(answer):
    assert reference_from_json(answer, "t") is None
