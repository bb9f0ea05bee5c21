"""Issue 14: every bad input and fault ends as one line and a non-zero exit; nothing outside a
scene is read; output sets appear whole; printing is terminal-safe."""

from __future__ import annotations

import gzip
import json
import logging
import os
import pickle
import socket
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ashita.cli.main import main
from ashita.data import load_scene
from ashita.data.io import MAX_JSON_DEPTH, read_json
from ashita.data.outputs import MANIFEST, check_manifest
from ashita.data.schema import SCHEMAS, check_document, schema
from ashita.errors import ConfigError, FormatError
from ashita.text.terminal import terminal_safe
from scene_fixtures import kitchen_bathroom, write_scene_by_hand
from test_cli_commands import HIERARCHY, write_json

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def prims():
    return kitchen_bathroom()[0]


@pytest.fixture()
def scene_dir(tmp_path: Path, prims) -> Path:
    write_scene_by_hand(prims, tmp_path / "scene")
    return tmp_path / "scene"


def error_of(argv, capsys, code: int = 2) -> str:
    """The one stderr line of a failed command (asserting the exit code and no traceback)."""
    assert main([str(a) for a in argv]) == code
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("ashita: error: "), captured.err
    return lines[0]


def edit_scene(scene_dir: Path, change) -> None:
    doc = json.loads((scene_dir / "scene.json").read_text())
    change(doc)
    (scene_dir / "scene.json").write_text(json.dumps(doc))


def ground_argv(scene_dir: Path, tmp_path: Path, *extra):
    h = write_json(tmp_path / "h.json", HIERARCHY)
    return ["ground", scene_dir, h, "--out", tmp_path / "o", "--quiet", *extra]


# ------------------------------------------------------------------------------ schemas


def test_every_format_has_a_valid_schema():
    from jsonschema import Draft202012Validator

    for name in SCHEMAS:
        Draft202012Validator.check_schema(schema(name))


def test_hierarchy_schema_takes_roles_and_absence_and_refuses_bad_ones():
    doc = json.loads(json.dumps(HIERARCHY))
    item = doc["tasks"][0]["subtasks"][0].setdefault("items", [{"id": "i0", "name": "plate"}])[0]
    item["role"] = "target"
    item["absent"] = {"nearest": "bowl", "similarity": 0.42, "substitute": "bowl"}
    check_document(doc, "hierarchy", "h.json")
    item["role"] = "boss"
    with pytest.raises(FormatError, match=r"role is 'boss', expected one of"):
        check_document(doc, "hierarchy", "h.json")
    item["role"] = "support"
    item["absent"] = {"nearest": "bowl", "similarity": 7}
    with pytest.raises(FormatError, match=r"absent.similarity is 7, out of range"):
        check_document(doc, "hierarchy", "h.json")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["primitives"][0].update(center=[1e300, 0, 0]), r"center\[0\] is 1e\+300, out of range"),
        (lambda d: d["primitives"][1].update(extent=[1, 1e300, 1]), r"extent\[1\] is 1e\+300, out of range"),
        (lambda d: d["primitives"][0].update(id=2**70), r"primitives\[0\].id is 1180591620717411303424, out of range"),
        (lambda d: d["primitives"][0].update(id="7"), r"id must be an integer"),
        (lambda d: d.update(name="   "), r"name must not be empty or blank"),
        (lambda d: d.update(encoder=5), r"encoder must be a string"),
        (lambda d: d["primitives"][0].pop("center"), r"primitives\[0\] lacks 'center'"),
    ],
)  # fmt: skip
def test_scene_extremes_are_one_line_errors_naming_scene_json(
    tmp_path, scene_dir, capsys, change, message
):
    edit_scene(scene_dir, change)
    err = error_of(ground_argv(scene_dir, tmp_path), capsys)
    assert "scene.json" in err and "features.npy" not in err
    assert __import__("re").search(message, err), err


def test_zero_byte_and_malformed_features_files(tmp_path, scene_dir, capsys):
    (scene_dir / "features.npy").write_bytes(b"")
    assert "features file is empty" in error_of(ground_argv(scene_dir, tmp_path), capsys)
    (scene_dir / "features.npy").write_bytes(b"\x93NUMPY\x01\x00" + b"garbage" * 10)
    assert "not a readable .npy array" in error_of(ground_argv(scene_dir, tmp_path), capsys)
    # a header that claims a billion rows allocates nothing: the memory map sees the short file
    header = b"{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000, 256), }"
    header += b" " * (118 - len(header)) + b"\n"
    (scene_dir / "features.npy").write_bytes(b"\x93NUMPY\x01\x00v\x00" + header + b"\0" * 64)
    assert "the header says shape (1000000000, 256)" in error_of(
        ground_argv(scene_dir, tmp_path), capsys
    )


