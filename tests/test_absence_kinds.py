"""Honest absence by kind: the kind relations the decision uses, the decision on hand-made
primitives, the absence scenes' consistency, and the demo's kind check (issue 11)."""

from __future__ import annotations

import numpy as np
import pytest

from ashita.data import Grounding, Item, PrimitiveSet, Subtask, Task, TaskHierarchy
from ashita.eval.absence_suite import check_kinds, kind_relation, visible_present, world_cases
from ashita.eval.world import Setting
from ashita.hierarchy.absence import (
    AbsenceConfig,
    broader,
    collect_evidence,
    is_there,
    kinds_unrelated,
)
from ashita.hierarchy.wordbank import WordBank


@pytest.mark.parametrize(
    "item, name, unrelated",
    [
        ("kettle", "coffee machine", True),
        ("pot", "plant", True),
        ("cup", "mug", False),  # one kind (merged synsets)
        ("table", "coffee table", False),  # a kind of the other
        ("furniture", "sofa", False),  # far hypernym: is_a at any depth
        ("floor lamp", "lamp", False),  # compound
        ("frobnicator", "sofa", False),  # unknown to the tables: nothing is known
    ],
)
def test_kinds_unrelated(item, name, unrelated):
    assert kinds_unrelated(item, name) is unrelated
    assert kinds_unrelated(name, item) is unrelated


@pytest.mark.parametrize(
    "general, specific, expected",
    [
        ("box", "tissue box", True),
        ("towel", "dish towel", True),
        ("box", "toolbox", True),
        ("chair", "armchair", True),
        ("cup", "mug", False),
        ("coffee table", "table", False),  # the other way round
        ("television", "tv", False),
    ],
)
def test_broader(general, specific, expected):
    assert broader(general, specific) is expected


def _unit(encoder, name):
    v = np.asarray(encoder.encode([name])[0], dtype=np.float64)
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def probes(encoder):
    """Four primitives with hand-made features and items grounded on them."""
    wordbank = WordBank.build(encoder)

    def mix(a, wa, b):
        v = wa * _unit(encoder, a) + (1 - wa) * _unit(encoder, b)
        return v / np.linalg.norm(v)

    feats = np.stack(
        [
            mix("coffee machine", 0.53, "kettle"),  # mostly a coffee machine, a little kettle
            _unit(encoder, "mug"),
            _unit(encoder, "towel"),
            mix("sofa", 0.53, "frobnicator"),  # the same mix with a name no table knows
        ]
    )
    prims = PrimitiveSet(
        ids=np.arange(4, dtype=np.int64),
        centers=np.arange(12, dtype=np.float64).reshape(4, 3),
        extents=np.ones((4, 3)),
        features=feats.astype(np.float32),
        encoder=encoder.spec,
        name="probes",
        labels=("coffee_machine", "mug", "towel", "sofa"),
    )
    on = {"kettle": 0, "cup": 1, "dish towel": 2, "frobnicator": 3}
    items = tuple(Item(id=f"t0.s0.i{k}", name=n) for k, n in enumerate(on))
    groundings = {
        it.id: Grounding(
            center=(0, 0, 0),
            extent=(1, 1, 1),
            radius=1.0,
            confidence=0.9,
            primitives=(on[it.name],),
        )
        for it in items
    }
    hierarchy = TaskHierarchy(
        tasks=(
            Task(
                id="t0",
                description="probe",
                subtasks=(Subtask(id="t0.s0", description="probe", items=items),),
            ),
        )
    )
    return hierarchy, groundings, prims, wordbank


def _there(encoder, probes, config):
    hierarchy, groundings, prims, wordbank = probes
    evidence = collect_evidence(hierarchy, groundings, prims, encoder, wordbank, config)
    return {ev.name: (ev, is_there(ev, config)) for ev in evidence.values()}


