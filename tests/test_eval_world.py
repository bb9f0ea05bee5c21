"""Procedural benchmark world: determinism, geometry invariants, tasks, perception and case files."""

from __future__ import annotations

import collections
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ashita.backends.embedding import DEFAULT_ENCODER
from ashita.errors import FormatError
from ashita.eval.cases import (
    TASKS_FILE,
    BenchmarkCase,
    build_house_cases,
    build_suite,
    grounding_query,
    load_case,
    load_suite,
    write_case,
    write_suite,
)
from ashita.eval.world import (
    MAX_STEPS,
    MIN_STEPS,
    NO_OBJECT,
    HouseConfig,
    PerceptionConfig,
    Setting,
    generate_house,
    load_activities,
    load_catalog,
    make_tasks,
    perceive,
    support_surface_z,
)

SEEDS = range(8)


@pytest.fixture(scope="module")
def houses():
    return [
        generate_house(seed, HouseConfig(twin_heavy=seed % 2 == 1), name=f"h{seed}")
        for seed in SEEDS
    ]


@pytest.fixture(scope="module")
def tasks_of(houses):
    return {h.name: make_tasks(h, np.random.default_rng([h.seed, 1]), 8) for h in houses}


@pytest.fixture(scope="module")
def quick_suite():
    return build_suite(quick=True)


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_gives_identical_houses_tasks_and_files(tmp_path, quick_suite):
    assert generate_house(7) == generate_house(7)
    assert generate_house(7) != generate_house(8)
    house = generate_house(3)
    assert make_tasks(house, np.random.default_rng(5)) == make_tasks(
        house, np.random.default_rng(5)
    )
    write_suite(quick_suite, tmp_path / "a")
    write_suite(build_suite(quick=True), tmp_path / "b")
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == 3 * len(quick_suite) + 1
    assert all(a[k] == b[k] for k in a)
    write_suite(build_suite(quick=True, seed=1), tmp_path / "c")
    assert _files(tmp_path / "c")["house00-gt/scene.json"] != a["house00-gt/scene.json"]


def test_suite_sizes_settings_and_shared_tasks(quick_suite):
    assert [c.name for c in quick_suite] == [
        f"house{i:02d}-{s}" for i in range(3) for s in ("gt", "realistic")
    ]
    assert [c.twin_heavy for c in quick_suite] == [False, False, False, False, True, True]
    for gt, real in zip(quick_suite[::2], quick_suite[1::2], strict=True):
        assert gt.setting is Setting.GT and real.setting is Setting.REALISTIC
        assert gt.tasks == real.tasks and gt.objects == real.objects
        assert len(gt.tasks) == 8
        assert gt.primitives.encoder == DEFAULT_ENCODER


def test_rooms_do_not_overlap_and_objects_stay_inside(houses):
    for house in houses:
        kinds = collections.Counter(r.kind for r in house.rooms)
        assert {"kitchen", "dining_room", "living_room", "bathroom", "bedroom", "hallway"} <= set(
            kinds
        )
        for i, a in enumerate(house.rooms):
            for b in house.rooms[i + 1 :]:
                overlap = min(a.max_xy[0], b.max_xy[0]) - max(a.min_xy[0], b.min_xy[0])
                overlap_y = min(a.max_xy[1], b.max_xy[1]) - max(a.min_xy[1], b.min_xy[1])
                assert overlap <= 0 or overlap_y <= 0, (a.id, b.id)
        for obj in house.objects:
            room = house.room(obj.room)
            assert np.all(obj.mins[:2] >= np.asarray(room.min_xy) - 1e-6), (obj, room)
            assert np.all(obj.maxs[:2] <= np.asarray(room.max_xy) + 1e-6), (obj, room)
            assert obj.mins[2] >= -1e-9 and obj.maxs[2] <= room.height + 1e-9
            assert min(obj.extent) > 0


