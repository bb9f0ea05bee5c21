"""The published-style task check (`benchmarks/published_tasks.py`): its texts are no benchmark
text, its scoring on hand-made inputs, a few cases end to end; and the reasoner's rules found with
it (room names that only say which object, stems alike but words not)."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from ashita.backends.llm.knowledge import load_knowledge
from ashita.backends.llm.offline import OfflineReasoner
from suite_texts import benchmark_texts

_SPEC = importlib.util.spec_from_file_location(
    "published_tasks", Path(__file__).parents[1] / "benchmarks" / "published_tasks.py"
)
published = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(published)


def _normal(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9]+", text.lower()))


@pytest.fixture(scope="module")
def reasoner():
    return OfflineReasoner()


def test_published_style_tasks_are_no_benchmark_text():
    bench = {_normal(text) for text in benchmark_texts()}  # the reported and the dev suite
    cases = (*published.DEV, *published.HELD_APART)
    assert len(published.DEV) == len(published.HELD_APART) == 32 and len(bench) > 100
    texts = [_normal(text) for text, *_ in cases]
    assert len(set(texts)) == len(texts)
    assert [t for t in texts if t in bench] == []
    # Nine are knowledge texts word for word (activity names, aliases or steps: "take a shower",
    # "load the dishwasher", ...): for those the check measures lookup and what is built on it.
    known = {_normal(t) for t in load_knowledge().all_texts()}
    assert sum(t in known for t in texts) == 9


def test_every_needed_and_allowed_name_is_a_word_bank_name_or_a_kind():
    from ashita.hierarchy.wordbank import load_wordbank
    from ashita.text.kinds import kind_of

    bank = {n.lower() for n in load_wordbank()}
    for text, need, may in (*published.DEV, *published.HELD_APART):
        names = [n for group in need for n in group.split("|")] + list(may)
        assert need, text
        assert [n for n in names if n not in bank and kind_of(n) is None] == [], text


def test_is_named_takes_the_name_its_kind_and_kinds_of_it():
    assert published.is_named("cup", "cup")
    assert published.is_named("coffee mug", "cup")  # same kind
    assert published.is_named("table lamp", "lamp")  # a kind of it
    assert published.is_named("bin", "trash can")
    assert not published.is_named("lamp", "table lamp") or published.is_named("lamp", "lamp")
    assert not published.is_named("sofa", "bed")
    assert not published.is_named("zzz thing", "cup")


def test_score_case_counts_groups_steps_and_exact():
    need, may = ("sink", "towel bar|towel rack"), ("soap",)
    row = published.score_case(["sink", "towel rack", "soap"], need, may)
    assert row == {"needed": 2, "covered": 2, "steps": 3, "right": 3, "exact": 1}
    row = published.score_case(["sink", "bed", "sink"], need, may)
    assert row == {"needed": 2, "covered": 1, "steps": 3, "right": 2, "exact": 0}
    assert published.score_case([], need, may)["exact"] == 0  # nothing done is not exact
    total = published.summary(
        [
            {"needed": 2, "covered": 2, "steps": 3, "right": 3, "exact": 1},
            {"needed": 2, "covered": 1, "steps": 1, "right": 0, "exact": 0},
        ]
    )
    assert total == {"need_recall": 0.75, "step_precision": 0.75, "exact": 0.5, "pairs": 2.0}
    assert published.summary([])["pairs"] == 0.0


def test_holds_needs_one_name_of_every_group():
    scene = ("bathtub", "towel", "sink")
    assert published.holds(scene, ("bathtub", "towel bar|towel"))
    assert not published.holds(scene, ("bathtub", "shower"))
    assert published.holds(scene, ())


def test_houses_are_picked_deterministically(tmp_path):
    for k in range(10):
        objects = {str(j): [j, "chair"] for j in range(3 + 2 * k)}
        (tmp_path / f"{k:05d}-house.json").write_text(json.dumps(objects))
    picked = [p.name for p in published.pick_houses(tmp_path, count=3, min_objects=10)]
    # houses 4..9 have at least 10 objects; every second of those six
    assert picked == ["00004-house.json", "00006-house.json", "00008-house.json"]
    assert published.pick_houses(tmp_path, count=3, min_objects=1000) == []
    assert published.read_inventory(tmp_path / "00000-house.json") == ["chair"] * 3


def test_a_few_cases_end_to_end(tmp_path):
    from ashita.backends.llm import make_llm

    house = ["bathtub", "towel", "sink", "mirror", "toilet", "tap", "soap", "bed", "pillow"]
    objects = {str(j): [j, label] for j, label in enumerate(house * 20)}
    (tmp_path / "00001-bath.json").write_text(json.dumps(objects))
    scenes = published.build_scenes(tmp_path, count=1)
    assert list(scenes) == ["00001-bath"]
    names = scenes["00001-bath"]
    assert "bathtub" in names and "bed" in names
    cases = [c for c in published.DEV if c[0] in ("take a relaxing bath", "clean the bathroom mirror",
                                                  "get ready to watch a movie on the couch")]  # fmt: skip
    result, unheld = published.evaluate(cases, scenes, make_llm("offline"))
    assert unheld == 1  # no tv or couch in this house
    assert result["pairs"] == 2.0
    assert result["need_recall"] == 1.0  # the bathtub, the mirror
    assert 0.0 < result["step_precision"] <= 1.0


def test_the_check_runs_on_real_houses_when_present():
    folder = published.find_inventories()
    if folder is None:
        pytest.skip("HM3D inventories not found (set ASHITA_HM3D_INVENTORIES to their folder)")
    scenes = published.build_scenes(folder, count=2)
    assert len(scenes) == 2 and all(len(n) > 20 for n in scenes.values())
    from ashita.backends.llm import make_llm

    result, _ = published.evaluate(published.DEV[:3], scenes, make_llm("offline"))
    assert result["pairs"] >= 2 and result["need_recall"] > 0.5


# --- rules of the reasoner found with this check ---------------------------------------------


def test_a_room_name_that_only_says_which_object_does_not_draw_the_rooms_activity(reasoner):
    strip = reasoner.without_room_modifiers
    assert strip("clean the bathroom mirror") == "clean the mirror"
    assert strip("vacuum the living room rug") == "vacuum the rug"
    assert strip("turn on the bedroom light") == "turn on the light"
    # the room itself, or no object after it: unchanged; nor a known item's own name
    assert strip("clean the bathroom") == "clean the bathroom"
    assert strip("clean the kitchen thoroughly") == "clean the kitchen thoroughly"
    assert strip("wipe the kitchen counter") == "wipe the kitchen counter"
    scene = ["mirror", "toilet", "sink", "bathtub", "towel", "trash can", "shower"]
    targets = [s["items"][0] for s in reasoner.initial_steps("clean the bathroom mirror", scene)]
    assert "mirror" in targets and "toilet" not in targets  # not the whole bathroom's cleaning


def test_stems_alike_but_words_not_name_no_object(reasoner):
    from ashita.backends.llm.offline import _says, _says_words

    assert _says("towels", "towel") and _says("potatoes", "potato") and _says("dishes", "dish")
    assert not _says("clothes", "cloth") and not _says("glasses", "glass")
    assert not _says("bedding", "bed")
    assert _says_words(["a", "glass", "of", "water"], "glass")
    assert not _says_words(["a", "glass", "of", "water"], "glasses")
    # "clean clothes" is no "clean cloth"
    assert "cloth" not in reasoner.mentioned_items("put away the clean clothes in the wardrobe")
    scene = ["glass", "glasses", "faucet", "sink", "refrigerator"]
    targets = [s["items"][0] for s in reasoner.initial_steps("pour a glass of water", scene)]
    assert "glass" in targets and "glasses" not in targets


def test_daylight_is_no_lamp(reasoner):
    assert reasoner.acted_on_items("open the curtains to let in the morning light") == ["curtain"]
    assert reasoner.acted_on_items("open the blinds to let some light in") == ["blinds"]
    assert reasoner.acted_on_items("put a fresh light bulb in the lamp") == ["light bulb", "lamp"]
    scene = ["curtain", "window", "lamp", "bed", "pillow", "nightstand"]
    task = "open the curtains to let in the morning light"
    assert [s["items"][0] for s in reasoner.initial_steps(task, scene)] == ["curtain"]


def test_of_the_matching_activities_those_acting_on_the_named_objects_are_taken(reasoner):
    scene = ["toy", "basket", "bed", "wardrobe", "pillow", "blanket", "book", "shelf", "couch"]
    task = "tidy up the kids' toys"
    ranked = [name for name, score in reasoner.retrieve(task, 2)]
    assert "tidy the bedroom" in ranked  # matches the words, acts on no toy
    steps = reasoner.initial_steps(task, scene)
    assert steps[0]["items"][0] == "toy"
    assert {s["activity"] for s in steps} <= {"tidy the living room", ""}
    assert "bed" not in [s["items"][0] for s in steps]


def test_everyday_names_of_real_houses_have_kinds():
    from ashita.text.kinds import is_a, same_kind

    # HM3D houses name them so; each is a kind bddl's tables know under another name
    assert same_kind("washbasin", "sink") and same_kind("phone", "telephone")
    assert same_kind("vacuum cleaner", "vacuum") and same_kind("stovetop", "stove")
    assert same_kind("kitchen island", "counter") and same_kind("photo", "picture")
    assert is_a("mobile phone", "phone")  # the alias named a kind the tables lack ("cellphone")
    assert not same_kind("glasses", "glass")  # eyeglasses, not drinking glasses


def test_a_compound_of_another_kind_is_not_its_head_nouns_item(reasoner):
    from ashita.backends.llm.offline import _other_kind
    from ashita.text.kinds import is_a

    assert not is_a("flower pot", "pot")  # a plant pot, not a cooking pot
    assert _other_kind("flower pot", "pot") and not _other_kind("coffee table", "table")
    assert reasoner.resolve_item("flower pot") != reasoner.resolve_item("pot")
    assert reasoner.resolve_item("bathroom counter") == "kitchen counter"  # no kind of its own
    scene = ["coffee machine", "cup", "flower pot", "sink", "refrigerator"]
    steps = reasoner.initial_steps("brew a pot of coffee", scene)
    assert "flower pot" not in [s["items"][0] for s in steps]
