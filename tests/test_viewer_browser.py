"""The viewer page in a real headless browser (Debian chromium): it runs, draws every node, no JS error."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from ashita.viz.page import write_page

try:
    from test_viz import EXPECTED, sample_scene
except ImportError:  # tests collected as a package
    from tests.test_viz import EXPECTED, sample_scene


def _chromium() -> str | None:
    if os.access("/usr/bin/chromium", os.X_OK):
        return "/usr/bin/chromium"
    return shutil.which("chromium") or shutil.which("chromium-browser")


CHROMIUM = _chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium not installed (apt-get install -y chromium)"
)


def run_chromium(
    tmp_path: Path, page: Path, *extra: str, url_suffix: str = "", size: str = "1280,800"
) -> str:
    """Run headless chromium offline on `page`; return its stdout."""
    args = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=2000",
        f"--window-size={size}",
        *extra,
        page.resolve().as_uri() + url_suffix,
    ]
    done = subprocess.run(args, capture_output=True, text=True, timeout=90, check=False)
    assert done.returncode == 0, f"chromium failed ({done.returncode}): {done.stderr[-2000:]}"
    return done.stdout


def viewer_status(dom: str) -> dict:
    match = re.search(r'<pre id="ashita-status"[^>]*>(.*?)</pre>', dom, re.S)
    assert match, "status element missing from the DOM"
    return json.loads(html.unescape(match.group(1)))


def run_driven(tmp_path: Path, page: Path, script: str) -> tuple[dict, Any]:
    """Run `page` with `script` added at the end of its body; it writes JSON into the element
    `ashita-probe`. Returns the page's status (checked ok) and that JSON."""
    driven = tmp_path / "driven.html"
    probe = '<pre id="ashita-probe" hidden></pre>'
    text = page.read_text(encoding="utf-8").replace("</body>", f"{script}{probe}\n</body>")
    driven.write_text(text, encoding="utf-8")
    dom = run_chromium(tmp_path, driven, "--dump-dom")
    status = viewer_status(dom)
    assert status["ok"], status
    found = re.search(r'<pre id="ashita-probe" hidden="">(.*?)</pre>', dom, re.S)
    assert found, "probe element missing from the DOM"
    return status, json.loads(html.unescape(found.group(1)))


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    graph, hierarchy, prims = sample_scene()
    path = tmp_path_factory.mktemp("viewer") / "viewer.html"
    write_page(path, graph, hierarchy, prims, "ashita · flat")
    return path


def test_page_runs_and_draws_every_node(tmp_path, page):
    status = viewer_status(run_chromium(tmp_path, page, "--dump-dom"))
    assert status["errors"] == [] and status["ok"], status
    assert status["nodeCounts"] == EXPECTED
    # the initial view frames the whole scene, so every node is on screen
    assert status["drawnNodes"] == sum(EXPECTED.values())
    assert status["frames"] >= 1 and status["selected"] == []


# drives the page as a user would: hover a task node, click it, drag to orbit, wheel to zoom
INTERACTION = """
<script>
setTimeout(function () {
  var api = window.ashitaViewer, canvas = document.getElementById("view");
  var box = canvas.getBoundingClientRect(), out = {};
  var at = api.screenOf("n:t0");
  function fire(type, x, y, extra) {
    var init = { clientX: box.left + x, clientY: box.top + y, bubbles: true, pointerId: 1, button: 0, buttons: 1 };
    for (var k in extra || {}) init[k] = extra[k];
    canvas.dispatchEvent(type === "wheel" ? new WheelEvent(type, init) : new PointerEvent(type, init));
  }
  fire("pointermove", at[0] + 1, at[1], { buttons: 0 });
  out.tip = document.getElementById("tip").textContent;
  fire("pointerdown", at[0], at[1]);
  fire("pointerup", at[0], at[1]);
  out.selected = document.querySelector(".entry.selected").textContent;
  fire("pointerdown", 300, 300);
  fire("pointermove", 420, 330);
  fire("pointerup", 420, 330);
  fire("wheel", 300, 300, { deltaY: 400 });
  setTimeout(function () {
    out.moved = api.screenOf("n:t0");
    out.before = at;
    out.frames = api.frames;
    out.drawn = api.drawnNodes;
    document.getElementById("ashita-probe").textContent = JSON.stringify(out);
  }, 200);
}, 100);
</script>
"""


def test_page_hover_click_orbit_zoom(tmp_path, page):
    status, probe = run_driven(tmp_path, page, INTERACTION)
    assert "prepare for dinner" in probe["tip"] and "confidence 0.900" in probe["tip"]
    assert "prepare for dinner" in probe["selected"]
    assert status["selected"] == ["n:t0"]
    assert probe["frames"] >= 2 and probe["moved"] != probe["before"]
    assert 0 < probe["drawn"] <= sum(EXPECTED.values())


def test_page_selects_from_url_hash(tmp_path, page):
    status = viewer_status(run_chromium(tmp_path, page, "--dump-dom", url_suffix="#select=t1.s0"))
    assert status["ok"], status
    assert status["selected"] == ["n:t1.s0"]
    assert status["drawnNodes"] == sum(EXPECTED.values())  # dimmed nodes are still drawn