def test_standing_furniture_does_not_overlap(houses):
    for house in houses:
        for room in house.rooms:
            standing = [
                o
                for o in house.objects_in(room.id)
                if o.relation in ("floor", "wall", "near", "center")
            ]
            for i, a in enumerate(standing):
                for b in standing[i + 1 :]:
                    apart = np.any(a.maxs[:2] <= b.mins[:2] + 1e-9) or np.any(
                        b.maxs[:2] <= a.mins[:2] + 1e-9
                    )
                    assert apart, (a, b)


def test_supported_objects_rest_on_their_support(houses):
    n_on = n_in = 0
    for house in houses:
        for obj in house.objects:
            if obj.support is None:
                assert obj.relation not in ("on", "in")
                continue
            support = house.object(obj.support)
            assert support.room == obj.room
            assert obj.mins[2] == pytest.approx(support_surface_z(support, obj.relation), abs=1e-3)
            assert np.all(obj.mins[:2] >= support.mins[:2] - 1e-3) and np.all(
                obj.maxs[:2] <= support.maxs[:2] + 1e-3
            )
            if obj.relation == "in":
                n_in += 1
                assert np.all(obj.maxs <= support.maxs + 1e-3)
            else:
                n_on += 1
                assert obj.relation == "on"
    assert n_on > 100 and n_in > 10
    # A couple of catalogue facts the tasks rely on.
    house = houses[0]
    toothbrush = next(o for o in house.objects if o.label == "toothbrush")
    assert house.object(toothbrush.support).label == "bathroom_counter"
    remote = next(o for o in house.objects if o.label == "remote_control")
    assert house.object(remote.support).label == "coffee_table"


def test_houses_keep_realistic_twins(houses):
    catalog = load_catalog()
    counts = collections.Counter(o.label for h in houses for o in h.objects)
    for label in ("sink", "towel", "lamp", "mirror", "trash_can", "ceiling_lamp"):
        mean = counts[label] / len(houses)
        real = catalog.objects[label].hm3d_per_house
        assert 2 <= mean <= max(1.5 * real, real + 1.5), (label, mean, real)
    for house in houses:
        sinks = {house.room(o.room).kind for o in house.objects if o.label == "sink"}
        assert {"kitchen", "bathroom"} <= sinks


def test_tasks_target_unique_objects_in_plausible_rooms(houses, tasks_of):
    catalog = load_catalog()
    activities = {a.id: a for a in load_activities()}
    texts = set()
    for house in houses:
        tasks = tasks_of[house.name]
        assert len(tasks) == 8
        assert len({t.id for t in tasks}) == len(tasks)
        for task in tasks:
            assert MIN_STEPS <= len(task.steps) <= MAX_STEPS
            act = activities[task.activity]
            kinds = {act.room} | {s.room for s in act.steps if s.room}
            for step in task.steps:
                target = house.object(step.target_object_id)
                assert step.target_label == target.label
                kind = house.room(target.room).kind
                assert kind in kinds, (task.text, step.text, kind)
                assert any(target.label in p.labels for p in catalog.rooms[kind].placements)
                same_room = [o for o in house.objects_in(target.room) if o.label == target.label]
                assert same_room == [target]
                twin = any(o.label == target.label and o.room != target.room for o in house.objects)
                assert step.has_twin == twin
                assert step.id.startswith(task.id + ".s")
            if task.room is not None:
                assert house.room(task.room).kind == act.room
                # Steps without a room of their own stay in the anchor room.
                for step in task.steps:
                    target = house.object(step.target_object_id)
                    assert target.room == task.room or house.room(target.room).kind != act.room
            texts.add(task.text)
    assert len(texts) > 20


