"""Kill tests (issue 14): a run killed at any moment leaves its --out as the earlier complete set
(or absent), never a mix, and no temporary files once the kill is SIGTERM/SIGINT (after SIGKILL the
next run into the same place removes the leftovers)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ashita.data.outputs import MANIFEST, check_manifest
from scene_fixtures import kitchen_bathroom, write_scene_by_hand
from test_cli_commands import HIERARCHY, write_json

# Runs `ashita ground ...` with the viewer page stalled: MARK appears once the first output files
# of the run are written into the temporary folder, so a kill then lands in the middle of the set.
STALLED = """
import os, sys, time
import ashita.viz.page as page
real = page.write_page
def stalled(*args, **kwargs):
    open(os.environ["MARK"], "w").close()
    time.sleep(float(os.environ.get("STALL", "60")))
    return real(*args, **kwargs)
page.write_page = stalled
from ashita.cli.main import main
sys.exit(main(sys.argv[1:]))
"""
# what the `ashita` console script runs
ENTRY_POINT = "import sys; from ashita.cli.main import main; sys.exit(main(sys.argv[1:]))"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill")
    write_scene_by_hand(kitchen_bathroom()[0], root / "scene")
    return root / "scene", write_json(root / "h.json", HIERARCHY)


def ground(inputs, out: Path, *extra: str) -> list[str]:
    scene, hierarchy = inputs
    return ["ground", str(scene), str(hierarchy), "--out", str(out), "--quiet", *extra]


def start(argv: list[str], mark: Path, stall: float = 60.0) -> subprocess.Popen:
    env = {**os.environ, "MARK": str(mark), "STALL": str(stall)}
    return subprocess.Popen(
        [sys.executable, "-c", STALLED, *argv], env=env, stderr=subprocess.PIPE, text=True
    )


def wait_for(mark: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not mark.exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the run never reached its outputs"
        time.sleep(0.05)


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def snapshot(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_killed_first_run_leaves_nothing(inputs, tmp_path, sig):
    out = tmp_path / "out"
    proc = start(ground(inputs, out, "--iterations", "1"), tmp_path / "mark")
    wait_for(tmp_path / "mark", proc)
    proc.send_signal(sig)
    assert proc.wait(timeout=60) == 130
    assert not out.exists()
    assert leftovers(out) == []


def test_killed_rerun_keeps_the_earlier_set_whole_and_sigkill_leftovers_go(inputs, tmp_path):
    out = tmp_path / "out"
    first = start(ground(inputs, out, "--iterations", "1"), tmp_path / "mark0", stall=0)
    assert first.wait(timeout=300) == 0, first.stderr.read()
    check_manifest(out)
    before = snapshot(out)
    # a second run with other settings, SIGKILLed in the middle of writing its set
    proc = start(ground(inputs, out, "--iterations", "2"), tmp_path / "mark1")
    wait_for(tmp_path / "mark1", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert snapshot(out) == before  # not one file of the killed run
    check_manifest(out)
    assert leftovers(out)  # SIGKILL leaves its temporary folder ...
    again = start(ground(inputs, out, "--iterations", "2"), tmp_path / "mark2", stall=0)
    assert again.wait(timeout=300) == 0, again.stderr.read()
    assert leftovers(out) == []  # ... which the next run into the same place removes
    check_manifest(out)
    config = json.loads((out / "config.json").read_text())
    assert config["pipeline"]["iterations"] == 2
    assert json.loads((out / MANIFEST).read_text())["command"] == "ground"


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0])
def test_kill_at_any_moment(inputs, tmp_path, delay):
    """SIGTERM after a fixed delay (anywhere in the run): the folder is absent or whole."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-c", ENTRY_POINT, *ground(inputs, out, "--iterations", "1")],
        stderr=subprocess.PIPE,
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=120)
    # -15: killed while Python was still importing, before ashita's handler was installed
    assert code in (0, 130, -signal.SIGTERM)
    assert leftovers(out) == []
    if out.exists():
        check_manifest(out)
        assert (out / MANIFEST).is_file()
