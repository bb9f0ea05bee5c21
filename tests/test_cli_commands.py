"""End-to-end runs of `ashita ground`, `run` and `demo`, and their errors on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ashita.cli.main import main
from ashita.data import load_hierarchy, load_scene, load_scene_graph

HIERARCHY = {
    "format": "ashita.hierarchy/1",
    "tasks": [
        {
            "id": "dinner",
            "description": "prepare for dinner",
            "subtasks": [
                {
                    "id": "dinner.s0",
                    "description": "put out the plates",
                    "items": [{"id": "dinner.s0.i0", "name": "plate"}],
                },
                {
                    "id": "dinner.s1",
                    "description": "heat the soup",
                    "items": [{"id": "dinner.s1.i0", "name": "stove"}],
                },
            ],
        },
        {
            "id": "bath",
            "description": "clean the bathroom",
            "subtasks": [
                {
                    "id": "bath.s0",
                    "description": "scrub the toilet",
                    "items": [{"id": "bath.s0.i0", "name": "toilet"}],
                },
                {"id": "bath.s1", "description": "polish the mirror", "items": []},
            ],
        },
    ],
}


def write_json(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def inside(point, center, extent) -> bool:
    return bool(
        np.all(np.abs(np.asarray(point) - np.asarray(center)) <= np.asarray(extent) / 2 + 1e-9)
    )


def test_ground_on_a_scene_written_by_another_program(tmp_path, scene_dir, capsys):
    hierarchy_path = write_json(tmp_path / "h.json", HIERARCHY)
    out = tmp_path / "out"
    assert main(["ground", str(scene_dir), str(hierarchy_path), "--out", str(out), "--quiet"]) == 0
    grounded = load_hierarchy(out / "hierarchy.json")  # validates against the contract
    doc = json.loads((out / "hierarchy.json").read_text())
    targets = {s["id"]: s["target"] for t in doc["tasks"] for s in t["subtasks"]}
    prims = load_scene(scene_dir)
    label_box = {
        lab: (c, e) for lab, c, e in zip(prims.labels, prims.centers, prims.extents, strict=True)
    }
    for sub_id, label in [
        ("dinner.s0", "plate"),
        ("dinner.s1", "stove"),
        ("bath.s0", "toilet"),
        ("bath.s1", "mirror"),
    ]:
        assert targets[sub_id] is not None, sub_id
        assert inside(targets[sub_id]["center"], *label_box[label]), (sub_id, targets[sub_id])
    # The item-less subtask got its item from the LLM; no subtask was added.
    subs = {s.id: s for _, s in grounded.subtasks()}
    assert subs["bath.s1"].items and len(subs) == 4
    graph = load_scene_graph(out / "scene_graph.json")
    assert graph.counts()["items"] >= 4
    for name in ("viewer.html", "iterations.json", "config.json"):
        assert (out / name).is_file()
    config = json.loads((out / "config.json").read_text())
    assert (
        config["mode"] == "grounding"
        and config["pipeline"]["scene"]["bottom_up"]["hib"]["beta"] == 10.0
    )
    assert not list(out.glob(".*.tmp"))


def test_ground_writes_a_spark_dsg_graph_that_loads_back(tmp_path, scene_dir):
    spark_dsg = pytest.importorskip("spark_dsg")
    out = tmp_path / "out"
    assert (
        main(
            [
                "ground",
                str(scene_dir),
                str(write_json(tmp_path / "h.json", HIERARCHY)),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    dsg = spark_dsg.DynamicSceneGraph.load(str(out / "scene_graph.sparkdsg"))
    ours = load_scene_graph(out / "scene_graph.json")
    assert dsg.num_nodes() == len(ours.nodes)


def test_run_writes_every_task_and_a_per_iteration_log(tmp_path, scene_dir, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(scene_dir),
            "--task",
            "prepare for dinner",
            "--task",
            "clean the bathroom",
            "--out",
            str(out),
            "--iterations",
            "2",
        ]
    )
    assert code == 0
    hierarchy = load_hierarchy(out / "hierarchy.json")
    assert [t.description for t in hierarchy.tasks] == ["prepare for dinner", "clean the bathroom"]
    log = json.loads((out / "iterations.json").read_text())["iterations"]
    # Up to one entry per round, plus the final grounding of what the last refinement added.
    assert 1 <= len(log) <= 3 and all("grounded" in entry for entry in log)
    printed = capsys.readouterr().out
    assert "prepare for dinner" in printed and "@" in printed


def test_demo_runs_offline_and_writes_its_scene(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    prims = load_scene(out / "scene")
    assert 120 <= len(prims) <= 260
    hierarchy = load_hierarchy(out / "hierarchy.json")
    assert len(hierarchy.tasks) == 3
    grounded = [s for _, s in hierarchy.subtasks() if s.target is not None]
    assert len(grounded) >= len(hierarchy.subtasks()) // 2


def test_demo_is_deterministic(tmp_path):
    for name in ("a", "b"):
        assert main(["demo", "--out", str(tmp_path / name), "--quiet", "--iterations", "1"]) == 0
    assert (tmp_path / "a" / "hierarchy.json").read_text() == (
        tmp_path / "b" / "hierarchy.json"
    ).read_text()


def run_error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ashita: error:") and "\n" not in err
    return err


def test_bad_inputs_give_one_line_errors(tmp_path, scene_dir, capsys):
    h = write_json(tmp_path / "h.json", HIERARCHY)
    out = str(tmp_path / "out")
    assert "not found" in run_error(
        ["ground", str(tmp_path / "missing"), str(h), "--out", out], capsys
    )
    assert "not found" in run_error(
        ["ground", str(scene_dir), str(tmp_path / "none.json"), "--out", out], capsys
    )
    bad = write_json(tmp_path / "bad.json", {**HIERARCHY, "format": "ashita.hierarchy/0"})
    assert "ashita.hierarchy/1" in run_error(
        ["ground", str(scene_dir), str(bad), "--out", out], capsys
    )
    # NaN features
    features = np.load(scene_dir / "features.npy")
    features[2, 0] = np.nan
    np.save(scene_dir / "features.npy", features)
    assert "NaN" in run_error(["ground", str(scene_dir), str(h), "--out", out], capsys)
    assert not Path(out).exists()


def test_encoder_mismatch_is_refused(tmp_path, scene_dir, capsys):
    doc = json.loads((scene_dir / "scene.json").read_text())
    doc["encoder"] = "open_clip:ViT-B-32/openai"
    (scene_dir / "scene.json").write_text(json.dumps(doc))
    h = write_json(tmp_path / "h.json", HIERARCHY)
    err = run_error(
        [
            "ground",
            str(scene_dir),
            str(h),
            "--out",
            str(tmp_path / "o"),
            "--encoder",
            "wordllama:l2_supercat_256",
        ],
        capsys,
    )
    assert "open_clip:ViT-B-32/openai" in err


def test_imported_map_grounds_the_expected_object(tmp_path):
    pytest.importorskip("spark_dsg")
    from import_fixtures import (
        FIXTURE_ENCODER,
        make_conceptgraphs_fixture,
        make_hovsg_fixture,
        make_spark_dsg_fixture,
    )

    hierarchy = write_json(
        tmp_path / "h.json",
        {
            "format": "ashita.hierarchy/1",
            "tasks": [
                {
                    "id": "t",
                    "description": "dry your hands",
                    "subtasks": [
                        {
                            "id": "t.s0",
                            "description": "grab the towel",
                            "items": [{"id": "t.s0.i0", "name": "towel"}],
                        }
                    ],
                }
            ],
        },
    )
    sources = {
        "spark-dsg": make_spark_dsg_fixture(tmp_path / "map.json"),
        "conceptgraphs": make_conceptgraphs_fixture(tmp_path / "map.pkl.gz"),
        "hovsg": make_hovsg_fixture(tmp_path / "hovsg"),
    }
    paths = {
        "spark-dsg": tmp_path / "map.json",
        "conceptgraphs": tmp_path / "map.pkl.gz",
        "hovsg": tmp_path / "hovsg",
    }
    for fmt, expected in sources.items():
        scene = tmp_path / f"scene-{fmt}"
        assert (
            main(
                ["import", fmt, str(paths[fmt]), "--out", str(scene), "--encoder", FIXTURE_ENCODER]
            )
            == 0
        )
        out = tmp_path / f"out-{fmt}"
        assert (
            main(
                [
                    "ground",
                    str(scene),
                    str(hierarchy),
                    "--out",
                    str(out),
                    "--quiet",
                    "--no-refinement",
                ]
            )
            == 0
        )
        target = json.loads((out / "hierarchy.json").read_text())["tasks"][0]["subtasks"][0][
            "target"
        ]
        center, extent = expected["towel"]
        assert inside(target["center"], center, extent), fmt