def test_twin_heavy_houses_meet_the_twin_quotas(houses, tasks_of):
    heavy = [h for h in houses if h.config.twin_heavy]
    assert len(heavy) == 4
    for house in heavy:
        assert (
            len(house.rooms_of("bathroom")) >= 2
            and house.rooms_of("laundry_room")
            and house.rooms_of("office")
        )
        tasks = tasks_of[house.name]
        steps = [s for t in tasks for s in t.steps]
        assert sum(s.has_twin for s in steps) * 3 >= len(steps)
        shared = False
        for i, a in enumerate(tasks):
            for b in tasks[i + 1 :]:
                for sa in a.steps:
                    for sb in b.steps:
                        ra, rb = (
                            house.object(sa.target_object_id).room,
                            house.object(sb.target_object_id).room,
                        )
                        shared |= sa.target_label == sb.target_label and ra != rb
        assert shared, house.name
        assert any(0 < sum(s.has_twin for s in t.steps) < len(t.steps) for t in tasks)
        # A repeated room kind is named so that the task says which one.
        for task in tasks:
            if task.room and len(house.rooms_of(house.room(task.room).kind)) > 1:
                assert house.room(task.room).name in task.text


def test_gt_perception_is_one_exact_primitive_per_object(encoder):
    house = generate_house(11)
    prims, prim_to_obj = perceive(house, Setting.GT, encoder, np.random.default_rng(0))
    assert len(prims) == len(house.objects)
    assert prim_to_obj.tolist() == [o.id for o in house.objects]
    np.testing.assert_allclose(prims.centers, [o.center for o in house.objects])
    np.testing.assert_allclose(prims.extents, [o.extent for o in house.objects])
    np.testing.assert_array_equal(prims.features, encoder.encode([o.label for o in house.objects]))
    assert prims.encoder == encoder.spec and prims.labels == tuple(o.label for o in house.objects)


def test_realistic_perception_has_parts_noise_and_spurious_primitives(encoder):
    house = generate_house(11)
    prims, prim_to_obj = perceive(house, Setting.REALISTIC, encoder, np.random.default_rng(0))
    assert prims.features.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(prims.features, axis=1), 1.0, atol=1e-5)
    spurious = prim_to_obj == NO_OBJECT
    kinds = collections.Counter(np.asarray(prims.labels, dtype=object)[spurious].tolist())
    assert {"wall", "floor", "ceiling", "door", "clutter"} <= set(kinds)
    assert kinds["floor"] == len(house.rooms) and kinds["wall"] == 4 * len(house.rooms)
    parts = collections.Counter(prim_to_obj[~spurious].tolist())
    assert max(parts.values()) >= 3 and sum(v > 1 for v in parts.values()) > len(parts) // 4
    # Part boxes stay near their object (noise, not teleports), labels say where they came from.
    for row in np.flatnonzero(~spurious):
        obj = house.object(int(prim_to_obj[row]))
        assert prims.labels[row] == obj.label
        assert np.all(
            np.abs(prims.centers[row] - np.asarray(obj.center)) <= np.asarray(obj.extent) / 2 + 0.25
        )
    # Features are noisy: not the label embedding, but still closest to it far more often than not.
    rows = np.flatnonzero(~spurious)
    truth = encoder.encode([house.object(int(prim_to_obj[r])).label for r in rows]).astype(
        np.float64
    )
    cos = np.sum(prims.unit_features()[rows] * truth, axis=1)
    assert cos.max() < 0.999 and 0.5 < cos.mean() < 0.95
    labels = sorted(load_catalog().objects)
    nearest = np.asarray(labels)[
        np.argmax(prims.unit_features()[rows] @ encoder.encode(labels).T, axis=1)
    ]
    true_labels = np.asarray([house.object(int(prim_to_obj[r])).label for r in rows])
    assert 0.6 < np.mean(nearest == true_labels) < 0.97


