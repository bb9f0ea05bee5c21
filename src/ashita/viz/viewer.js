// ashita viewer: a compact canvas-2D renderer of the task-driven 3D scene graph (no dependencies).
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("ashita-data").textContent);
  var statusEl = document.getElementById("ashita-status");
  var errors = window.__ashitaErrors || [];
  var stage = document.getElementById("stage");
  var canvas = document.getElementById("view");
  var ctx = canvas.getContext("2d");
  var tip = document.getElementById("tip");

  var STACKED = ["items", "subtasks", "tasks"];
  var RADIUS = { items: 5, subtasks: 7, tasks: 9 };
  var FONT = "system-ui, -apple-system, 'Segoe UI', Roboto, 'DejaVu Sans', sans-serif";
  var NEAR = 0.05;
  var BOX_EDGES = [[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

  // ---------- data ----------
  var nodes = data.nodes;
  var byId = {};
  var children = {};
  var counts = { primitives: 0, items: 0, subtasks: 0, tasks: 0 };
  nodes.forEach(function (n) {
    byId[n.id] = n;
    counts[n.layer] += 1;
    if (n.layer === "primitives") {
      n.corners = [];
      for (var k = 0; k < 8; k++) {
        n.corners.push([
          n.center[0] + (k & 1 ? 0.5 : -0.5) * n.extent[0],
          n.center[1] + (k & 2 ? 0.5 : -0.5) * n.extent[1],
          n.center[2] + (k & 4 ? 0.5 : -0.5) * n.extent[2],
        ]);
      }
    }
  });
  nodes.forEach(function (n) {
    if (n.parent && byId[n.parent]) (children[n.parent] = children[n.parent] || []).push(n.id);
    else n.parent = null;
  });
  var stacked = nodes.filter(function (n) { return n.layer !== "primitives"; });
  var boxes = nodes.filter(function (n) { return n.layer === "primitives"; });
  var edges = nodes.filter(function (n) { return n.parent; });

  function rgb(hex) {
    var v = parseInt(hex.slice(1), 16);
    return [(v >> 16) & 255, (v >> 8) & 255, v & 255];
  }
  var RGB = {};
  Object.keys(data.colors).forEach(function (k) { RGB[k] = rgb(data.colors[k]); });
  function rgba(layer, a) { var c = RGB[layer]; return "rgba(" + c[0] + "," + c[1] + "," + c[2] + "," + a + ")"; }
  function esc(s) {
    return String(s).replace(/[&<>"']/g, function (c) {
      return { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c];
    });
  }
  function fmt(v, d) { return Number(v).toFixed(d === undefined ? 2 : d); }

  // ---------- camera ----------
  var HOME = data.home;  // the layout's home view (viz.layout HOME_YAW, HOME_PITCH)
  var cam = { yaw: HOME.yaw, pitch: HOME.pitch, dist: 10, target: [0, 0, 0], fov: (40 * Math.PI) / 180 };
  var home = null;
  var V = { W: 1, H: 1, dpr: 1, f: 1, eye: [0, 0, 0], right: [1, 0, 0], up: [0, 0, 1], fwd: [0, 1, 0] };

  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function normalize(a) { var l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }

  function bounds() {
    var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    function take(p) { for (var i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); } }
    nodes.forEach(function (n) { if (n.corners) n.corners.forEach(take); else take(n.pos); });
    if (!nodes.length) { lo = [-1, -1, -1]; hi = [1, 1, 1]; }
    return { lo: lo, hi: hi };
  }
  var B = bounds();

  // home view: fixed orientation, target and distance chosen so that everything fits with a margin
  function fit() {
    home = { yaw: HOME.yaw, pitch: HOME.pitch, dist: 1, target: [0, 1, 2].map(function (i) { return (B.lo[i] + B.hi[i]) / 2; }) };
    var pts = [];
    nodes.forEach(function (n) { if (n.corners) pts.push.apply(pts, n.corners); else pts.push(n.pos); });
    if (!pts.length) pts = [B.lo, B.hi];
    var tanY = Math.tan(cam.fov / 2) * 0.86, tanX = tanY * (V.W / V.H) * 0.9;
    for (var pass = 0; pass < 3; pass++) {
      reset();
      cam.dist = 0;
      updateView();
      // camera-frame offsets from the target; at distance d a point's depth is z0 + d
      var d = 0.5, sx = [Infinity, -Infinity], sy = [Infinity, -Infinity];
      var rel = pts.map(function (p) { return toCam(p); });
      rel.forEach(function (c) {
        d = Math.max(d, Math.abs(c[0]) / tanX - c[2], Math.abs(c[1]) / tanY - c[2]);
      });
      rel.forEach(function (c) {
        sx = [Math.min(sx[0], c[0] / (c[2] + d)), Math.max(sx[1], c[0] / (c[2] + d))];
        sy = [Math.min(sy[0], c[1] / (c[2] + d)), Math.max(sy[1], c[1] / (c[2] + d))];
      });
      home.dist = d;
      // shift the target so the projected extent is centred (a pan at the target's depth)
      var mx = ((sx[0] + sx[1]) / 2) * d, my = ((sy[0] + sy[1]) / 2) * d;
      for (var i = 0; i < 3; i++) home.target[i] += mx * V.right[i] + my * V.up[i];
    }
    reset();
  }
  function reset() {
    cam.yaw = home.yaw; cam.pitch = home.pitch; cam.dist = home.dist; cam.target = home.target.slice();
  }
  function updateView() {
    var cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    var back = [cp * Math.cos(cam.yaw), cp * Math.sin(cam.yaw), sp];
    V.eye = [0, 1, 2].map(function (i) { return cam.target[i] + cam.dist * back[i]; });
    V.fwd = [-back[0], -back[1], -back[2]];
    V.right = normalize(cross(V.fwd, [0, 0, 1]));
    V.up = cross(V.right, V.fwd);
    V.f = V.H / 2 / Math.tan(cam.fov / 2);
  }
  function toCam(p) {
    var d0 = p[0] - V.eye[0], d1 = p[1] - V.eye[1], d2 = p[2] - V.eye[2];
    return [
      d0 * V.right[0] + d1 * V.right[1] + d2 * V.right[2],
      d0 * V.up[0] + d1 * V.up[1] + d2 * V.up[2],
      d0 * V.fwd[0] + d1 * V.fwd[1] + d2 * V.fwd[2],
    ];
  }
  function screen(c) { return [V.W / 2 + (V.f * c[0]) / c[2], V.H / 2 - (V.f * c[1]) / c[2], c[2]]; }
  function project(p) { var c = toCam(p); return c[2] > NEAR ? screen(c) : null; }
  // a world segment into the current path, clipped at the near plane
  function segment(a, b) {
    var ca = toCam(a), cb = toCam(b);
    if (ca[2] <= NEAR && cb[2] <= NEAR) return;
    if (ca[2] < NEAR || cb[2] < NEAR) {
      var t = (NEAR - ca[2]) / (cb[2] - ca[2]);
      var m = [ca[0] + t * (cb[0] - ca[0]), ca[1] + t * (cb[1] - ca[1]), NEAR];
      if (ca[2] < NEAR) ca = m; else cb = m;
    }
    var sa = screen(ca), sb = screen(cb);
    ctx.moveTo(sa[0], sa[1]);
    ctx.lineTo(sb[0], sb[1]);
  }

  // ---------- selection ----------
  var selected = null; // {ids: {nodeId: true} (ringed), focus: {nodeId: true} (not dimmed), entry: element}
  function lineage(ids) {
    var focus = {};
    ids.forEach(function (id) {
      for (var p = id; p; p = byId[p] && byId[p].parent) focus[p] = true;
      var stack = [id];
      while (stack.length) {
        var q = stack.pop();
        focus[q] = true;
        (children[q] || []).forEach(function (c) { stack.push(c); });
      }
    });
    return focus;
  }
  function markBranch(focus) {
    Object.keys(entries).forEach(function (entity) { entries[entity].classList.remove("inbranch"); });
    if (!focus) return;
    Object.keys(focus).forEach(function (id) {
      var n = byId[id];
      if (n && n.entity && entries[n.entity]) entries[n.entity].classList.add("inbranch");
    });
  }
  function select(ids, entry) {
    if (selected && selected.entry) selected.entry.classList.remove("selected");
    markBranch(null);
    if (!ids || !ids.length) { selected = null; requestDraw(); return; }
    var ring = {};
    ids.forEach(function (id) { ring[id] = true; });
    selected = { ids: ring, focus: lineage(ids), entry: entry || null };
    markBranch(selected.focus);
    if (entry) {
      entry.classList.add("selected");
      if (entry.scrollIntoView) entry.scrollIntoView({ block: "nearest" });
    }
    requestDraw();
  }
  function dim(id) { return selected && !selected.focus[id]; }

  // ---------- drawing ----------
  var frames = 0, drawnNodes = 0, picks = [], pending = false;

  function niceStep(span) {
    var raw = span / 12, p = Math.pow(10, Math.floor(Math.log10(raw || 1)));
    var m = raw / p;
    return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
  }
  function drawGrid() {
    var lo = data.sceneMin, hi = data.sceneMax, z = data.layerHeights.floor;
    var step = niceStep(Math.max(hi[0] - lo[0], hi[1] - lo[1], 1));
    var x0 = Math.floor(lo[0] / step - 1) * step, x1 = Math.ceil(hi[0] / step + 1) * step;
    var y0 = Math.floor(lo[1] / step - 1) * step, y1 = Math.ceil(hi[1] / step + 1) * step;
    ctx.beginPath();
    for (var x = x0; x <= x1 + 1e-9; x += step) segment([x, y0, z], [x, y1, z]);
    for (var y = y0; y <= y1 + 1e-9; y += step) segment([x0, y, z], [x1, y, z]);
    ctx.strokeStyle = "rgba(40,50,70,0.07)";
    ctx.lineWidth = 1;
    ctx.stroke();
  }
  function drawLayerPlanes() {
    planeNames = [];
    var lo = data.sceneMin, hi = data.sceneMax;
    var pad = 0.06 * Math.max(hi[0] - lo[0], hi[1] - lo[1], 1);
    STACKED.forEach(function (layer) {
      if (!counts[layer]) return;
      var z = data.layerHeights[layer];
      var quad = [[lo[0] - pad, lo[1] - pad, z], [hi[0] + pad, lo[1] - pad, z], [hi[0] + pad, hi[1] + pad, z], [lo[0] - pad, hi[1] + pad, z]];
      var pts = quad.map(project);
      if (pts.some(function (p) { return !p; })) return;
      ctx.beginPath();
      pts.forEach(function (p, i) { if (i) ctx.lineTo(p[0], p[1]); else ctx.moveTo(p[0], p[1]); });
      ctx.closePath();
      ctx.fillStyle = rgba(layer, 0.045);
      ctx.fill();
      ctx.strokeStyle = rgba(layer, 0.28);
      ctx.lineWidth = 1;
      ctx.setLineDash([5, 4]);
      ctx.stroke();
      ctx.setLineDash([]);
      // name the plane beside its left-most corner, outside it where there is room (drawn over
      // the nodes with a halo, drawPlaneNames, so that a row's first node does not hide it)
      var corner = pts.reduce(function (a, b) { return b[0] < a[0] ? b : a; });
      ctx.font = "600 11px " + FONT;
      var w = ctx.measureText(layer).width;
      var x = corner[0] - 8 - w >= 4 ? corner[0] - 8 - w : Math.max(4, corner[0] + 10);
      planeNames.push({ layer: layer, x: x, y: corner[1] + 4 });
    });
  }
  var planeNames = [];
  function drawPlaneNames() {
    ctx.font = "600 11px " + FONT;
    ctx.lineJoin = "round";
    planeNames.forEach(function (p) {
      ctx.lineWidth = 3;
      ctx.strokeStyle = "rgba(255,255,255,0.9)";
      ctx.strokeText(p.layer, p.x, p.y);
      ctx.fillStyle = rgba(p.layer, 0.8);
      ctx.fillText(p.layer, p.x, p.y);
    });
  }
  function drawBoxes() {
    // one path per style keeps thousands of boxes cheap
    // primitives under an item are drawn bright; the others (in the graph or not) faint
    var styles = [
      { test: function (n) { return !n.parent; }, color: rgba("primitives", selected ? 0.1 : 0.22), width: 1 },
      { test: function (n) { return n.parent && dim(n.id); }, color: rgba("primitives", 0.2), width: 1 },
      { test: function (n) { return n.parent && !dim(n.id); }, color: rgba("primitives", 0.95), width: 1.5 },
    ];
    styles.forEach(function (s) {
      ctx.beginPath();
      boxes.forEach(function (n) {
        if (!s.test(n)) return;
        BOX_EDGES.forEach(function (e) { segment(n.corners[e[0]], n.corners[e[1]]); });
      });
      ctx.strokeStyle = s.color;
      ctx.lineWidth = s.width;
      ctx.stroke();
    });
  }
  function drawEdges() {
    ["items", "subtasks", "tasks"].forEach(function (layer) {
      [false, true].forEach(function (hot) {
        ctx.beginPath();
        var any = false;
        edges.forEach(function (n) {
          var p = byId[n.parent];
          if (p.layer !== layer) return;
          var isHot = !!(selected && selected.focus[n.id] && selected.focus[p.id]);
          if (isHot !== hot) return;
          segment(n.pos, p.pos);
          any = true;
        });
        if (!any) return;
        ctx.strokeStyle = hot ? rgba(layer, 0.95) : rgba(layer, selected ? 0.1 : 0.45);
        ctx.lineWidth = hot ? 2.2 : 1.2;
        ctx.stroke();
      });
    });
  }
  function drawNodes() {
    picks = [];
    drawnNodes = 0;
    var margin = 24;
    function visible(s) { return s && s[0] > -margin && s[0] < V.W + margin && s[1] > -margin && s[1] < V.H + margin; }
    boxes.forEach(function (n) {
      var s = project(n.pos);
      if (!visible(s)) return;
      drawnNodes += 1;
      var xs = [], ys = [];
      n.corners.forEach(function (c) { var q = project(c); if (q) { xs.push(q[0]); ys.push(q[1]); } });
      picks.push({ node: n, x: s[0], y: s[1], r: 4, box: xs.length ? [Math.min.apply(null, xs), Math.min.apply(null, ys), Math.max.apply(null, xs), Math.max.apply(null, ys)] : null });
      if (n.parent) {
        ctx.beginPath();
        ctx.arc(s[0], s[1], 2.2, 0, 2 * Math.PI);
        ctx.fillStyle = rgba("primitives", dim(n.id) ? 0.25 : 1);
        ctx.fill();
      }
    });
    var shown = [];
    stacked.forEach(function (n) {
      var s = project(n.pos);
      if (!visible(s)) return;
      drawnNodes += 1;
      var scale = Math.max(0.7, Math.min(1.6, home.dist / s[2]));
      shown.push({ node: n, x: s[0], y: s[1], depth: s[2], r: RADIUS[n.layer] * scale });
    });
    shown.sort(function (a, b) { return b.depth - a.depth; });
    shown.forEach(function (d) {
      var n = d.node, faded = dim(n.id);
      ctx.beginPath();
      ctx.arc(d.x, d.y, d.r, 0, 2 * Math.PI);
      ctx.fillStyle = rgba(n.layer, faded ? 0.2 : 1);
      ctx.fill();
      ctx.lineWidth = 1.5;
      ctx.strokeStyle = faded ? "rgba(255,255,255,0.4)" : "#fff";
      ctx.stroke();
      if (selected && selected.ids[n.id]) {
        ctx.beginPath();
        ctx.arc(d.x, d.y, d.r + 3.5, 0, 2 * Math.PI);
        ctx.lineWidth = 2;
        ctx.strokeStyle = "#1f2430";
        ctx.stroke();
      }
      picks.push(d);
    });
    drawPlaneNames();
    drawLabels(shown);
  }
  var labelPicks = [], labelStats = { labelled: 0, unlabelled: 0, overlaps: 0 };
  function drawLabels(shown) {
    // obstacles: every drawn disc and the legend; labels are tried at 8 directions around their
    // node at growing distances (a leader line joins a distant label to its node); a label that
    // finds no free spot is left out (the tooltip names it) unless it is a task or selected
    var placed = shown.map(function (d) { return [d.x - d.r, d.y - d.r, d.x + d.r, d.y + d.r, d.node.id]; });
    var legend = legendRect();
    if (legend) placed.push(legend.concat([null]));
    var order = { tasks: 0, subtasks: 1, items: 2 };
    var labelItems = counts.items <= 60;
    labelPicks = [];
    labelStats = { labelled: 0, unlabelled: 0, overlaps: 0, byLayer: {} };
    function tally(layer, shownOrNot) {
      var t = labelStats.byLayer[layer] = labelStats.byLayer[layer] || { shown: 0, hoverOnly: 0 };
      t[shownOrNot] += 1;
    }
    function free(rect, own) {
      return !placed.some(function (q) {
        return q[4] !== own && rect[0] < q[2] && rect[2] > q[0] && rect[1] < q[3] && rect[3] > q[1];
      });
    }
    var DIRS = [[1, 0], [-1, 0], [0, -1], [0, 1], [1, -1], [-1, -1], [1, 1], [-1, 1]];
    var RINGS = 9;  // distances tried: the node radius + 5 px, then 14 px further each
    shown.slice().sort(function (a, b) { return order[a.node.layer] - order[b.node.layer] || a.depth - b.depth; }).forEach(function (d) {
      var n = d.node, layer = n.layer;
      var forced = selected && selected.ids[n.id];
      if (dim(n.id) || (layer === "items" && !labelItems && !forced)) return;
      var text = n.name.length > 40 ? n.name.slice(0, 38) + "…" : n.name;
      var size = layer === "tasks" ? 12.5 : layer === "subtasks" ? 11.5 : 11;
      ctx.font = (layer === "tasks" ? "650 " : layer === "subtasks" ? "600 " : "") + size + "px " + FONT;
      var w = ctx.measureText(text).width, spot = null, far = false;
      for (var ring = 0; ring < RINGS && !spot; ring++) {
        var g = d.r + 5 + ring * 14;
        for (var i = 0; i < DIRS.length && !spot; i++) {
          var dx = DIRS[i][0], dy = DIRS[i][1];
          var x = dx > 0 ? d.x + g : dx < 0 ? d.x - g - w : d.x - w / 2;
          var y = dy < 0 ? d.y - g : dy > 0 ? d.y + g + size * 0.8 : d.y + size * 0.35;
          if (dx !== 0 && dy !== 0) y = d.y + dy * (g * 0.7) + size * 0.35;
          var r = [x - 2, y - size, x + w + 2, y + 3];
          if (r[0] >= 0 && r[2] <= V.W && r[1] >= 0 && r[3] <= V.H && free(r, n.id)) {
            spot = [x, y];
            far = ring > 0;
          }
        }
      }
      if (!spot) {
        if (layer !== "tasks" && !forced) { labelStats.unlabelled += 1; tally(layer, "hoverOnly"); return; }
        spot = [d.x + d.r + 5, d.y + size * 0.35];
        if (!free([spot[0] - 2, spot[1] - size, spot[0] + w + 2, spot[1] + 3], n.id)) labelStats.overlaps += 1;
      }
      labelStats.labelled += 1;
      tally(layer, "shown");
      var rect = [spot[0] - 2, spot[1] - size, spot[0] + w + 2, spot[1] + 3];
      placed.push(rect.concat([null]));
      labelPicks.push({ node: n, rect: rect });
      var c = RGB[layer];
      var ink = "rgb(" + Math.round(c[0] * 0.62) + "," + Math.round(c[1] * 0.62) + "," + Math.round(c[2] * 0.62) + ")";
      if (far) {
        var lx = Math.max(rect[0], Math.min(d.x, rect[2])), ly = Math.max(rect[1], Math.min(d.y, rect[3]));
        ctx.beginPath();
        ctx.moveTo(d.x, d.y);
        ctx.lineTo(lx, ly);
        ctx.strokeStyle = rgba(layer, 0.7);
        ctx.lineWidth = 1;
        ctx.stroke();
      }
      ctx.lineJoin = "round";
      ctx.lineWidth = 3.5;
      ctx.strokeStyle = "rgba(255,255,255,0.92)";
      ctx.strokeText(text, spot[0], spot[1]);
      ctx.fillStyle = ink;
      ctx.fillText(text, spot[0], spot[1]);
    });
  }
  // the legend's box in canvas pixels (it sits in the side panel; labels would avoid it on the canvas)
  function legendRect() {
    var el = document.getElementById("legend");
    if (!el || !el.offsetWidth) return null;
    var a = el.getBoundingClientRect(), b = canvas.getBoundingClientRect();
    return [a.left - b.left - 4, a.top - b.top - 4, a.right - b.left + 4, a.bottom - b.top + 4];
  }
  function draw() {
    frames += 1;
    updateView();
    ctx.setTransform(V.dpr, 0, 0, V.dpr, 0, 0);
    var g = ctx.createLinearGradient(0, 0, 0, V.H);
    g.addColorStop(0, "#ffffff");
    g.addColorStop(1, "#eef1f6");
    ctx.fillStyle = g;
    ctx.fillRect(0, 0, V.W, V.H);
    drawGrid();
    drawLayerPlanes();
    drawBoxes();
    drawEdges();
    drawNodes();
    publish();
  }
  function requestDraw() {
    if (pending) return;
    pending = true;
    var done = false;
    function go() { if (!done) { done = true; pending = false; draw(); } }
    window.requestAnimationFrame(go);
    setTimeout(go, 50); // pages without animation frames (hidden tabs, headless) still redraw
  }
  function publish() {
    var api = window.ashitaViewer;
    api.drawnNodes = drawnNodes;
    api.frames = frames;
    statusEl.textContent = JSON.stringify({
      ok: errors.length === 0,
      errors: errors,
      nodeCounts: api.nodeCounts,
      drawnNodes: drawnNodes,
      frames: frames,
      selected: selected ? Object.keys(selected.ids) : [],
      labels: labelStats,
      crossings: crossingsOfView(),
      legendHits: legendHits(),
      view: [Math.round(V.W), Math.round(V.H)],
    });
  }

  // Counting crossings tries every pair of edges, too slow for every frame of an orbit on a large
  // scene: a count is kept for the view it was made in (a redraw in the same view, a selection,
  // reuses it), and a new view is counted once it has been still for SETTLE_MS; until then the
  // status says null
  var SETTLE_MS = 200;
  var counted = { key: null, crossings: null }, settling = null;
  function viewKey() { return JSON.stringify([V.W, V.H, V.f, V.eye, V.right, V.up, V.fwd]); }
  function crossingsOfView() {
    var key = viewKey();
    if (counted.key === key) return counted.crossings;
    if (settling !== null) clearTimeout(settling);
    settling = setTimeout(function () {
      settling = null;
      if (viewKey() !== key) return;
      counted = { key: key, crossings: edgeCrossings() };
      window.ashitaViewer.crossingCounts += 1;
      publish();
    }, SETTLE_MS);
    return null;
  }

  // pairs of drawn child -> parent edges that cross on screen (edges that share a node do not
  // count): per parent layer ("items": primitive -> item edges, "subtasks": item -> subtask edges,
  // "tasks": subtask -> task edges), over the item -> subtask -> task edges together ("stacked")
  // and over all edges ("all")
  function edgeCrossings() {
    var segs = [];
    edges.forEach(function (n) {
      var p = byId[n.parent];
      var a = project(n.pos), b = project(p.pos);
      if (a && b) segs.push({ a: a, b: b, ids: [n.id, p.id], layer: p.layer });
    });
    function orient(p, q, r) { return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]); }
    function cross(s, t) {
      var d1 = orient(s.a, s.b, t.a), d2 = orient(s.a, s.b, t.b), d3 = orient(t.a, t.b, s.a), d4 = orient(t.a, t.b, s.b);
      return d1 * d2 < 0 && d3 * d4 < 0;
    }
    var out = { items: 0, subtasks: 0, tasks: 0, stacked: 0, all: 0 };
    for (var i = 0; i < segs.length; i++) {
      for (var j = i + 1; j < segs.length; j++) {
        var s = segs[i], t = segs[j];
        if (s.ids.indexOf(t.ids[0]) >= 0 || s.ids.indexOf(t.ids[1]) >= 0 || !cross(s, t)) continue;
        out.all += 1;
        if (s.layer !== "items" && t.layer !== "items") out.stacked += 1;
        if (s.layer === t.layer) out[s.layer] += 1;
      }
    }
    return out;
  }

  // drawn nodes and primitive centres that the legend covers (the home view should leave none)
  function legendHits() {
    var r = legendRect();
    if (!r) return 0;
    return picks.filter(function (p) { return p.x >= r[0] && p.x <= r[2] && p.y >= r[1] && p.y <= r[3]; }).length;
  }

  // ---------- picking and tooltip ----------
  function pickAt(x, y) {
    for (var k = labelPicks.length - 1; k >= 0; k--) {
      var lr = labelPicks[k].rect;
      if (x >= lr[0] && x <= lr[2] && y >= lr[1] && y <= lr[3]) return labelPicks[k].node;
    }
    var best = null, bestD = Infinity;
    for (var i = picks.length - 1; i >= 0; i--) {
      var p = picks[i];
      if (p.node.layer === "primitives") continue;
      var d = Math.hypot(p.x - x, p.y - y);
      if (d <= p.r + 4 && d < bestD) { best = p.node; bestD = d; }
    }
    if (best) return best;
    var area = Infinity;
    picks.forEach(function (p) {
      if (p.node.layer !== "primitives") return;
      if (Math.hypot(p.x - x, p.y - y) <= 6) { best = p.node; area = -1; return; }
      var b = p.box;
      if (area >= 0 && b && x >= b[0] && x <= b[2] && y >= b[1] && y <= b[3]) {
        var a = (b[2] - b[0]) * (b[3] - b[1]) * (p.node.parent ? 0.5 : 1);
        if (a < area) { area = a; best = p.node; }
      }
    });
    return best;
  }
  var LAYER_NAME = { primitives: "primitive", items: "item", subtasks: "subtask", tasks: "task" };
  function tipHtml(n) {
    var rows = ["<b>" + esc(n.name) + "</b>"];
    var kind = LAYER_NAME[n.layer];
    if (n.layer === "primitives" && !n.inGraph) kind += " (not in the scene graph)";
    else if (n.layer === "primitives" && !n.parent) kind += " (under no item)";
    rows.push('<span class="k">' + kind + "</span>" + (n.inGraph ? ' · <span class="k">confidence</span> ' + fmt(n.confidence, 3) : ""));
    if (n.entity) rows.push('<span class="k">entity</span> ' + esc(n.entity));
    if (n.primitiveId !== null && n.primitiveId !== undefined) rows.push('<span class="k">primitive id</span> ' + n.primitiveId);
    if (n.parent) rows.push('<span class="k">parent</span> ' + esc(byId[n.parent].name));
    var kids = (children[n.id] || []).length;
    if (kids) rows.push('<span class="k">children</span> ' + kids);
    rows.push('<span class="k">centre</span> (' + n.center.map(function (v) { return fmt(v); }).join(", ") + ") m");
    if (n.layer === "primitives") rows.push('<span class="k">size</span> ' + n.extent.map(function (v) { return fmt(v); }).join(" × ") + " m");
    return rows.join("<br>");
  }
  function hover(x, y) {
    var n = pickAt(x, y);
    if (!n) { tip.style.display = "none"; return; }
    tip.innerHTML = tipHtml(n);
    tip.style.display = "block";
    var w = tip.offsetWidth, h = tip.offsetHeight;
    tip.style.left = Math.min(x + 14, V.W - w - 6) + "px";
    tip.style.top = Math.min(y + 14, V.H - h - 6) + "px";
  }

  // ---------- interaction ----------
  var drag = null;
  function local(e) { var r = canvas.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top]; }
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  canvas.addEventListener("pointerdown", function (e) {
    var p = local(e);
    drag = { x: p[0], y: p[1], moved: 0, pan: e.button === 2 || e.button === 1 || e.shiftKey };
    canvas.setPointerCapture(e.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", function (e) {
    var p = local(e);
    if (!drag) { hover(p[0], p[1]); return; }
    var dx = p[0] - drag.x, dy = p[1] - drag.y;
    drag.x = p[0]; drag.y = p[1];
    drag.moved += Math.abs(dx) + Math.abs(dy);
    tip.style.display = "none";
    if (drag.pan) {
      var s = cam.dist / V.f;
      for (var i = 0; i < 3; i++) cam.target[i] += (-dx * V.right[i] + dy * V.up[i]) * s;
    } else {
      cam.yaw -= dx * 0.008;
      cam.pitch = Math.max(-1.45, Math.min(1.45, cam.pitch + dy * 0.008));
    }
    requestDraw();
  });
  function endDrag(e) {
    if (!drag) return;
    var click = drag.moved < 4;
    drag = null;
    canvas.classList.remove("dragging");
    if (click && e.type === "pointerup") {
      var p = local(e), n = pickAt(p[0], p[1]);
      if (!n) select(null);
      else if (n.entity && entries[n.entity]) entries[n.entity].click();
      else select([n.id]);
    }
  }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("pointerleave", function () { if (!drag) tip.style.display = "none"; });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    var scale = Math.exp(Math.max(-1, Math.min(1, e.deltaY * (e.deltaMode === 1 ? 0.05 : 0.0015))));
    cam.dist = Math.max(home.dist * 0.03, Math.min(home.dist * 20, cam.dist * scale));
    requestDraw();
  }, { passive: false });
  canvas.addEventListener("dblclick", function () { reset(); requestDraw(); });
  window.addEventListener("keydown", function (e) { if (e.key === "Escape") select(null); });
  window.addEventListener("resize", function () { resize(); draw(); });

  // ---------- side panel ----------
  var entries = {};
  function buildTree(list) {
    var ul = document.createElement("ul");
    list.forEach(function (t) {
      var li = document.createElement("li");
      li.className = t.kind;
      var entry = document.createElement("div");
      entry.className = "entry";
      var ids = t.nodes.filter(function (id) { return byId[id]; });
      var dot = document.createElement("span");
      dot.className = "dot" + (t.grounded ? " grounded" : "");
      dot.title = t.grounded ? "grounded" : "ungrounded";
      var text = document.createElement("span");
      text.className = "text";
      text.textContent = t.text;
      var conf = document.createElement("span");
      conf.className = "conf";
      conf.textContent = t.confidence === null ? "" : fmt(t.confidence);
      conf.title = "grounding confidence (probability that it is right)" +
        (t.kind_confidence === null || t.kind_confidence === undefined ? "" :
          "; on an object of its kind: " + fmt(t.kind_confidence));
      if (t.absent) {
        li.className += " absent";
        dot.title = "absent: the scene holds nothing of this kind";
        conf.textContent = "absent";
        conf.title = "nearest: " + t.absent.nearest + " (" + fmt(t.absent.similarity) + ")" +
          (t.absent.substitute ? " · substitute: " + t.absent.substitute : "");
      }
      entry.appendChild(dot);
      entry.appendChild(text);
      entry.appendChild(conf);
      if (ids.length) {
        entry.title = t.entity + " · " + ids.length + " node" + (ids.length > 1 ? "s" : "");
        entry.addEventListener("click", function () {
          select(selected && selected.entry === entry ? null : ids, entry);
        });
        if (t.entity && !entries[t.entity]) entries[t.entity] = entry;
      } else {
        entry.classList.add("nonode");
        entry.title = t.entity + (t.absent ? " · absent, " + conf.title : " · not in the scene graph");
      }
      li.appendChild(entry);
      if (t.children && t.children.length) li.appendChild(buildTree(t.children));
      ul.appendChild(li);
    });
    return ul;
  }
  function buildPanel() {
    document.getElementById("title").textContent = data.title;
    var sub = [data.scene];
    if (data.encoder) sub.push(data.encoder);
    if (data.omittedNull) sub.push(data.omittedNull + " null-task node" + (data.omittedNull > 1 ? "s" : "") + " hidden");
    document.getElementById("subtitle").textContent = sub.join(" · ");
    var countsEl = document.getElementById("counts");
    ["tasks", "subtasks", "items", "primitives"].forEach(function (k) {
      var d = document.createElement("div");
      d.innerHTML = "<b>" + counts[k] + "</b><span>" + k + "</span>";
      d.querySelector("b").style.color = data.colors[k];
      countsEl.appendChild(d);
    });
    var tree = document.getElementById("tree");
    if (data.tree.length) tree.appendChild(buildTree(data.tree));
    else tree.innerHTML = '<div class="empty">no tasks</div>';
    if (!data.hasHierarchy) {
      document.getElementById("marks").textContent = "hierarchy file absent: tree built from the scene graph · click an entry to highlight its node";
    }
    var faint = boxes.filter(function (n) { return !n.parent; }).length;
    var rows = [
      ['<i class="node" style="background:var(--task)"></i>', "task (" + counts.tasks + ")"],
      ['<i class="node" style="background:var(--subtask)"></i>', "subtask (" + counts.subtasks + ")"],
      ['<i class="node" style="background:var(--item)"></i>', "item (" + counts.items + ")"],
      ['<i class="box"></i>', "primitive under an item (" + (counts.primitives - faint) + ")"],
    ];
    if (faint) rows.push(['<i class="box faint"></i>', "other primitive (" + faint + ")"]);
    rows.push(['<i class="edge"></i>', "edge child → parent"]);
    document.getElementById("legend").innerHTML = rows.map(function (r) { return "<div>" + r[0] + "<span>" + r[1] + "</span></div>"; }).join("");
  }

  function resize() {
    var r = stage.getBoundingClientRect();
    V.W = Math.max(1, r.width);
    V.H = Math.max(1, r.height);
    V.dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(V.W * V.dpr);
    canvas.height = Math.round(V.H * V.dpr);
  }

  window.ashitaViewer = {
    nodeCounts: counts,
    drawnNodes: 0,
    frames: 0,
    crossingCounts: 0,  // how often the edge crossings were counted (once per settled view)
    // highlight the nodes of a hierarchy entity (null or unknown: clear); true if it has nodes
    select: function (entity) {
      var entry = entity ? entries[entity] : null;
      if (!entry) { select(null); return false; }
      if (!(selected && selected.entry === entry)) entry.click();
      return true;
    },
    reset: function () { reset(); draw(); },
    // where a node was drawn in the last frame (CSS pixels in the canvas), or null
    screenOf: function (id) {
      for (var i = 0; i < picks.length; i++) if (picks[i].node.id === id) return [picks[i].x, picks[i].y];
      return null;
    },
  };
  buildPanel();
  resize();
  fit();
  draw();
  // viewer.html#select=ENTITY opens with that entity highlighted
  var wanted = /^#select=(.+)$/.exec(window.location.hash);
  if (wanted) window.ashitaViewer.select(decodeURIComponent(wanted[1]));
})();