def test_default_decision_margin_and_kinds(encoder, probes):
    there = _there(encoder, probes, AbsenceConfig(alternatives=0))
    kettle, ok = there["kettle"]
    # Its features mix in "kettle": within the margin of the best name, so kept by default.
    assert kettle.nearest == "coffee machine" and kettle.kind_conflict and ok
    assert -0.12 < kettle.margin < -0.05
    # "mug" confirms a cup although the text encoder puts them far apart (kinds: one synset).
    cup, ok = there["cup"]
    assert cup.kind_match and cup.margin < -0.5 and ok
    # The map's more general "towel" confirms a "dish towel".
    towel, ok = there["dish towel"]
    assert towel.kind_match and ok
    frob, ok = there["frobnicator"]
    assert not frob.kind_conflict and ok  # unknown kind: the margin rule


def test_kinds_decide_drops_a_known_other_kind_only(encoder, probes):
    there = _there(encoder, probes, AbsenceConfig(alternatives=0, kinds_decide=True))
    assert not there["kettle"][1]  # coffee machine and kettle: known, unrelated kinds
    assert there["cup"][1]
    # An unknown kind keeps the margin rule even then: the same mix, kept.
    assert there["frobnicator"][1] and -0.12 < there["frobnicator"][0].margin < -0.05


def test_general_names_need_the_margin_when_told(encoder, probes):
    there = _there(encoder, probes, AbsenceConfig(alternatives=0, general_names_confirm=False))
    towel, ok = there["dish towel"]
    assert not towel.kind_match and towel.margin < -0.12 and not ok
    assert there["cup"][1]  # "mug" is not more general than "cup": still confirmed


@pytest.fixture(scope="module")
def realistic_cases(encoder):
    return world_cases(encoder, seed=1, houses=2, settings=(Setting.REALISTIC,))


def test_absence_scenes_are_consistent(encoder, realistic_cases):
    from ashita.eval.absence_suite import _holds, _shown_names

    for case in realistic_cases:
        perceived = set(case.primitive_to_object.tolist())
        labels = [o.label for o in case.objects if o.id in perceived]
        shown = sorted({n for lab in labels for n in _shown_names(lab)})
        names = {item.id: item.name for _, _, item in case.hierarchy.items()}
        for item_id, held in case.present.items():
            # An item scored absent is not shown by any perceived object's label, confusion or part.
            assert held or not _holds(shown, names[item_id])
        for item_id in case.ambiguous:
            assert item_id not in case.present and _holds(shown, names[item_id])
        assert set(case.present) | set(case.ambiguous) == set(names)


def test_visible_present_on_gt_is_everything(encoder):
    case = world_cases(encoder, seed=1, houses=1, settings=(Setting.GT,))[0]
    visible = visible_present(case, encoder, WordBank.build(encoder))
    assert visible and all(visible.values())
    assert set(visible) == {i for i, held in case.present.items() if held}


def test_kind_relation_and_check(encoder, probes):
    assert kind_relation("kettle", "coffee machine") == "other"
    assert kind_relation("cup", "mug") == "same"
    assert kind_relation("frobnicator", "sofa") == "unknown"
    hierarchy, groundings, prims, wordbank = probes
    from ashita.hierarchy.spatial import apply_groundings

    checks = {
        c.name: c for c in check_kinds(apply_groundings(hierarchy, groundings), prims, wordbank)
    }
    assert checks["kettle"].labels == ("coffee machine",) and checks["kettle"].mismatch(0.5)
    assert not checks["kettle"].mismatch(0.95)
    assert checks["kettle"].map_names == ("coffee machine",)
    assert checks["cup"].relation == "same" and not checks["cup"].mismatch(0.5)
    assert checks["frobnicator"].relation == "unknown"


def test_demo_has_no_item_on_another_kind(tmp_path):
    """issue 11's Done-when: the demo's output grounds no item on an object of another kind with
    confidence >= 0.5 (`python benchmarks/demo_kinds.py` prints the whole list)."""
    from ashita.cli.main import main
    from ashita.data import load_hierarchy
    from ashita.demo import demo_scene

    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet"]) == 0
    checks = check_kinds(load_hierarchy(tmp_path / "demo" / "hierarchy.json"), demo_scene())
    assert len(checks) >= 10
    assert [c for c in checks if c.mismatch(0.5)] == []
