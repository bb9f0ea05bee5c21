"""The one text vocabulary (`ashita.text.vocab`): normal forms, singular, stem, structure words."""

from __future__ import annotations

import pytest

from ashita.eval.hm3d_vocab import STRUCTURAL_LABELS
from ashita.text import vocab


@pytest.mark.parametrize(
    ("text", "name", "words"),
    [
        ("Kitchen_Sink ", "kitchen sink", "kitchen sink"),
        ("  coffee   TABLE", "coffee table", "coffee table"),
        ("coffee-table!", "coffee-table!", "coffee table"),
        ("tv_stand 2", "tv stand 2", "tv stand 2"),
    ],
)
def test_normal_forms(text, name, words):
    assert vocab.normalise_name(text) == name
    assert vocab.normalise_words(text) == words
    assert vocab.normalise_name(name) == name  # idempotent


@pytest.mark.parametrize(
    ("word", "singular"),
    [
        ("cups", "cup"),
        ("knives", "knife"),
        ("shelves", "shelf"),
        ("batteries", "battery"),
        ("dishes", "dish"),
        ("glasses", "glasses"),
        ("bus", "bus"),
        ("glass", "glass"),
        ("tv", "tv"),
    ],
)
def test_singular(word, singular):
    assert vocab.singular(word) == singular


def test_match_key_makes_only_the_last_word_singular():
    assert vocab.match_key("Stack_of_Papers") == "stack of paper"
    assert vocab.match_key("glasses case") == "glasses case"


@pytest.mark.parametrize(
    ("word", "stem"),
    [("setting", "set"), ("set", "set"), ("dishes", "dish"), ("plates", "plat"), ("plate", "plat")],
)
def test_stem_maps_inflections_together(word, stem):
    assert vocab.stem(word) == stem


def test_content_words_drop_stop_words_and_stem():
    assert vocab.content_words("Set the table for dinner") == frozenset({"set", "tabl", "dinner"})
    assert vocab.content_words("the a of") == frozenset()


def test_structure_words_are_one_list():
    assert vocab.is_structure("Wall") and vocab.is_structure("door")
    assert not vocab.is_structure("cup")
    # the benchmark's HM3D structural labels extend the runtime list, never disagree with it
    assert vocab.STRUCTURE_WORDS <= STRUCTURAL_LABELS