def test_deep_nesting_nan_and_huge_json_are_refused(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(FormatError, match="nested too deeply"):
        read_json(deep)
    deep.write_text("[" * (MAX_JSON_DEPTH + 5) + "]" * (MAX_JSON_DEPTH + 5))
    with pytest.raises(FormatError, match="levels deep"):
        read_json(deep)
    nan = tmp_path / "nan.json"
    nan.write_text('{"x": NaN}')
    with pytest.raises(FormatError, match="NaN is not a JSON number"):
        read_json(nan)
    digits = tmp_path / "digits.json"
    digits.write_text("1" * 5000)
    with pytest.raises(FormatError, match="not valid JSON"):
        read_json(digits)
    with pytest.raises(FormatError, match="more than the 5 bytes"):
        read_json(nan, limit=5)


def test_hib_problem_extremes(tmp_path, capsys):
    problem = {"relevance": [[1.0, 0.0], [0.0, 1.0]], "chain": [], "beta": 1e308}
    path = write_json(tmp_path / "p.json", problem)
    assert "beta is 1e+308, out of range" in error_of(["hib", path], capsys)
    problem.update(beta=10, max_iters=2**70)
    write_json(path, problem)
    assert "max_iters" in error_of(["hib", path], capsys)
    assert "--beta" in error_of(["hib", path, "--beta", "nan"], capsys)


def test_whitespace_only_names_are_refused(tmp_path, scene_dir, capsys):
    doc = json.loads(json.dumps(HIERARCHY))
    doc["tasks"][0]["subtasks"][0]["items"] = [{"id": "i0", "name": "   "}]
    h = write_json(tmp_path / "h.json", doc)
    err = error_of(["ground", scene_dir, h, "--out", tmp_path / "o", "--quiet"], capsys)
    assert "blank" in err
    assert "blank" in error_of(["run", scene_dir, "--task", " \t", "--out", tmp_path / "o"], capsys)


# ------------------------------------------------------------------------------ options


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--item-threshold", "nan"], "item_threshold must be a finite number"),
        (["--task-threshold", "2"], "task_threshold must be at most 1"),
        (["--llm-timeout", "-1"], "llm_timeout must be positive"),
        (["--beta", "inf"], "beta must be a finite number"),
        (["--temperature", "1e-300"], "temperature must be at least"),
        (["--iterations", "0"], "iterations must be at least 1"),
        (["--encoder", "nope:x"], "unknown encoder kind 'nope'"),
    ],
)
def test_bad_options_fail_before_reading_anything(tmp_path, capsys, extra, message):
    # the scene does not exist: the option is reported first, so nothing was read or computed
    err = error_of(ground_argv(tmp_path / "missing", tmp_path, *extra), capsys)
    assert message in err and "missing" not in err


def test_render_bench_view_option_ranges(tmp_path, capsys):
    assert "spacing must be at least 0.1" in error_of(
        ["render", tmp_path / "missing", "--out", tmp_path / "r", "--spacing", "0"], capsys
    )
    assert "--seed must be at least 0" in error_of(
        ["bench", "--out", tmp_path / "b", "--seed", "-1"], capsys
    )
    assert "--port must be at most 65535" in error_of(["view", tmp_path, "--port", "70000"], capsys)


def test_config_dataclasses_check_their_values():
    from ashita.hierarchy.context import ContextConfig
    from ashita.hierarchy.refine import RefineConfig
    from ashita.ib.hib import HIBConfig

    with pytest.raises(ConfigError, match="sigma"):
        ContextConfig(sigma=0.0)
    with pytest.raises(ConfigError, match="item_threshold"):
        RefineConfig(item_threshold=float("nan"))
    with pytest.raises(ConfigError, match="min_iters must be an integer"):
        HIBConfig(min_iters=2.5)


def test_import_with_an_unknown_encoder_writes_nothing(tmp_path, capsys):
    from import_fixtures import make_conceptgraphs_fixture

    source = tmp_path / "map.pkl.gz"
    make_conceptgraphs_fixture(source)
    out = tmp_path / "scene"
    err = error_of(["import", "conceptgraphs", source, "--out", out, "--encoder", "nope:x"], capsys)
    assert "unknown encoder kind" in err and not out.exists()


