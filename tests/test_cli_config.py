"""The config tree: flags generated from the dataclasses, presets, `--config FILE`, exclusive modes."""

from __future__ import annotations

import argparse
import json
import typing
from dataclasses import dataclass, field, fields, is_dataclass
from enum import Enum
from pathlib import Path

import pytest

from ashita.cli.flags import (
    ALIASES,
    Settings,
    add_config_options,
    flag_name,
    resolve_settings,
    settings_leaves,
)
from ashita.cli.main import main
from ashita.config_tree import field_docs, from_json, get_path, leaves, to_json, with_overrides
from ashita.errors import AshitaError
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from scene_fixtures import kitchen_bathroom, write_scene_by_hand

# --------------------------------------------------------------------------------------------------
# The walker on a tiny hand-made tree


class Colour(str, Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    size: int = 3
    """How many."""
    scale: float | None = 0.5
    """A scale; None turns it off."""


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    """The name."""
    inner: Inner = field(default_factory=Inner)
    """The inner part."""
    colour: Colour = Colour.RED
    pair: tuple[float, float] = (1.0, 2.0)
    """Two numbers."""


def test_walker_lists_every_leaf_with_its_docstring():
    found = {leaf.dotted: leaf for leaf in leaves(Outer())}
    assert list(found) == ["name", "inner.size", "inner.scale", "colour", "pair"]
    assert found["inner.scale"].doc == "A scale; None turns it off."
    assert found["colour"].doc == ""  # a field without a docstring
    assert found["pair"].value == (1.0, 2.0)
    assert field_docs(Outer)["inner"] == "The inner part."


def test_json_round_trip_and_overrides():
    changed = with_overrides(
        Outer(), {("inner", "scale"): None, ("colour",): Colour.BLUE, ("pair",): (3.0, 4.0)}
    )
    assert changed.inner == Inner(3, None) and changed.colour is Colour.BLUE
    text = json.loads(json.dumps(to_json(changed)))
    assert text == {
        "name": "x",
        "inner": {"size": 3, "scale": None},
        "colour": "blue",
        "pair": [3.0, 4.0],
    }
    assert from_json(Outer, text) == changed
    assert from_json(Outer, {}) == Outer()  # absent keys keep their defaults


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ({"nmae": "y"}, "unknown setting nmae"),
        ({"inner": {"size": 2.5}}, "inner.size: expected an integer"),
        ({"inner": {"size": True}}, "inner.size: expected an integer"),
        ({"colour": "green"}, "'green' is not one of red, blue"),
        ({"pair": [1.0]}, "expected 2 values"),
        ({"inner": 3}, "expected an object"),
    ],
)
def test_from_json_refuses_bad_settings_by_name(obj, message):
    with pytest.raises(AshitaError, match=message):
        from_json(Outer, obj)


# --------------------------------------------------------------------------------------------------
# The real tree: every setting is a documented flag


def _config_classes(cls: type) -> list[type]:
    out = [cls]
    for tp in typing.get_type_hints(cls).values():
        if isinstance(tp, type) and is_dataclass(tp):
            out += _config_classes(tp)
    return out


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="t")
    add_config_options(parser)
    return parser


def test_every_field_of_every_config_class_is_a_documented_flag():
    n_fields = 0
    for cls in _config_classes(Settings):
        hints = typing.get_type_hints(cls)
        n_fields += sum(1 for f in fields(cls) if not is_dataclass(hints[f.name]))
    all_leaves = settings_leaves()
    assert len(all_leaves) == n_fields > 50
    options = set(_parser()._option_string_actions)
    for leaf in all_leaves:
        assert leaf.doc, f"{leaf.dotted} has no docstring: write one under the field"
        assert flag_name(leaf.path) in options, leaf.dotted


SAMPLE_VALUES = {
    "models.encoder": "minilm:all-MiniLM-L6-v2",
    "models.llm": "ollama:llama3.1",
    "models.llm_base_url": "http://localhost:8080/v1",
}
"""Settings whose values have a form (specs, URLs): a valid non-default value each."""