def test_page_reports_script_errors(tmp_path, page):
    broken = tmp_path / "broken.html"
    broken.write_text(
        page.read_text(encoding="utf-8").replace(
            "function drawNodes() {", "function drawNodes() { undefinedCall();", 1
        ),
        encoding="utf-8",
    )
    status = viewer_status(run_chromium(tmp_path, broken, "--dump-dom"))
    assert not status["ok"]
    assert any("undefinedCall" in e for e in status["errors"])


def test_page_screenshot(tmp_path, page):
    shot = tmp_path / "viewer.png"
    run_chromium(tmp_path, page, f"--screenshot={shot}")
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (1280, 800)
    keep = os.environ.get("ASHITA_VIEWER_SCREENSHOT")
    if keep:
        shutil.copyfile(shot, keep)


@pytest.mark.parametrize("size", ["1000,700", "1600,900"])
def test_page_readable_at_two_window_sizes(tmp_path, page, size):
    """The legend covers no node, no two labels overlap, a label's full text is on hover."""
    status = viewer_status(run_chromium(tmp_path, page, "--dump-dom", size=size))
    assert status["ok"], status
    assert status["legendHits"] == 0, status
    assert status["labels"]["overlaps"] == 0, status
    assert status["labels"]["labelled"] >= 1
    # the tree arrangement: item -> subtask -> task edges never cross on screen
    assert status["crossings"]["stacked"] == 0, status
    assert status["labels"]["unlabelled"] == 0, status  # every label fits this small scene
    shot = tmp_path / f"viewer-{size.replace(',', 'x')}.png"
    run_chromium(tmp_path, page, f"--screenshot={shot}", size=size)
    data = shot.read_bytes()
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert f"{width},{height}" == size
    keep = os.environ.get("ASHITA_VIEWER_SCREENSHOT_DIR")
    if keep:
        shutil.copyfile(shot, Path(keep) / shot.name)


# the crossing count of a view: counted once the view is still, reused by a redraw in the same
# view (a selection), counted once for a whole orbit, the same again back at home
SETTLING = """
<script>
(function () {
  var api = window.ashitaViewer, canvas = document.getElementById("view"), out = {};
  var box = canvas.getBoundingClientRect(), x = 300;
  function status() { return JSON.parse(document.getElementById("ashita-status").textContent); }
  function fire(type, px) {
    canvas.dispatchEvent(new PointerEvent(type, {
      clientX: box.left + px, clientY: box.top + 300, bubbles: true, pointerId: 1, button: 0,
      buttons: 1 }));
  }
  function note(name) {
    var s = status();
    out[name] = { crossings: s.crossings, counts: api.crossingCounts, frames: s.frames,
                  selected: s.selected };
  }
  var steps = [
    [300, function () { note("home"); api.select("t1.s0"); }],
    [100, function () { note("selected"); fire("pointerdown", x); }],
  ];
  for (var k = 0; k < 5; k++) steps.push([60, function () { x += 40; fire("pointermove", x); }]);
  steps.push([0, function () { note("moving"); fire("pointerup", x); }]);
  steps.push([400, function () { note("orbit"); api.reset(); note("reset"); }]);
  steps.push([300, function () {
    note("back");
    document.getElementById("ashita-probe").textContent = JSON.stringify(out);
  }]);
  function run(k) {
    if (k < steps.length) setTimeout(function () { steps[k][1](); run(k + 1); }, steps[k][0]);
  }
  run(0);
})();
</script>
"""


def test_crossings_are_counted_once_per_settled_view(tmp_path, page):
    _, seen = run_driven(tmp_path, page, SETTLING)
    home, selected, moving, orbit = seen["home"], seen["selected"], seen["moving"], seen["orbit"]
    assert home["counts"] == 1 and home["crossings"]["stacked"] == 0, seen
    # a selection redraws in the same view: the count is reused, not made again
    assert selected["selected"] == ["n:t1.s0"] and selected["frames"] > home["frames"], seen
    assert selected["crossings"] == home["crossings"] and selected["counts"] == 1, seen
    # while the view moves there is no count yet; the orbit's end view is counted once
    assert moving["frames"] >= selected["frames"] + 3 and moving["crossings"] is None, seen
    assert orbit["counts"] == 2 and orbit["crossings"] is not None, seen
    # the home view again: not counted at once, then counted, as at the start
    assert seen["reset"]["crossings"] is None and seen["reset"]["counts"] == 2, seen
    assert seen["back"]["counts"] == 3 and seen["back"]["crossings"] == home["crossings"], seen


# clicks a task's entry in the side panel: its branch (subtasks, items) is marked in the panel
BRANCH = """
<script>
setTimeout(function () {
  document.querySelector("li.task > .entry").click();
  var marked = Array.prototype.map.call(
    document.querySelectorAll(".entry.inbranch"), function (e) { return e.textContent; });
  document.getElementById("ashita-probe").textContent = JSON.stringify(marked);
}, 100);
</script>
"""


def test_click_on_a_task_highlights_its_branch(tmp_path, page):
    _, marked = run_driven(tmp_path, page, BRANCH)
    assert len(marked) >= 2 and any("prepare for dinner" in m for m in marked)
