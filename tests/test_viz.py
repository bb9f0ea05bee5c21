"""Viewer page: embedded data, offline-ness, layout, and the `ashita view` command."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from ashita.cli.main import main
from ashita.data import (
    Grounding,
    Item,
    Layer,
    PrimitiveSet,
    SceneGraph,
    SceneNode,
    Subtask,
    Task,
    TaskHierarchy,
    save_hierarchy,
    save_scene,
    save_scene_graph,
)
from ashita.errors import BackendError
from ashita.viz.layout import LayoutConfig, _spread, home_axes, layout_scene, tree_positions
from ashita.viz.page import render_page, view_data, write_page

# primitive id -> (label, centre, extent): a small flat, 8 m x 6 m, z up
SCENE = {
    0: ("dining table", (2.0, 2.0, 0.38), (1.6, 0.9, 0.76)),
    1: ("plate", (1.7, 2.0, 0.78), (0.26, 0.26, 0.03)),
    2: ("plate", (2.3, 2.0, 0.78), (0.26, 0.26, 0.03)),
    3: ("fork", (1.5, 2.1, 0.77), (0.2, 0.03, 0.02)),
    4: ("chair", (1.4, 1.3, 0.45), (0.5, 0.5, 0.9)),
    5: ("chair", (2.6, 2.7, 0.45), (0.5, 0.5, 0.9)),
    6: ("stove", (0.5, 4.8, 0.45), (0.6, 0.6, 0.9)),
    7: ("pot", (0.5, 4.8, 1.0), (0.3, 0.3, 0.2)),
    8: ("kitchen counter", (1.5, 5.4, 0.45), (1.6, 0.6, 0.9)),
    9: ("sink", (6.8, 1.0, 0.8), (0.5, 0.4, 0.2)),
    10: ("sponge", (6.5, 1.0, 0.92), (0.1, 0.07, 0.04)),
    11: ("towel", (7.6, 0.4, 1.1), (0.4, 0.05, 0.6)),
    12: ("sofa", (5.0, 4.5, 0.4), (2.0, 0.9, 0.8)),
    13: ("tv", (5.0, 5.8, 1.2), (1.2, 0.1, 0.7)),
    14: ("plant", (7.5, 5.5, 0.6), (0.4, 0.4, 1.2)),
}

# entity id -> (layer, name, parent entity, primitives): the scene graph above the primitives
GRAPH = {
    "t0": (Layer.TASKS, "prepare for dinner", None, ()),
    "t0.s0": (Layer.SUBTASKS, "set the table", "t0", ()),
    "t0.s0.i0": (Layer.ITEMS, "plate", "t0.s0", (1, 2)),
    "t0.s0.i1": (Layer.ITEMS, "fork", "t0.s0", (3,)),
    "t0.s1": (Layer.SUBTASKS, "cook pasta", "t0", ()),
    "t0.s1.i0": (Layer.ITEMS, "pot", "t0.s1", (7,)),
    "t0.s1.i1": (Layer.ITEMS, "stove", "t0.s1", (6,)),
    "t1": (Layer.TASKS, "quick bathroom cleaning", None, ()),
    "t1.s0": (Layer.SUBTASKS, "wipe the sink", "t1", ()),
    "t1.s0.i0": (Layer.ITEMS, "sponge", "t1.s0", (10,)),
    "t1.s0.i1": (Layer.ITEMS, "sink", "t1.s0", (9,)),
    "t1.s1": (Layer.SUBTASKS, "hang a fresh towel", "t1", ()),
    "t1.s1.i0": (Layer.ITEMS, "towel", "t1.s1", (11,)),
    # the null task's branch: the viewer leaves it out
    "null": (Layer.TASKS, "null task", None, ()),
    "null.s0": (Layer.SUBTASKS, "null subtask", "null", ()),
    "null.s0.i1": (Layer.ITEMS, "thing", "null.s0", (12,)),
}
UNGROUNDED_ITEM = ("t1.s0.i2", "bleach")  # in the hierarchy, not in the graph


def sample_scene() -> tuple[SceneGraph, TaskHierarchy, PrimitiveSet]:
    """The scene graph, grounded hierarchy and primitives of the test flat."""
    ids = np.array(sorted(SCENE), dtype=np.int64)
    centers = np.array([SCENE[k][1] for k in ids], dtype=np.float64)
    extents = np.array([SCENE[k][2] for k in ids], dtype=np.float64)
    rng = np.random.default_rng(0)
    features = rng.normal(size=(len(ids), 8)).astype(np.float32)
    prims = PrimitiveSet(
        ids=ids,
        centers=centers,
        extents=extents,
        features=features,
        encoder="test:random8",
        name="flat",
        labels=tuple(SCENE[k][0] for k in ids),
    )
    row = {int(p): k for k, p in enumerate(ids)}

    prim_ids_of: dict[str, tuple[int, ...]] = {}
    for entity in reversed(list(GRAPH)):  # children before parents
        layer, _, _, prim_ids = GRAPH[entity]
        kids = [e for e, spec in GRAPH.items() if spec[2] == entity]
        prim_ids_of[entity] = (
            prim_ids if layer == Layer.ITEMS else tuple(p for k in kids for p in prim_ids_of[k])
        )

    nodes: list[SceneNode] = []
    groundings: dict[str, Grounding] = {}
    for entity, (layer, name, parent, _) in GRAPH.items():
        rows = [row[p] for p in prim_ids_of[entity]]
        lo, hi = (
            (centers - extents / 2)[rows].min(axis=0),
            (centers + extents / 2)[rows].max(axis=0),
        )
        center = tuple(centers[rows].mean(axis=0).tolist())
        extent = tuple((hi - lo).tolist())
        confidence = 0.9 - 0.05 * len(nodes)
        nodes.append(
            SceneNode(
                id=f"n:{entity}",
                layer=layer,
                name=name,
                center=center,
                extent=extent,
                confidence=confidence,
                entity=entity,
                parent=None if parent is None else f"n:{parent}",
            )
        )
        groundings[entity] = Grounding(
            center=center,
            extent=extent,
            radius=1.0,
            confidence=confidence,
            primitives=prim_ids_of[entity],
        )
    for entity, (layer, _, _, prim_ids) in GRAPH.items():
        if layer == Layer.ITEMS:
            for p in prim_ids:
                k = row[p]
                nodes.append(
                    SceneNode(
                        id=f"p{p}",
                        layer=Layer.PRIMITIVES,
                        name=SCENE[p][0],
                        center=tuple(centers[k].tolist()),
                        extent=tuple(extents[k].tolist()),
                        confidence=0.8,
                        parent=f"n:{entity}",
                        primitive_id=p,
                    )
                )
    graph = SceneGraph(nodes=tuple(nodes), scene="flat", encoder="test:random8")

    def items_of(sub_id: str) -> tuple[Item, ...]:
        items = [
            Item(id=e, name=GRAPH[e][1], grounding=groundings[e])
            for e in GRAPH
            if GRAPH[e][2] == sub_id
        ]
        if sub_id == "t1.s0":
            items.append(Item(id=UNGROUNDED_ITEM[0], name=UNGROUNDED_ITEM[1]))
        return tuple(items)

    tasks = tuple(
        Task(
            id=t,
            description=GRAPH[t][1],
            grounding=groundings[t],
            subtasks=tuple(
                Subtask(id=s, description=GRAPH[s][1], grounding=groundings[s], items=items_of(s))
                for s in GRAPH
                if GRAPH[s][2] == t
            ),
        )
        for t in ("t0", "t1")
    )
    hierarchy = TaskHierarchy(tasks=tasks).with_null_task()
    return graph, hierarchy, prims


def write_outputs(folder: Path, scene_in: str = "scene") -> Path:
    """An output folder as `ashita run` leaves it; the scene inside it or named by config.json."""
    graph, hierarchy, prims = sample_scene()
    folder.mkdir(parents=True, exist_ok=True)
    save_hierarchy(hierarchy, folder / "hierarchy.json")
    save_scene_graph(graph, folder / "scene_graph.json")
    if scene_in == "scene":
        save_scene(prims, folder / "scene")
    elif scene_in == "config":
        save_scene(prims, folder.parent / "elsewhere")
        (folder / "config.json").write_text(json.dumps({"scene_dir": "../elsewhere", "beta": 10.0}))
    return folder


def embedded_data(page: str) -> dict:
    match = re.search(
        r'<script type="application/json" id="ashita-data">(.*?)</script>', page, re.S
    )
    assert match, "no embedded data"
    return json.loads(match.group(1))


EXPECTED = {"primitives": len(SCENE), "items": 7, "subtasks": 4, "tasks": 2}


def test_page_embeds_counts_and_tree():
    graph, hierarchy, prims = sample_scene()
    data = embedded_data(render_page(graph, hierarchy, prims, "flat viewer"))
    assert data["format"] == "ashita.viewer/1"
    assert data["counts"] == EXPECTED
    assert data["omittedNull"] == 4  # null task, subtask, item and the primitive under it
    by_layer = {layer: [n for n in data["nodes"] if n["layer"] == layer] for layer in EXPECTED}
    assert {n["primitiveId"] for n in by_layer["primitives"] if n["inGraph"]} == {
        1,
        2,
        3,
        6,
        7,
        9,
        10,
        11,
    }
    # the sofa belonged to the null branch: it is drawn, but faint and without an edge
    sofa = next(n for n in by_layer["primitives"] if n["primitiveId"] == 12)
    assert not sofa["inGraph"] and sofa["parent"] is None
    assert all(n["entity"] is None or not n["entity"].startswith("null") for n in data["nodes"])
    # the tree lists both tasks, without the null task, and marks the bleach as ungrounded
    assert [t["entity"] for t in data["tree"]] == ["t0", "t1"]
    wipe = data["tree"][1]["children"][0]
    marks = {i["text"]: (i["grounded"], i["nodes"]) for i in wipe["children"]}
    assert marks == {
        "sponge": (True, ["n:t1.s0.i0"]),
        "sink": (True, ["n:t1.s0.i1"]),
        "bleach": (False, []),
    }


def test_page_edges_run_child_to_parent_up_the_layers():
    graph, hierarchy, prims = sample_scene()
    data = embedded_data(render_page(graph, hierarchy, prims, "t"))
    nodes = {n["id"]: n for n in data["nodes"]}
    order = ["primitives", "items", "subtasks", "tasks"]
    edges = [(n, nodes[n["parent"]]) for n in nodes.values() if n["parent"] is not None]
    assert len(edges) == 8 + 7 + 4
    for child, parent in edges:
        assert order.index(parent["layer"]) == order.index(child["layer"]) + 1


def test_layout_stacks_layers_above_scene_top():
    graph, hierarchy, prims = sample_scene()
    layout = layout_scene(graph, prims, hierarchy, LayoutConfig(layer_gap=2.0))
    top = float(prims.maxs[:, 2].max())
    assert layout.layer_heights["top"] == pytest.approx(top)
    assert [layout.layer_heights[k] for k in ("items", "subtasks", "tasks")] == pytest.approx(
        [top + 2, top + 4, top + 6]
    )
    centred = layout_scene(graph, prims, hierarchy, LayoutConfig(layer_gap=2.0, arrange="centres"))
    for node, other in zip(layout.nodes, centred.nodes, strict=True):
        assert node.id == other.id and node.center == other.center
        if node.layer == Layer.PRIMITIVES:
            assert node.position == node.center == other.position
        else:
            assert other.position[:2] == node.center[:2]  # "centres": above its primitives
            for n in (node, other):
                assert n.position[2] == pytest.approx(layout.layer_heights[n.layer.label])
    # automatic gap: 0.3 of the longer horizontal side, x from the stove (0.2) to the towel (7.8)
    auto = layout_scene(graph, prims, hierarchy)
    assert auto.layer_heights["items"] - top == pytest.approx(0.3 * 7.6)


def test_page_is_offline_and_escapes_text():
    graph, hierarchy, prims = sample_scene()
    title = "</script><script>alert(1)</script> & co"
    page = render_page(graph, hierarchy, prims, title)
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)\s*=", page, re.I)
    assert "http://" not in page and "https://" not in page
    assert page.count("</script>") == 3  # error hook, data, viewer
    assert embedded_data(page)["title"] == title
    assert "<title>&lt;/script&gt;" in page
    assert 'id="ashita-status"' in page and "window.ashitaViewer" in page


def test_page_without_hierarchy_or_primitives():
    graph, _, _ = sample_scene()
    data = embedded_data(render_page(graph, None, None, "bare"))
    assert data["counts"] == {"primitives": 8, "items": 7, "subtasks": 4, "tasks": 2}
    assert not data["hasHierarchy"]
    # without the hierarchy, the tree comes from the graph; the null branch is still left out
    assert [t["text"] for t in data["tree"]] == ["prepare for dinner", "quick bathroom cleaning"]
    assert [len(t["children"]) for t in data["tree"]] == [2, 2]
    empty = embedded_data(render_page(SceneGraph(nodes=()), None, None, "empty"))
    assert empty["counts"] == {"primitives": 0, "items": 0, "subtasks": 0, "tasks": 0}


def test_write_page_is_atomic(tmp_path):
    graph, hierarchy, prims = sample_scene()
    out = tmp_path / "v" / "viewer.html"
    write_page(out, graph, hierarchy, prims, "x")
    assert embedded_data(out.read_text(encoding="utf-8"))["counts"] == EXPECTED
    assert [p.name for p in out.parent.iterdir()] == ["viewer.html"]


@pytest.mark.parametrize("scene_in", ["scene", "config", "none"])
def test_cli_view_writes_page(tmp_path, capsys, scene_in):
    folder = write_outputs(tmp_path / "out", scene_in)
    assert main(["view", str(folder)]) == 0
    page = folder / "viewer.html"
    assert capsys.readouterr().out.strip() == str(page)
    counts = embedded_data(page.read_text(encoding="utf-8"))["counts"]
    assert counts["primitives"] == (8 if scene_in == "none" else len(SCENE))
    assert counts["tasks"] == 2


def test_cli_view_bad_input(tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing")]) == 2
    assert "output folder not found" in capsys.readouterr().err
    folder = write_outputs(tmp_path / "out")
    (folder / "scene_graph.json").write_text('{"format": "ashita.scene_graph/0"}')
    assert main(["view", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ashita: error: ") and "scene_graph.json" in err and "\n" not in err
    folder = write_outputs(tmp_path / "out2", "none")
    (folder / "config.json").write_text(json.dumps({"scene_dir": "nowhere"}))
    assert main(["view", str(folder)]) == 2
    assert "config.json" in capsys.readouterr().err


def test_serve_builds_viser_scene():
    pytest.importorskip("viser")
    from ashita.viz.serve import start_server

    graph, hierarchy, prims = sample_scene()
    server, handles = start_server(graph, hierarchy, prims, host="127.0.0.1", port=0)
    try:
        assert server.get_port() > 0
        assert handles.counts == {
            "primitives": len(SCENE),
            "items": 7,
            "subtasks": 4,
            "tasks": 2,
            "edges": 19,
        }
    finally:
        server.stop()


def test_serve_without_viser_names_the_extra(monkeypatch):
    import builtins

    from ashita.viz import serve

    real_import = builtins.__import__

    def no_viser(name, *args, **kwargs):
        if name == "viser" or name.startswith("viser."):
            raise ImportError("No module named 'viser'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_viser)
    graph, hierarchy, prims = sample_scene()
    with pytest.raises(BackendError, match=r"pip install 'ashita\[viewer\]'"):
        serve.start_server(graph, hierarchy, prims, port=0)


def test_view_data_is_json_serialisable_and_compact():
    graph, hierarchy, prims = sample_scene()
    text = json.dumps(view_data(graph, hierarchy, prims, "t"), allow_nan=False)
    assert len(text) < 20_000


def test_tree_arrangement_keeps_the_hierarchy_free_of_crossings():
    graph, hierarchy, prims = sample_scene()
    layout = layout_scene(graph, prims, hierarchy)
    right, away = home_axes()
    nodes = {n.id: n for n in layout.nodes}
    along = {i: float(np.asarray(n.position[:2]) @ right) for i, n in nodes.items()}
    stacked = [n for n in layout.nodes if n.layer != Layer.PRIMITIVES]
    # one row per layer (one depth) ...
    depths = {round(float(np.asarray(n.position[:2]) @ away), 9) for n in stacked}
    assert len(depths) == 1
    # ... in which no two item -> subtask or subtask -> task edges cross: children keep together
    edges = [(n.id, n.parent) for n in stacked if n.parent is not None]
    assert len(edges) == 7 + 4
    for c1, p1 in edges:
        for c2, p2 in edges:
            if nodes[p1].layer == nodes[p2].layer and p1 != p2:
                assert (along[c1] - along[c2]) * (along[p1] - along[p2]) >= 0, (c1, p1, c2, p2)
    # the nodes of a row keep apart (the scene's width / their count)
    for layer in (Layer.ITEMS, Layer.SUBTASKS, Layer.TASKS):
        row = sorted(along[n.id] for n in stacked if n.layer == layer)
        assert all(b - a > 0.05 for a, b in zip(row, row[1:], strict=False))


def test_spread_keeps_order_and_gap_closest_to_wanted():
    assert _spread([0.0, 5.0], 1.0) == [0.0, 5.0]  # already apart
    assert _spread([1.0, 1.0, 1.0], 1.0) == pytest.approx([0.0, 1.0, 2.0])  # centred on 1
    out = _spread([0.0, 0.2, 3.0], 1.0)
    assert out == pytest.approx([-0.4, 0.6, 3.0])
    with pytest.raises(ValueError):
        LayoutConfig(arrange="spiral")


def test_tree_arrangement_swaps_siblings_when_barycentres_mislead():
    # subtask A's items sit at 0, 0, 0 and 10 along the view's horizontal (barycentre 2.5),
    # subtask B's one item at 2 (barycentre 2): barycentre order B, A crosses 3 item -> primitive
    # edges (B's line over A's three at 0); A, B crosses 1 (A's line to 10 over B's)
    right, _ = home_axes()

    def node(nid, layer, a, parent=None):
        xy = a * right
        return SceneNode(
            nid,
            layer,
            nid,
            (float(xy[0]), float(xy[1]), 0.5),
            (0.2, 0.2, 0.2),
            1.0,
            None if layer == Layer.PRIMITIVES else nid,
            parent,
        )

    nodes = [
        node("t", Layer.TASKS, 0.0),
        node("A", Layer.SUBTASKS, 0.0, "t"),
        node("B", Layer.SUBTASKS, 0.0, "t"),
        node("b", Layer.ITEMS, 2.0, "B"),
        node("pb", Layer.PRIMITIVES, 2.0, "b"),
    ]
    for k, a in enumerate([0.0, 0.0, 0.0, 10.0]):
        nodes += [node(f"a{k}", Layer.ITEMS, a, "A"), node(f"pa{k}", Layer.PRIMITIVES, a, f"a{k}")]
    along = {i: float(np.asarray(xy) @ right) for i, xy in tree_positions(nodes).items()}
    assert along["A"] < along["B"] and max(along[f"a{k}"] for k in range(4)) < along["b"]


def test_cli_view_arrange_centres_puts_nodes_above_their_primitives(tmp_path, capsys):
    folder = write_outputs(tmp_path / "out", "scene")
    pages = {}
    for arrange in ("tree", "centres"):
        assert main(["view", str(folder), "--arrange", arrange]) == 0
        pages[arrange] = embedded_data((folder / "viewer.html").read_text(encoding="utf-8"))
    capsys.readouterr()
    for arrange, data in pages.items():
        stacked = [n for n in data["nodes"] if n["layer"] != "primitives"]
        above = all(n["pos"][:2] == n["center"][:2] for n in stacked)
        assert above == (arrange == "centres"), arrange


def test_kind_confidence_is_shown_in_the_tree_and_on_the_page(capsys):
    from dataclasses import replace

    from ashita.cli.common import print_hierarchy

    graph, hierarchy, prims = sample_scene()
    task = next(t for t in hierarchy.tasks if t.id == "t1")
    sub = task.subtasks[0]
    sponge = replace(sub.items[0], grounding=replace(sub.items[0].grounding, kind_confidence=0.87))
    sub = replace(sub, items=(sponge, *sub.items[1:]))
    task = replace(task, subtasks=(sub, *task.subtasks[1:]))
    hierarchy = replace(
        hierarchy, tasks=tuple(task if t.id == "t1" else t for t in hierarchy.tasks)
    )
    data = embedded_data(render_page(graph, hierarchy, prims, "kind"))
    items = {i["text"]: i for i in data["tree"][1]["children"][0]["children"]}
    assert items["sponge"]["kind_confidence"] == 0.87
    assert items["sink"]["kind_confidence"] is None
    print_hierarchy(hierarchy, prims)
    out = capsys.readouterr().out.splitlines()
    sponge_line = next(ln for ln in out if "sponge  @" in ln)
    sink_line = next(ln for ln in out if "sink  @" in ln)
    assert "kind 0.87" in sponge_line and "kind" not in sink_line.split("conf")[1]
