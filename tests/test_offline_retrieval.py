"""Matching a task to knowledge: retrieval on held-apart phrasings, merging, scene-aware steps,
decomposition when nothing fits, and roles in the initial-hierarchy answer."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from ashita.backends.llm.knowledge import load_knowledge
from ashita.backends.llm.offline import OfflineReasoner
from ashita.backends.llm.questions import build_query, initial_hierarchy
from ashita.eval.cases import SuiteConfig, build_suite
from ashita.eval.world import Setting
from suite_texts import benchmark_texts

_SPEC = importlib.util.spec_from_file_location(
    "offline_retrieval", Path(__file__).parents[1] / "benchmarks" / "offline_retrieval.py"
)
retrieval = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(retrieval)


_SPEC_INSTR = importlib.util.spec_from_file_location(
    "offline_instructions", Path(__file__).parents[1] / "benchmarks" / "offline_instructions.py"
)
instructions = importlib.util.module_from_spec(_SPEC_INSTR)
_SPEC_INSTR.loader.exec_module(instructions)


@pytest.fixture(scope="module")
def reasoner():
    return OfflineReasoner()


def _normal(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9]+", text.lower()))


def test_held_apart_phrasings_are_neither_knowledge_nor_benchmark():
    known = {_normal(t) for t in load_knowledge().all_texts()}
    config = SuiteConfig(settings=(Setting.GT,))
    bench = {_normal(t.text) for case in build_suite(quick=True, config=config) for t in case.tasks}
    for text, _ in retrieval.PHRASINGS:
        assert _normal(text) not in known and _normal(text) not in bench, text


def test_explicit_instructions_are_no_benchmark_text():
    bench = {_normal(text) for text in benchmark_texts()}  # the reported and the dev suite
    cases = (*instructions.INSTRUCTIONS, *instructions.HELD_APART)
    assert len(cases) == 45 and len(bench) > 100
    assert [text for text, *_ in cases if _normal(text) in bench] == []
    # The module says which of them the knowledge holds word for word: nine.
    known = {_normal(t) for t in load_knowledge().all_texts()}
    assert sum(_normal(text) in known for text, *_ in cases) == 9, "update the module docstring"


def test_retrieval_on_held_apart_phrasings(reasoner):
    top1, top3, misses = retrieval.hit_rates(reasoner)
    # Measured: top-1 85.0 %, top-3 97.5 % (40 phrasings, merged knowledge, WordLlama).
    assert top1 >= 0.8 and top3 >= 0.95, "\n".join(misses)


def test_scene_names_and_absent_targets(reasoner):
    scene = ["cup", "coffee machine", "refrigerator", "kitchen counter", "sink"]
    steps = reasoner.initial_steps("make a coffee", scene)
    targets = [s["items"][0] for s in steps]
    assert targets and set(targets) <= set(scene)  # only what the scene holds is acted on
    assert all(i in scene for s in steps for i in s["items"])
    assert "coffee machine" in targets
    # Without a scene the knowledge's own names stand.
    assert reasoner.initial_steps("make a coffee")[0]["items"]


def test_a_scene_name_of_the_kind_itself_before_a_sibling(reasoner):
    # "bedside lamp" is known by its head noun only: the scene's plain "lamp" stands for it, not
    # the "ceiling lamp" listed first (a sibling); with no plain one, no sibling stands in.
    scene = ["ceiling lamp", "lamp", "bath mat", "toothbrush", "coffee table"]
    assert reasoner.scene_name("bedside lamp", scene) == "lamp"
    assert reasoner.scene_name("desk lamp", scene) == "lamp"
    assert reasoner.scene_name("bedside lamp", ["ceiling lamp"]) is None
    assert reasoner.scene_name("toilet brush", scene) is None
    assert reasoner.scene_name("exercise mat", scene) is None
    # A kind the tables know by its whole name still takes a kind of it.
    assert reasoner.scene_name("table", scene) == "coffee table"
    assert reasoner.scene_name("mug", ["cup"]) == "cup"


def test_a_part_the_map_lacks_is_acted_on_through_its_whole(reasoner):
    # "turn on the tap at the sink": a map without a tap holds it in the sink's object.
    scene = ["sink", "soap", "towel"]
    targets = [s["items"][0] for s in reasoner.initial_steps("wash your hands", scene)]
    assert targets[0] == "sink" and "tap" not in targets
    # A map that shows the tap acts on the tap itself.
    with_tap = [s["items"][0] for s in reasoner.initial_steps("wash your hands", [*scene, "tap"])]
    assert with_tap[0] == "tap"


def test_a_clause_that_names_an_activity_fits_whatever_the_other_clause(reasoner):
    from ashita.backends.llm.offline import OfflineConfig, _clauses

    task = "prepare a cup of coffee and bring it to the living room"
    assert _clauses(task) == ["prepare a cup of coffee", "bring it to the living room"]
    assert _clauses("lock up and switch every light off") == []  # "lock up": one content word
    assert _clauses("make a coffee") == []
    scene = ["cup", "coffee machine", "couch", "coffee table", "refrigerator", "sink", "tv"]
    steps = reasoner.initial_steps(task, scene)
    assert {s["activity"] for s in steps} == {"make coffee"}
    assert [s["items"][0] for s in steps] == ["coffee machine", "cup"]
    # Without the rule the extra clause dilutes the match below `fit_threshold`: the coffee
    # machine is left out.
    whole = OfflineReasoner(config=OfflineConfig(clause_match=False))
    assert whole.retrieve(task, 1)[0][1] < whole.config.fit_threshold
    assert reasoner.retrieve(task, 1)[0][1] >= reasoner.config.fit_threshold
    assert "coffee machine" not in [s["items"][0] for s in whole.initial_steps(task, scene)]


def test_decomposition_when_nothing_fits(reasoner):
    task = "use the computer to answer some emails"
    assert max(s for _, s in reasoner.retrieve(task)) < reasoner.config.fit_threshold
    scene = ["laptop", "desk", "office chair", "plant", "bed"]
    steps = reasoner.initial_steps(task, scene)
    targets = [s["items"][0] for s in steps]
    assert "laptop" in targets  # "computer" names the laptop's kind
    assert "bed" not in targets and "plant" not in targets


def test_initial_hierarchy_answers_carry_roles(reasoner):
    steps = initial_hierarchy(reasoner, "clean the bathroom")
    assert steps and all(len(s["roles"]) == len(s["items"]) for s in steps)
    assert all(s["roles"][0] == "target" and s["roles"].count("target") == 1 for s in steps)
    query = build_query(
        "initial_hierarchy",
        {"task": "feed the cat", "example": {"task": "x"}, "scene_objects": ["bowl", "sink"]},
    )
    assert "The scene holds these objects: bowl, sink" in query.prompt
    plain = build_query("initial_hierarchy", {"task": "feed the cat", "example": {"task": "x"}})
    assert "scene holds" not in plain.prompt


def test_room_adjuncts_do_not_decide_the_activity(reasoner):
    from ashita.text.vocab import strip_location

    assert strip_location("do the evening routine for my teeth in the guest bathroom") == (
        "do the evening routine for my teeth"
    )
    # A room that is what the task acts on stays; so does a text that is only a room.
    assert strip_location("give the bathroom a good scrub") == "give the bathroom a good scrub"
    assert strip_location("in the kitchen") == "in the kitchen"
    here = reasoner.retrieve("clean my teeth in the main bathroom", 1)[0][0]
    assert here == reasoner.retrieve("clean my teeth", 1)[0][0] == "brush teeth"


def test_kinds_named_in_a_task_take_the_longest_name():
    from ashita.backends.llm.offline import _kinds_in
    from ashita.text.kinds import exact_kind_of

    assert exact_kind_of("set") is not None  # a kind of its own in bddl's tables
    # "set up" is no television set, "watch the match" no wristwatch.
    assert not _kinds_in("set up the room to watch the match") & {
        exact_kind_of("set"),
        exact_kind_of("watch"),
        exact_kind_of("match"),
    }
    assert exact_kind_of("sofa") in _kinds_in("make room on the sofa")


def test_a_named_object_does_not_name_its_whole_kind(reasoner):
    scene = ["dining table", "coffee table", "desk", "plate", "napkin", "sofa"]
    steps = reasoner.decompose("arrange the dining table", scene)
    named = [s["items"][0] for s in steps if s["relevance"] >= 1.0]
    assert named == ["dining table"]


def test_a_step_on_an_object_already_acted_on_acts_on_its_next_item(reasoner):
    scene = ["toothbrush", "toothpaste", "sink", "towel", "mirror"]
    targets = [s["items"][0] for s in reasoner.initial_steps("clean my teeth", scene)]
    # brush teeth: toothpaste on the toothbrush, brush at the sink (the toothbrush again).
    assert targets[:2] == ["toothbrush", "sink"]
    assert len(targets) == len(set(targets))


def test_a_weak_match_joins_when_the_tasks_object_agrees(reasoner):
    scene = ["toothbrush", "toothpaste", "sink", "towel", "mirror", "toilet", "shower"]
    task = "do the evening routine for my teeth"
    best, score = reasoner.retrieve(task, 1)[0]
    assert best == "brush teeth" and score < reasoner.config.fit_threshold
    targets = [s["items"][0] for s in reasoner.initial_steps(task, scene)]
    assert "toothbrush" in targets and "sink" in targets  # the activity's steps, not one object
    # Without agreement (threshold above every match) only the decomposition's object is left.
    from dataclasses import replace

    strict = OfflineReasoner(config=replace(reasoner.config, agree_threshold=1.0))
    assert [s["items"][0] for s in strict.initial_steps(task, scene)] == ["toothbrush"]


def test_an_object_the_task_names_and_the_scene_lacks_stays_named(reasoner):
    # No computer in the scene: no look-alike (a screen, a tv) stands in for it.
    scene = ["tv", "screen", "sofa", "coffee table", "lamp", "chair", "picture"]
    steps = reasoner.initial_steps("do some work on the computer", scene)
    assert [s["items"] for s in steps] == [["computer"]]
    # With a laptop (a kind of computer) the scene's object is used.
    steps = reasoner.initial_steps("do some work on the computer", [*scene, "laptop"])
    assert "computer" not in {i for s in steps for i in s["items"]}
    assert "laptop" in {s["items"][0] for s in steps}
    # "watch" in "watch a movie" names no wristwatch.
    assert "watch" not in reasoner.mentioned_items("watch a movie on the couch")


def test_switching_a_light_names_the_lamp_not_a_switch(reasoner):
    def items(step):
        query = type(
            "Q", (), {"name": "items_for_subtask", "fields": {"task": "", "subtask": step}}
        )
        return json.loads(reasoner.answer(query()))["items"]

    assert items("switch on the bathroom light") == ["lamp"]
    assert items("turn off the light in the hall") == ["lamp"]
    assert items("flip the light switch") == ["light switch"]  # the switch itself, when named
    assert "lamp" in items("put the lamp on the desk")


def test_a_verb_that_names_an_object_is_a_verb_before_its_object(reasoner):
    # "switch" before a determiner, quantifier, pronoun or particle is the act, not a switch to find
    # (which the scene may lack, and which then made an ungrounded step).
    assert reasoner.acted_on_items("lock up and switch every light off for the night") == []
    assert reasoner.acted_on_items("switch everything off before we leave") == []
    assert reasoner.acted_on_items("switch the lamp on") == ["lamp"]
    assert reasoner.acted_on_items("dress the bed with clean sheets") == ["bed", "bed sheet"]
    # Named as a thing it stays one: a verb opens its clause, a noun follows a determiner or a
    # modifier (then "on", "that", ... start a phrase of its own).
    assert reasoner.acted_on_items("press the switch by the door") == ["switch"]
    assert reasoner.acted_on_items("flip the light switch") == ["light switch"]
    assert reasoner.acted_on_items("press the switch on the wall") == ["switch"]
    assert reasoner.acted_on_items("hang the dress on the hanger") == ["dress", "hanger"]
    assert reasoner.mentioned_items("flip the switch that turns on the fan") == ["switch", "fan"]
    from ashita.backends.llm.offline import _kinds_in
    from ashita.text.kinds import exact_kind_of

    assert exact_kind_of("switch") in _kinds_in("flip the light switch off")


def test_words_that_only_pick_a_room_do_not_match_tasks():
    from ashita.backends.llm.offline import _match_words

    assert _match_words("tidy the guest room") == _match_words("tidy")
    assert _match_words("clean the main bathroom") == _match_words("clean the bathroom")
    assert "bathroom" in " ".join(_match_words("clean the bathroom"))  # a room name stays


def test_objects_that_serve_the_activity_get_their_own_steps(reasoner):
    from dataclasses import replace

    scene = ["plate", "dining table", "sink", "trash can", "dishwasher", "sofa"]
    targets = [s["items"][0] for s in reasoner.initial_steps("clear the table", scene)]
    # The knowledge lists the dishwasher as serving "clear the table" (relevance 0.6) without a
    # step of that activity on it; the sofa serves nothing there.
    assert "dishwasher" in targets and "sofa" not in targets
    off = OfflineReasoner(config=replace(reasoner.config, relevance_step=1.0))
    assert "dishwasher" not in [s["items"][0] for s in off.initial_steps("clear the table", scene)]


def test_switching_particles_tell_on_from_off(reasoner):
    from ashita.backends.llm.offline import _match_words

    assert _match_words("turn on the light") != _match_words("turn off the lights")
    assert _match_words("switch the lamp off") == _match_words("switch off the lamp")
    names = [a.name for a in reasoner.knowledge.activities]
    leave = names.index("leave the house")  # one of its steps: "turn off the lights"
    on = reasoner.activity_scores("turn on the light")[leave]
    off = reasoner.activity_scores("turn off the light")[leave]
    assert off - on > 0.1 and on < reasoner.config.fit_threshold


def test_only_a_switching_verb_has_a_particle():
    from ashita.backends.llm.offline import _match_words

    def particles(text):
        return sorted(w for w in _match_words(text) if w.startswith("~"))

    assert particles("switched the lamp off") == ["~off"]
    assert particles("she turns on the tv") == ["~on"]
    # words that merely begin like a switching verb have no particle
    assert particles("put the turnips on the plate") == []
    assert particles("set the powerful fan down") == []


def test_a_general_kind_word_names_one_object(reasoner):
    scene = ["dining table", "coffee table", "desk", "kitchen counter", "apple", "bed"]
    steps = reasoner.decompose("put a chilled apple on the table", scene)
    named = sorted(s["items"][0] for s in steps if s["relevance"] >= 1.0)
    assert "apple" in named and len(named) == 2  # the apple and one table, not every table
    assert set(named) - {"apple"} <= {"dining table", "coffee table", "desk", "kitchen counter"}


def test_an_object_named_by_the_tasks_words_is_not_every_object_resolving_to_it(reasoner):
    # "bathroom counter" resolves to the known item "kitchen counter" (head noun "counter")
    assert reasoner.resolve_item("bathroom counter") == reasoner.resolve_item("kitchen counter")
    scene = ["kitchen counter", "bathroom counter", "sink", "sponge", "stove", "mirror"]
    steps = reasoner.decompose("wipe the kitchen counter", scene)
    named = [s["items"][0] for s in steps if s["relevance"] >= 1.0]  # the task names them
    assert named == ["kitchen counter"]
    steps = reasoner.initial_steps("wipe the kitchen counter", scene)
    assert [s["items"][0] for s in steps] == ["kitchen counter"]
    # without the scene's object of that very name, the one resolving to it still stands in
    other = reasoner.decompose("wipe the kitchen counter", scene[1:])
    assert [s["items"][0] for s in other if s["relevance"] >= 1.0] == ["bathroom counter"]


def test_a_named_object_the_scene_lacks_is_reported_beside_a_fitting_activity(reasoner):
    scene = ["microwave", "refrigerator", "plate", "kitchen counter", "sink", "kettle", "mug"]
    task = "heat a potato in the microwave"
    assert max(s for _, s in reasoner.retrieve(task)) >= reasoner.config.fit_threshold
    items = [s["items"][0] for s in reasoner.initial_steps(task, scene)]
    assert "microwave" in items and "potato" in items  # the potato, absent, keeps its name
    # What a chosen activity uses only beside its targets is no object to fetch: the tea.
    tea = reasoner.initial_steps("make a pot of tea with the kettle", scene)
    assert "tea" not in [s["items"][0] for s in tea]


def test_no_activity_agrees_with_a_stand_in_for_a_named_absent_object(reasoner):
    scene = ["book", "bookshelf", "couch", "pillow", "blanket", "coffee table", "remote control"]
    task = "pick up the phone"
    assert max(s for _, s in reasoner.retrieve(task)) < reasoner.config.fit_threshold
    steps = reasoner.initial_steps(task, scene)
    assert [s["items"][0] for s in steps] == ["phone"]  # absent, named; no tidying steps


def test_a_task_that_is_one_known_step_gets_that_step(reasoner):
    scene = ["curtain", "bed", "pillow", "blanket", "toothbrush", "sink", "ceiling lamp", "lamp"]
    steps = reasoner.initial_steps("close the curtains", scene)
    assert [s["items"][0] for s in steps] == ["curtain"]  # not the whole bedtime routine
    from dataclasses import replace

    whole = OfflineReasoner(config=replace(reasoner.config, step_match_is_step=False))
    assert len(whole.initial_steps("close the curtains", scene)) > 1


def test_one_step_tasks_do_not_depend_on_the_subtask_discount(reasoner):
    import warnings
    from dataclasses import replace

    # "the step's own match, before `subtask_to_activity`": also when that discount is 0 (the
    # activity then matches by its names alone), with no division by it
    scene = ["kitchen counter", "sink", "stove", "sponge", "refrigerator", "trash can"]
    for discount in (0.0, reasoner.config.subtask_to_activity):
        r = OfflineReasoner(config=replace(reasoner.config, subtask_to_activity=discount))
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            steps = r.initial_steps("wipe the kitchen counter", scene)
        assert [s["items"][0] for s in steps] == ["kitchen counter"], discount


def test_named_objects_suffice_for_an_explicit_instruction(reasoner):
    scene = ["cup", "coffee machine", "washing machine", "sink", "kitchen counter", "bed"]
    targets = [
        s["items"][0]
        for s in reasoner.initial_steps("put a clean mug in the coffee machine", scene)
    ]
    assert "coffee machine" in targets and "cup" in targets
    assert "washing machine" not in targets and "bed" not in targets
    # Nor do a further, weaker activity's steps join it (breakfast's fridge and plates).
    scene = [*scene, "refrigerator", "plate", "toaster"]
    targets = [
        s["items"][0]
        for s in reasoner.initial_steps("put a clean mug in the coffee machine", scene)
    ]
    assert set(targets) == {"coffee machine", "cup"}


def test_explicit_steps_keep_step_scores_beside_weighted_activity_names(reasoner):
    # The step/activity decision of score_items compares like with like (plain word overlap): the
    # weighted names' match must not make a whole activity's items required for one step.
    from ashita.backends.llm.offline import REQUIRED

    scores = reasoner.score_items_for(["bowl", "microwave", "plate", "refrigerator"],
                                      "put the bowl in the microwave")  # fmt: skip
    assert scores["bowl"] >= REQUIRED - 1e-9 and scores["microwave"] >= REQUIRED - 1e-9
    assert scores["plate"] < 0.8 and scores["refrigerator"] < 0.8


def test_rare_words_weigh_more_in_a_match_with_activity_names():
    from ashita.backends.llm.offline import OfflineConfig, _weighted_dice

    a, b = frozenset({"film", "get"}), frozenset({"get", "ready"})
    weight = {"film": 3.0, "get": 0.5, "ready": 0.5}
    assert _weighted_dice(a, [a, b, frozenset()], weight).tolist() == pytest.approx([1, 1 / 4.5, 0])
    # A query word no activity uses weighs nothing: no evidence either way.
    assert _weighted_dice(frozenset({"zyx"}), [a], weight).tolist() == [0.0]
    assert _weighted_dice(a | {"zyx"}, [a], weight).tolist() == [1.0]
    # "prepare the lounge for a film": the film decides (IDF), not the room word the living-room
    # tidying shares with it by its synonyms.
    task = "prepare the lounge for a film"
    assert OfflineReasoner().retrieve(task, 1)[0][0] == "watch TV"
    plain = OfflineReasoner(config=OfflineConfig(idf_overlap=False))
    assert plain.retrieve(task, 1)[0][0] != "watch TV"


def test_one_activity_gives_at_most_activity_steps_steps():
    from ashita.backends.llm.offline import OfflineConfig

    scene = ["pajamas", "wardrobe", "toothbrush", "toothpaste", "sink", "alarm clock",
             "nightstand", "curtain", "window", "bedside lamp", "light switch", "bed", "pillow",
             "blanket"]  # fmt: skip
    for limit, most in ((3, 3), (0, 6)):
        r = OfflineReasoner(config=OfflineConfig(activity_steps=limit))
        steps = r.initial_steps("time for bed", scene)
        assert sum(s["activity"] == "bedtime routine" for s in steps) == most, (limit, steps)
    from ashita.errors import ConfigError

    with pytest.raises(ConfigError, match="activity_steps"):
        OfflineConfig(activity_steps=-1)


def test_landmarks_say_where_not_what(reasoner):
    assert reasoner.without_landmarks("turn on the lamp by the couch") == "turn on the lamp"
    assert reasoner.without_landmarks("put the book next to the coffee table") == "put the book"
    assert reasoner.without_landmarks("stand by") == "stand by"  # no object after it
    # plural landmarks too (item names are singular)
    assert reasoner.without_landmarks("turn on the lamp near the books") == "turn on the lamp"
    assert reasoner.acted_on_items("put the cup next to the dining chairs") == ["cup"]
    assert reasoner.acted_on_items("put the cup in the sink") == ["cup", "sink"]
    scene = ["lamp", "couch", "pillow", "coffee table", "television", "bed"]
    steps = reasoner.initial_steps("turn on the lamp by the couch", scene)
    assert [s["items"][0] for s in steps] == ["lamp"]
    assert steps[0]["description"].startswith("turn on the lamp")  # not "dim the lamp"
    # A short command on the one object it names is that object's step, in its own words.
    absent = reasoner.initial_steps("pick up the phone", scene)
    assert [(s["description"], s["items"]) for s in absent] == [("pick up the phone", ["phone"])]


def test_colliding_stems_keep_the_name_the_text_says(reasoner):
    # "clothes" and "cloth" share a stem; the text's own word decides.
    assert reasoner.mentioned_items("fold the clothes") == ["clothes"]
    assert reasoner.mentioned_items("wipe it with a cloth") == ["cloth"]
    scene = ["clothes", "laundry basket", "bed", "wardrobe", "dresser"]
    steps = reasoner.initial_steps("put the clothes in the laundry basket", scene)
    assert "cloth" not in [s["items"][0] for s in steps]  # no absent cloth for the clothes


def test_a_one_step_task_does_not_take_the_opposite_step(reasoner):
    from ashita.backends.llm.offline import _match_words, _opposite_switch

    assert _opposite_switch(_match_words("turn off the tv"), _match_words("turn on the TV"))
    assert not _opposite_switch(_match_words("turn on the tv"), _match_words("turn on the TV"))
    both = _match_words("switch on the ceiling lamp and turn off the main light")
    assert not _opposite_switch(_match_words("turn off the light"), both)  # shares "off"
    scene = ["television", "remote control", "couch", "lamp", "coffee table"]
    steps = reasoner.initial_steps("turn off the tv", scene)
    assert [s["items"][0] for s in steps] == ["television"]
    assert "turn on" not in steps[0]["description"]


def test_no_step_is_phrased_as_the_opposite_switch(reasoner):
    scene = ["television", "remote control", "couch", "lamp", "pillow"]
    steps = reasoner.initial_steps("switch off the telly before bed", scene)
    tv = [s for s in steps if s["items"][0] == "television"]
    assert tv and not any("turn on" in s["description"] for s in tv)
