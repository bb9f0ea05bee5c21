"""`ashita hib` on the packaged tutorial problem, and its one-line errors."""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from ashita.cli.main import main

TUTORIAL = resources.files("ashita.ib") / "examples" / "tutorial.json"


def write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def tutorial() -> dict:
    return json.loads(TUTORIAL.read_text())


def test_tutorial_file_holds_the_paper_tables():
    # The paper's tables, as printed there: columns = the conditioning variable.
    o_x = [
        [0.7, 0.6, 0.1, 0.1, 0.1],
        [0.1, 0.1, 0.1, 0.1, 0.6],
        [0.1, 0.2, 0.1, 0.1, 0.2],
        [0.1, 0.1, 0.7, 0.7, 0.1],
    ]
    u_o = [[0.8, 0.2, 0.1, 0.1], [0.1, 0.7, 0.1, 0.1], [0.1, 0.1, 0.8, 0.8]]
    t_u = [[0.9, 0.1, 0.2], [0.1, 0.9, 0.8]]
    problem = tutorial()
    np.testing.assert_array_equal(np.transpose(problem["relevance"]), o_x)
    np.testing.assert_array_equal(np.transpose(problem["chain"][0]), u_o)
    np.testing.assert_array_equal(np.transpose(problem["chain"][1]), t_u)
    assert problem["beta"] == 100


def test_hib_writes_the_tutorial_solution(tmp_path):
    out = tmp_path / "sub" / "out.json"
    assert main(["hib", str(TUTORIAL), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["converged"] and result["monotone"]
    assert len(result["objective"]) == result["iterations"]
    assert [level["assignment"] for level in result["levels"]] == [
        [0, 1, 2, 2, 4],
        [0, 0, 2, 2, 4],
        [0, 0, 2, 2, 2],
    ]
    items = np.array(result["levels"][0]["p_s_given_prev"])
    assert items.shape == (5, 5)  # every cluster of the initialisation is a column
    np.testing.assert_allclose(items.sum(axis=1), 1.0)
    assert [p.name for p in out.parent.iterdir()] == ["out.json"]  # no temporary left


def test_hib_prints_to_stdout_and_beta_overrides(tmp_path, capsys):
    assert main(["hib", str(TUTORIAL), "--beta", "0", "--kl", "textbook", "--no-merge"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["config"]["beta"] == 0.0 and result["config"]["kl_direction"] == "textbook"
    # beta = 0: every member gets the prior, so all rows of a level are equal.
    for level in result["levels"]:
        rows = np.array(level["p_s_given_prev"])
        np.testing.assert_allclose(rows, np.tile(rows[0], (rows.shape[0], 1)), atol=1e-12)


def test_hib_plain_ib_with_prior_and_settings(tmp_path, capsys):
    problem = {
        "relevance": [[0.9, 0.1], [0.8, 0.2], [0.1, 0.9]],
        "chain": [],
        "beta": 30,
        "p_x": [0.5, 0.25, 0.25],
        "min_iters": 3,
        "max_iters": 7,
        "tol": 0.0,
    }
    path = str(write(tmp_path / "p.json", problem))
    assert main(["hib", path, "--stop-rule", "strict"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["iterations"] == 7 and not result["converged"] and len(result["levels"]) == 1
    assert result["config"]["stop_rule"] == "strict"


def test_hib_sparse_output_holds_the_dense_entries_above_the_threshold(tmp_path, capsys):
    rng = np.random.default_rng(3)
    relevance = rng.dirichlet(np.full(4, 0.3), size=30)
    problem = {"relevance": relevance.tolist(), "chain": [[[1, 0], [0, 1], [1, 0], [0, 1]]]}
    path = str(write(tmp_path / "p.json", {**problem, "beta": 8}))
    assert main(["hib", path]) == 0
    dense = json.loads(capsys.readouterr().out)
    assert main(["hib", path, "--sparse", "1e-6"]) == 0
    compact = json.loads(capsys.readouterr().out)
    for full, small in zip(dense["levels"], compact["levels"], strict=True):
        matrix = np.array(full["p_s_given_prev"])
        form = small["p_s_given_prev"]
        assert form["format"] == "factored" and form["shape"] == list(matrix.shape)
        active = np.zeros(form["active_shape"])
        active[form["rows"], form["cols"]] = form["values"]
        group, share = np.array(form["group"]), np.array(form["share"])
        rebuilt = np.where(group >= 0, active[form["member_row"]][:, group] * share, 0.0)
        np.testing.assert_allclose(rebuilt, matrix, rtol=0, atol=1e-6 * active.shape[1])
        np.testing.assert_array_equal(rebuilt[matrix > 1e-6], matrix[matrix > 1e-6])
        assert small["assignment"] == full["assignment"]
    assert main(["hib", path, "--sparse", "2"]) != 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"relevance": None}, "missing key 'relevance'"),
        ({"chain": None}, "missing key 'chain'"),
        ({"beta": None}, "missing key 'beta'"),
        ({"relevance": [[0.5, 0.5], [1.0]]}, "not a rectangular matrix"),
        ({"relevance": [0.5, 0.5]}, "must be a matrix"),
        ({"chain": [[[1.0, 0.0]]]}, "chain\\[0\\] has shape"),
        ({"relevance": [[0.5, 0.6, 0.1, -0.2]] * 5}, "negative"),
        ({"beta": "high"}, "'beta' must be a finite number"),
        ({"max_iters": 2.5}, "'max_iters' must be a finite integer"),
        ({"min_iters": 0}, "min_iters"),
        ({"p_x": [1, 0]}, "p_x has shape"),
        ({"betta": 3}, "unknown keys \\['betta'\\]"),
    ],
)
def test_hib_malformed_problem_is_one_line_error(tmp_path, capsys, change, message):
    problem = tutorial()
    for key, value in change.items():
        if value is None:
            del problem[key]
        else:
            problem[key] = value
    path = write(tmp_path / "bad.json", problem)
    out = tmp_path / "out.json"
    assert main(["hib", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"ashita: error: {path}:") and "\n" not in err
    assert re.search(message, err), err
    assert not out.exists()


def test_hib_not_json_and_nan(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{relevance: oops")
    assert main(["hib", str(bad)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    problem = tutorial()
    problem["relevance"][0][0] = float("nan")
    bad.write_text(json.dumps(problem))  # json writes NaN, which Python reads back
    assert main(["hib", str(bad)]) == 2
    assert "NaN" in capsys.readouterr().err
    assert main(["hib", str(TUTORIAL), "--beta", "-1"]) == 2
    assert "--beta" in capsys.readouterr().err