def test_missed_objects_are_recorded(encoder):
    house = generate_house(4)
    tasks = make_tasks(house, np.random.default_rng(0))
    prims, prim_to_obj = perceive(
        house,
        Setting.REALISTIC,
        encoder,
        np.random.default_rng(1),
        PerceptionConfig(miss_probability=0.3),
    )
    case = BenchmarkCase(
        name="missing",
        setting=Setting.REALISTIC,
        primitives=prims,
        primitive_to_object=prim_to_obj,
        objects=house.objects,
        tasks=tasks,
        rooms=house.rooms,
    )
    missing = set(case.missing_object_ids)
    assert 0.15 * len(house.objects) < len(missing) < 0.45 * len(house.objects)
    assert missing == {o.id for o in house.objects} - set(prim_to_obj.tolist())
    assert any(s.target_object_id in missing for _, s in case.steps())
    assert case.to_json()["missing_object_ids"] == sorted(missing)


def test_case_round_trip(tmp_path, quick_suite):
    case = quick_suite[5]
    write_case(case, tmp_path / "case")
    back = load_case(tmp_path / "case")
    assert back.name == case.name and back.setting is case.setting and back.twin_heavy
    assert back.objects == case.objects and back.tasks == case.tasks and back.rooms == case.rooms
    np.testing.assert_array_equal(back.primitive_to_object, case.primitive_to_object)
    np.testing.assert_array_equal(back.primitives.features, case.primitives.features)
    np.testing.assert_array_equal(back.primitives.centers, case.primitives.centers)
    assert back.missing_object_ids == case.missing_object_ids
    tasks = json.loads((tmp_path / "case" / TASKS_FILE).read_text())
    assert tasks["format"] == "ashita.bench_tasks/1"
    assert set(tasks["tasks"][0]["steps"][0]) >= {
        "text",
        "target_object_id",
        "target_label",
        "has_twin",
    }
    scene = json.loads((tmp_path / "case" / "scene.json").read_text())
    assert "object" not in json.dumps(scene["primitives"][0])  # the object map is not in the scene
    suite = load_suite(_write_two(quick_suite, tmp_path / "suite"))
    assert [c.name for c in suite] == [c.name for c in quick_suite[:2]]


def _write_two(cases, root):
    write_suite(cases[:2], root)
    return root


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.update(format="ashita.bench_tasks/0"), "format is 'ashita.bench_tasks/0'"),
        (lambda t: t.update(primitive_to_object=t["primitive_to_object"][1:]), "lacks primitives"),
        (lambda t: t["tasks"][0]["steps"][0].update(target_object_id=10**6), "unknown object"),
        (lambda t: t.update(setting="noisy"), "unknown setting"),
        (lambda t: t.update(encoder="minilm:x"), "differs from scene.json"),
        (lambda t: t["objects"][0].update(center=[0, 0]), "must have 3 numbers"),
    ],
)
def test_load_case_rejects_bad_files(tmp_path, quick_suite, edit, message):
    write_case(quick_suite[0], tmp_path)
    path = tmp_path / TASKS_FILE
    obj = json.loads(path.read_text())
    edit(obj)
    path.write_text(json.dumps(obj))
    with pytest.raises(FormatError, match=message) as info:
        load_case(tmp_path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_grounding_query_gives_item_free_subtasks(quick_suite):
    case = quick_suite[0]
    query = grounding_query(case)
    assert [t.id for t in query.hierarchy.tasks] == [t.id for t in case.tasks]
    subtasks = query.hierarchy.subtasks()
    assert len(subtasks) == sum(len(t.steps) for t in case.tasks)
    for task, sub in subtasks:
        step = query.step_of_subtask[sub.id]
        assert sub.items == () and sub.description == step.text
        assert step in case.tasks[[t.id for t in case.tasks].index(task.id)].steps
        assert task.description == next(t.text for t in case.tasks if t.id == task.id)


def test_build_house_cases_honours_settings(encoder):
    cases = build_house_cases(
        5, HouseConfig(), encoder, "solo", n_tasks=3, settings=(Setting.REALISTIC,)
    )
    assert [c.name for c in cases] == ["solo-realistic"] and len(cases[0].tasks) == 3
    assert replace(HouseConfig(), twin_heavy=True).twin_heavy