def _other_value(leaf):
    """A benign non-default value of a setting, and the command-line words that set it."""
    tp, value = leaf.type, leaf.value
    if leaf.dotted in SAMPLE_VALUES:
        new = SAMPLE_VALUES[leaf.dotted]
        return new, [flag_name(leaf.path), str(new)]
    if tp is bool:
        return (not value), [flag_name(leaf.path, negative=value)]
    inner = typing.get_args(tp)[0] if type(None) in typing.get_args(tp) else tp
    if value is None:
        new = {float: 0.5, int: 2, str: "x", Path: Path("/tmp/x")}[inner]
        return new, [flag_name(leaf.path), str(new)]
    if isinstance(value, Enum):
        new = next(m for m in type(value) if m is not value)
        return new, [flag_name(leaf.path), new.value]
    if isinstance(value, bool):
        raise AssertionError(leaf)
    if isinstance(value, int):
        return value + 1, [flag_name(leaf.path), str(value + 1)]
    if isinstance(value, float):
        return value / 2, [flag_name(leaf.path), repr(value / 2)]
    if isinstance(value, str):
        return value + "x", [flag_name(leaf.path), value + "x"]
    if isinstance(value, tuple):
        new = tuple(v / 2 for v in value)
        return new, [flag_name(leaf.path), *map(repr, new)]
    raise AssertionError(f"no test value for {leaf.dotted} of type {tp}")


def _needs(leaf) -> list[str]:
    """Flags a setting needs beside it to be expressible (the exclusive modes)."""
    if leaf.path == ("pipeline", "scene", "top_down"):
        return ["--grounding", "paper"]
    return []


@pytest.mark.parametrize("leaf", settings_leaves(), ids=lambda leaf: leaf.dotted)
def test_each_flag_sets_its_setting_and_round_trips_through_json(leaf):
    value, words = _other_value(leaf)
    args = _parser().parse_args([*words, *_needs(leaf)])
    settings = resolve_settings(args, None)
    assert get_path(settings, leaf.path) == value
    saved = json.loads(json.dumps(to_json(settings)))
    assert from_json(Settings, saved) == settings


def test_aliases_name_real_settings():
    by_path = {leaf.path for leaf in settings_leaves()}
    assert all(alias.path in by_path for alias in ALIASES)
    args = _parser().parse_args(["--beta", "3", "--similarity-threshold", "-1", "--llm", "x:y"])
    settings = resolve_settings(args, None)
    assert settings.pipeline.scene.bottom_up.hib.beta == 3.0
    assert settings.pipeline.scene.bottom_up.similarity_threshold is None
    assert settings.models.llm == "x:y"


def test_presets_are_the_registered_pipeline_methods():
    from ashita.eval.methods import METHODS

    args = _parser().parse_args(["--preset", "no-top-down"])
    settings = resolve_settings(args, None)
    assert settings.pipeline == METHODS["no-top-down"].predict.config
    assert not settings.pipeline.scene.top_down
    args = _parser().parse_args(["--preset", "ashita-paper", "--beta", "5"])
    pipeline = resolve_settings(args, None).pipeline
    assert pipeline.scene.grounding is GroundingStrategy.PAPER
    assert pipeline.scene.bottom_up.hib.beta == 5.0  # flags override the preset
    with pytest.raises(AshitaError, match="unknown preset 'flat-sg-llm'"):
        resolve_settings(_parser().parse_args(["--preset", "flat-sg-llm"]), None)


# --------------------------------------------------------------------------------------------------
# Exclusive modes: a setting that would be ignored cannot be expressed


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["--no-top-down"], "ablation of the paper grounding"),
        (["--scene.no-top-down", "--grounding", "context"], "ablation of the paper grounding"),
        (["--grounding", "paper", "--scene.context.sigma", "2"], r"scene\.context\.sigma"),
        (["--no-refinement", "--item-threshold", "0.5"], "no effect without refinement"),
    ],
)
def test_settings_of_the_other_mode_are_refused(words, message):
    with pytest.raises(AshitaError, match=message):
        resolve_settings(_parser().parse_args(words), None)


def test_the_dataclasses_refuse_them_too():
    with pytest.raises(AshitaError):
        SceneUpdateConfig(top_down=False)
    assert not SceneUpdateConfig(grounding=GroundingStrategy.PAPER, top_down=False).top_down


# --------------------------------------------------------------------------------------------------
# End to end: ablation switches take effect; --config reproduces a run byte for byte

TASKS = ["prepare for dinner", "clean the bathroom"]


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    prims, _ = kitchen_bathroom()
    path = tmp_path_factory.mktemp("cfg") / "scene"
    write_scene_by_hand(prims, path)
    return path