def test_conceptgraphs_feature_stored_as_a_string(tmp_path, capsys):
    from import_fixtures import FIXTURE_OBJECTS, conceptgraphs_object

    obj = conceptgraphs_object(list(FIXTURE_OBJECTS)[0], np.ones(8, np.float32), 0)
    obj["clip_ft"] = "0.1 0.2 0.3"
    source = tmp_path / "map.pkl.gz"
    with gzip.open(source, "wb") as handle:
        pickle.dump({"objects": [obj]}, handle)
    argv = ["import", "conceptgraphs", source, "--out", tmp_path / "s", "--encoder", "minilm:x"]
    assert "is not numeric" in error_of(argv, capsys)


def test_gzip_bomb_stops_at_the_cap(tmp_path, monkeypatch):
    import ashita.adapters.conceptgraphs as cg

    bomb = tmp_path / "bomb.pkl.gz"
    with gzip.open(bomb, "wb") as handle:
        handle.write(b"\x80\x04" + b"\0" * (8 << 20))
    assert bomb.stat().st_size < 100_000
    monkeypatch.setattr(cg, "MAX_MAP_BYTES", 2 << 20)
    with pytest.raises(FormatError, match="decompresses to more than 2097152 bytes"):
        cg.load_pickle_safely(bomb, limit=cg.MAX_MAP_BYTES)
    zeros = tmp_path / "zeros.pkl.gz"
    with gzip.open(zeros, "wb") as handle:
        handle.write(b"\0" * (8 << 20))
    with pytest.raises(FormatError, match="not a pickle"):  # after the first chunk, not 8 MB
        cg.load_pickle_safely(zeros)


def test_features_scaled_by_1e38_give_the_same_similarities(prims):
    from ashita.backends.embedding import make_encoder, normalise_rows
    from ashita.hierarchy.wordbank import WordBank

    scaled = (prims.features.astype(np.float64) * 1e38 / np.abs(prims.features).max()).astype(
        np.float32
    )
    assert np.all(np.isfinite(scaled))
    np.testing.assert_allclose(normalise_rows(scaled), normalise_rows(prims.features), atol=1e-6)
    bank = WordBank.build(make_encoder(prims.encoder))
    scaled_nearest, nearest = bank.nearest(scaled[:5], 2), bank.nearest(prims.features[:5], 2)
    assert [[n for n, _ in row] for row in scaled_nearest] == [
        [n for n, _ in row] for row in nearest
    ]
    np.testing.assert_allclose(
        [[s for _, s in row] for row in scaled_nearest],
        [[s for _, s in row] for row in nearest],
        atol=1e-5,
    )


# ------------------------------------------------------------------------------ paths


@pytest.mark.parametrize("where", ["absolute", "dotdot", "symlink"])
def test_features_path_is_confined_to_the_scene_folder(tmp_path, scene_dir, capsys, where):
    outside = tmp_path / "secret.npy"
    np.save(outside, np.load(scene_dir / "features.npy"))
    name = {"absolute": str(outside), "dotdot": "../secret.npy", "symlink": "link.npy"}[where]
    if where == "symlink":
        (scene_dir / "link.npy").symlink_to(outside)
    edit_scene(scene_dir, lambda d: d.update(features=name))
    err = error_of(ground_argv(scene_dir, tmp_path), capsys)
    assert {"absolute": "absolute path", "dotdot": "may not leave", "symlink": "outside"}[
        where
    ] in err
    assert len(load_scene(scene_dir, allow_outside=True)) > 0  # the explicit option allows it


def test_unusable_files_are_named_for_what_they_are(tmp_path, scene_dir):
    target = scene_dir / "scene.json"
    target.unlink()
    target.symlink_to("/dev/null")
    with pytest.raises(FormatError, match="is a device"):
        load_scene(scene_dir)
    target.unlink()
    target.symlink_to(scene_dir)
    with pytest.raises(FormatError, match="is a folder"):
        load_scene(scene_dir)
    target.unlink()
    target.symlink_to(target)
    with pytest.raises(FormatError, match="symlink loop"):
        load_scene(scene_dir)
    target.unlink()
    target.symlink_to(tmp_path / "gone.json")
    with pytest.raises(FormatError, match="symlink to a missing"):
        load_scene(scene_dir)
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(FormatError, match="FIFO"):
        read_json(tmp_path / "fifo")


# ------------------------------------------------------------------------------ printing


def test_control_characters_are_neutralised():
    assert terminal_safe("a\x1b]0;pwned\x07b\x1b[2J\r\u202e") == (
        "a\\x1b]0;pwned\\x07b\\x1b[2J\\x0d\\u202e"
    )
    assert terminal_safe("line\nnext", newlines=False) == "line\\nnext"


