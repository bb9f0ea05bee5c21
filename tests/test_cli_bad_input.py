"""Bad input found in review: each gives a one-line error (exit 2) or a correct contract."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import LLMAnswerError, questions
from ashita.cli.main import main
from ashita.data import PrimitiveSet, save_scene
from ashita.data.hierarchy import TaskHierarchy
from ashita.errors import FormatError
from test_cli_commands import HIERARCHY, run_error, write_json


def test_grounded_output_has_every_contract_key_even_when_nothing_grounds(tmp_path):
    encoder = make_encoder()
    rng = np.random.default_rng(0)
    feats = encoder.encode(["thing"] * 4) + 0.01 * rng.normal(size=(4, encoder.dim)).astype(
        np.float32
    )
    prims = PrimitiveSet(
        np.arange(4),
        rng.uniform(0, 3, (4, 3)),
        np.full((4, 3), 0.2),
        feats.astype(np.float32),
        encoder.spec,
    )
    save_scene(prims, tmp_path / "things")
    h = write_json(tmp_path / "h.json", HIERARCHY)
    assert (
        main(["ground", str(tmp_path / "things"), str(h), "--out", str(tmp_path / "o"), "--quiet"])
        == 0
    )
    doc = json.loads((tmp_path / "o" / "hierarchy.json").read_text())
    for task in doc["tasks"]:
        assert "grounding" in task
        for sub in task["subtasks"]:
            assert "grounding" in sub and "target" in sub
            assert all("grounding" in item for item in sub["items"])


def test_empty_scene_and_impossible_filter_are_one_line_errors(tmp_path, scene_dir, capsys):
    encoder = make_encoder()
    empty = PrimitiveSet(
        np.zeros(0, np.int64),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, encoder.dim), np.float32),
        encoder.spec,
    )
    save_scene(empty, tmp_path / "empty")
    h = str(write_json(tmp_path / "h.json", HIERARCHY))
    assert "no primitives" in run_error(
        ["ground", str(tmp_path / "empty"), h, "--out", str(tmp_path / "o"), "--quiet"], capsys
    )
    err = run_error(
        [
            "ground",
            str(scene_dir),
            h,
            "--out",
            str(tmp_path / "o"),
            "--similarity-threshold",
            "1.0",
            "--quiet",
        ],
        capsys,
    )
    assert "similarity filter" in err
    assert "temperature" in run_error(
        [
            "ground",
            str(scene_dir),
            h,
            "--out",
            str(tmp_path / "o"),
            "--temperature",
            "0",
            "--quiet",
        ],
        capsys,
    )


def test_non_string_labels_and_out_on_a_file_are_refused(tmp_path, scene_dir, capsys):
    h = str(write_json(tmp_path / "h.json", HIERARCHY))
    (tmp_path / "afile").write_text("x")
    assert run_error(
        ["ground", str(scene_dir), h, "--out", str(tmp_path / "afile"), "--quiet"], capsys
    )
    doc = json.loads((scene_dir / "scene.json").read_text())
    for k, p in enumerate(doc["primitives"]):
        p["label"] = k
    (scene_dir / "scene.json").write_text(json.dumps(doc))
    assert "label must be a string" in run_error(
        ["ground", str(scene_dir), h, "--out", str(tmp_path / "o"), "--quiet"], capsys
    )


def test_markup_in_task_text_is_printed_verbatim(tmp_path, scene_dir, capsys):
    assert (
        main(
            [
                "run",
                str(scene_dir),
                "--task",
                "clean the sink [/]",
                "--out",
                str(tmp_path / "o"),
                "--iterations",
                "1",
            ]
        )
        == 0
    )
    assert "clean the sink [/]" in capsys.readouterr().out


def test_reserved_null_ids_and_malformed_fields_are_refused():
    with pytest.raises(FormatError, match="reserved"):
        TaskHierarchy.from_json(
            {"format": "ashita.hierarchy/1", "tasks": [{"id": "null", "description": "x"}]}
        )
    with pytest.raises(FormatError, match="must be a list"):
        TaskHierarchy.from_json(
            {
                "format": "ashita.hierarchy/1",
                "tasks": [{"id": "t", "description": "x", "subtasks": None}],
            }
        )


class Blank:
    spec = "blank"

    def answer(self, query):
        return json.dumps({"items": ["   "]})


def test_blank_llm_strings_are_invalid_answers_not_silently_dropped():
    with pytest.raises(LLMAnswerError):
        questions.items_for_subtask(Blank(), "clean up", "wipe the mirror")