def _run(scene_dir: Path, out: Path, *words: str) -> int:
    return main(
        [
            "run",
            str(scene_dir),
            *[a for t in TASKS for a in ("--task", t)],
            "--out",
            str(out),
            "--quiet",
            *words,
        ]
    )


def _outputs(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def test_config_file_reproduces_a_run_byte_for_byte(tmp_path, scene_dir):
    first = tmp_path / "first"
    assert (
        _run(
            scene_dir, first, "--grounding", "paper", "--beta", "8", "--offline.tie-margin", "0.05"
        )
        == 0
    )
    saved = json.loads((first / "config.json").read_text())
    assert saved["pipeline"]["scene"]["bottom_up"]["hib"]["beta"] == 8.0
    assert saved["offline"]["tie_margin"] == 0.05 and saved["models"]["llm"] == "offline"
    again = tmp_path / "again"
    assert (
        main(["run", "--config", str(first / "config.json"), "--out", str(again), "--quiet"]) == 0
    )
    assert _outputs(again) == _outputs(first)
    # a flag beside --config overrides the saved setting
    other = tmp_path / "other"
    assert (
        main(
            [
                "run",
                "--config",
                str(first / "config.json"),
                "--out",
                str(other),
                "--quiet",
                "--beta",
                "9",
            ]
        )
        == 0
    )
    assert (
        json.loads((other / "config.json").read_text())["pipeline"]["scene"]["bottom_up"]["hib"][
            "beta"
        ]
        == 9.0
    )


def test_config_file_of_another_command_or_with_a_preset_is_refused(tmp_path, scene_dir, capsys):
    first = tmp_path / "first"
    assert _run(scene_dir, first) == 0
    capsys.readouterr()
    assert main(["demo", "--config", str(first / "config.json"), "--out", str(tmp_path / "d")]) == 2
    assert "not of `ashita demo`" in capsys.readouterr().err
    assert (
        main(
            [
                "run",
                "--config",
                str(first / "config.json"),
                "--preset",
                "ashita",
                "--out",
                str(tmp_path / "e"),
            ]
        )
        == 2
    )
    assert "give one" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"command": "run", "pipeline": {"scene": {"sigma": 1}}}))
    assert main(["run", "--config", str(bad), "--out", str(tmp_path / "f")]) == 2
    assert "unknown setting sigma" in capsys.readouterr().err


STAGES = {
    "recursive-ib": ("ashita.hierarchy.bottom_up", "_recursive_ib"),
    "spatial priors": ("ashita.pipeline", "item_spatial_priors"),
    "refinement": ("ashita.pipeline", "refine_hierarchy"),
    "top-down pruning": ("ashita.hierarchy.scene_update", "top_down_prune"),
}
SWITCHES = {
    "--solver recursive-ib": ("recursive-ib", True),
    "--no-spatial-update": ("spatial priors", False),
    "--no-refinement": ("refinement", False),
    "--no-top-down": ("top-down pruning", False),
}


@pytest.mark.parametrize("grounding", ["context", "paper"])
@pytest.mark.parametrize("switch", list(SWITCHES))
def test_each_ablation_switch_takes_effect_or_is_refused(
    tmp_path, scene_dir, grounding, switch, monkeypatch, capsys
):
    import importlib

    calls = dict.fromkeys(STAGES, 0)
    for stage, (module_name, name) in STAGES.items():
        module = importlib.import_module(module_name)
        original = getattr(module, name)

        def counted(*args, _stage=stage, _original=original, **kwargs):
            calls[_stage] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)
    assert _run(scene_dir, tmp_path / "base", "--grounding", grounding) == 0
    base_calls = dict(calls)
    calls.update(dict.fromkeys(STAGES, 0))
    code = _run(scene_dir, tmp_path / "ablated", "--grounding", grounding, *switch.split())
    if grounding == "context" and switch == "--no-top-down":
        # context grounding has no top-down pruning: the switch is refused, not ignored
        assert base_calls["top-down pruning"] == 0
        assert code == 2 and "ablation of the paper grounding" in capsys.readouterr().err
        return
    assert code == 0
    stage, runs = SWITCHES[switch]
    if runs:
        assert base_calls[stage] == 0 and calls[stage] > 0
    else:
        assert base_calls[stage] > 0 and calls[stage] == 0
    saved = json.loads((tmp_path / "ablated" / "config.json").read_text())["pipeline"]
    assert saved != json.loads((tmp_path / "base" / "config.json").read_text())["pipeline"]