def test_escape_sequences_in_tasks_and_paths_never_reach_the_terminal(tmp_path, scene_dir, capsys):
    task = "\x1b]0;owned\x07clean the sink\x1b[2J"
    argv = ["run", scene_dir, "--task", task, "--out", tmp_path / "o", "--iterations", "1"]
    assert main([str(a) for a in argv]) == 0
    captured = capsys.readouterr()
    assert "\x1b" not in captured.out + captured.err and "\x07" not in captured.out
    assert "\\x1b]0;owned\\x07clean the sink" in captured.out
    err = error_of(["ground", tmp_path / "evil\x1b[2J", tmp_path / "h.json", "--out", "o"], capsys)
    assert "\x1b" not in err and "evil\\x1b[2J" in err


def test_wordllama_import_leaves_the_root_logger_alone():
    code = (
        "import logging; from ashita.backends.embedding import make_encoder; make_encoder(); "
        "root = logging.getLogger(); print(len(root.handlers), root.level)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["0", str(logging.WARNING)]


def test_broken_pipe_is_quiet(tmp_path):
    rows = 3000
    problem = {"relevance": [[0.5, 0.5]] * rows, "chain": [], "beta": 5, "max_iters": 20}
    path = write_json(tmp_path / "p.json", problem)
    proc = subprocess.Popen(
        [sys.executable, "-m", "ashita.cli.main", "hib", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.read(10)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert err == ""


def test_sparkdsg_file_follows_the_umask(tmp_path):
    pytest.importorskip("spark_dsg")
    from ashita.adapters.spark_dsg import save_dsg
    from ashita.data import SceneGraph

    previous = os.umask(0o022)
    try:
        save_dsg(SceneGraph(nodes=()), None, tmp_path / "g.sparkdsg")
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "g.sparkdsg").stat().st_mode) == 0o644


# ------------------------------------------------------------------------------ output sets


def test_a_failed_rerun_leaves_the_earlier_set_whole(tmp_path, scene_dir, monkeypatch):
    out = tmp_path / "o"
    argv = [str(a) for a in ground_argv(scene_dir, tmp_path, "--iterations", "1")]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    check_manifest(out)

    import ashita.viz.page

    def broken(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ashita.viz.page, "write_page", broken)
    assert main(argv) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".o.")) == []


def test_out_holding_other_files_is_refused_and_kept(tmp_path, scene_dir, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert "holds 'notes.txt'" in error_of(ground_argv(scene_dir, tmp_path), capsys)
    assert (out / "notes.txt").read_text() == "mine"


def test_view_refuses_a_mixed_set(tmp_path, scene_dir, capsys):
    out = tmp_path / "o"
    assert main([str(a) for a in ground_argv(scene_dir, tmp_path, "--iterations", "1")]) == 0
    doc = json.loads((out / "scene_graph.json").read_text())
    doc["scene"] = "another run"
    (out / "scene_graph.json").write_text(json.dumps(doc))
    assert "mixed or modified" in error_of(["view", out], capsys)
    assert json.loads((out / MANIFEST).read_text())["format"] == "ashita.outputs/1"


def test_bench_names_failed_cells_and_exits_1(tmp_path, capsys, monkeypatch):
    from ashita.cli.bench import failure_exit

    errors = [
        {"method": "broken", "case": "house0-gt", "mode": "grounding", "error": "no\nitems", "crashed": False}
    ]  # fmt: skip
    assert failure_exit([], tmp_path) == 0
    assert failure_exit(errors, tmp_path) == 1
    err = capsys.readouterr().err
    assert "1 cell(s) failed" in err and "broken on house0-gt (grounding): no items" in err


# ------------------------------------------------------------------------------ view --serve


def test_view_serve_fails_fast_on_a_bad_host_or_port(tmp_path, capsys):
    import time

    start = time.perf_counter()
    assert "not an IP address" in error_of(
        ["view", tmp_path, "--serve", "--host", "999.1.1.1"], capsys
    )
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        err = error_of(["view", tmp_path, "--serve", "--host", "127.0.0.1", "--port", port], capsys)
    assert "cannot listen there" in err
    assert time.perf_counter() - start < 10


def test_out_that_cannot_be_created_fails_before_the_run(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    err = error_of(["demo", "--out", tmp_path / "file" / "sub" / "o", "--quiet"], capsys)
    assert "cannot be created" in err and "is not a folder" in err


def test_newer_config_dataclasses_check_their_values(tmp_path, capsys):
    from ashita.backends.llm.offline import OfflineConfig
    from ashita.hierarchy.absence import AbsenceConfig

    with pytest.raises(ConfigError, match="margin"):
        AbsenceConfig(margin=float("nan"))
    with pytest.raises(ConfigError, match="confident_match"):
        OfflineConfig(confident_match=(0.7, 0.3, 0.1))
    assert "--preset must not be empty" in error_of(
        ["demo", "--out", tmp_path / "o", "--preset", " "], capsys
    )
