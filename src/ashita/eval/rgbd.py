"""The `rgbd` benchmark setting: a house rendered to RGB-D, rebuilt by the frontend, then grounded.

For a benchmark house the ground-truth objects (one box each, labelled) are ray-cast along a survey
path (`ashita.frontend.synthetic.render_survey`), the frontend turns the frames back into primitives
(ground-truth masks by default, or the weights-free graph segmenter), and the resulting scene is the
case's primitives: every method then grounds on what a robot would have built, and the case's
`primitive_to_object` is each primitive's majority ground-truth instance. The frontend's fidelity
(`frontend_metrics.FrontendScores`) is recorded per house.

Rendering and the frontend are the expensive part (CPU), so both are cached under `cache_dir`,
keyed by a digest of the house's boxes and every setting that changes them: the rendered frames in
`cache_dir/<render key>/rgbd/`, the frontend's scene and its evaluation record in
`cache_dir/<render key>/<frontend key>/`. A second run reads the scenes back.

Default size (modest, for a shared 2-core machine): 160x120 images, a stop every 2.5 m with a
16-frame turn (about 300-800 frames per house), the first `max_houses` = 3 houses of the suite.
The survey opens containers by default (`survey="open"`: a robot that opens cabinet and shower
doors as it goes); `survey="closed"` renders them solid, so what stands inside is never seen.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

import ashita
from ashita import checks
from ashita.data.io import atomic_write_json, read_json
from ashita.data.primitives import PrimitiveSet, load_scene
from ashita.errors import AshitaError
from ashita.eval.frontend_metrics import FrontendScores, score_frontend
from ashita.eval.world import NO_OBJECT, House, Setting, TaskCase, gt_primitives

RECORD_FILE = "frontend_eval.json"
RECORD_FORMAT = "ashita.rgbd_eval/1"


@dataclass(frozen=True)
class RGBDConfig:
    """How the rgbd setting renders a house and runs the frontend on it."""

    max_houses: int = 3
    """The rgbd setting covers the suite's first this many houses (rendering is CPU-heavy)."""
    width: int = 160
    """Image width (pixels)."""
    height: int = 120
    """Image height (pixels)."""
    spacing: float = 2.5
    """Metres between camera stops."""
    spin_frames: int = 16
    """Frames per full turn at each stop."""
    up_spin_frames: int = 8
    """Frames of a second turn at each stop looking up 20 degrees (ceiling lamps, shelves)."""
    survey: Literal["open", "closed"] = "open"
    """open: the survey opens containers (`SurveyConfig.open_containers`: objects in cabinets,
    showers and shelves are seen); closed: solid boxes, their contents are never in view."""
    drift: float = 0.0
    """Std of the odometry drift per frame written to poses.txt (metres); 0 = exact poses."""
    drift_seed: int = 0
    segmenter: Literal["gt", "graph"] = "gt"
    """Frontend segmenter: gt (instance masks) or graph (weights-free)."""
    optimise: bool = False
    """Optimise poses and primitive positions (GTSAM). Off by default: without `drift` the poses
    are exact and the optimisation can only move them away (docs/frontend.md, pose optimisation)."""
    merge: bool = True
    """Merge fragment primitives across views."""
    min_points: int = 10
    """Fewest valid depth points a segment needs (the frontend's default is 30): at 160x120 a
    plate on a table three metres away covers only 20-40 pixels."""
    min_area_fraction: float = 0.0005
    """Smallest segment, as a share of the image (the frontend's default is 0.002)."""
    association: str = "box"
    """box: candidates and distance penalty by the primitives' boxes (default); centroid: by their
    centroids only, the frame-to-frame association as it was before fragment merging."""
    cache_dir: str | None = None
    """Where rendered frames and frontend scenes are kept (None: a temporary folder, no reuse)."""

    def __post_init__(self) -> None:
        if self.max_houses < 0:
            raise AshitaError(f"rgbd max_houses must be >= 0, got {self.max_houses}")
        if not (8 <= self.width <= 640 and 8 <= self.height <= 480):
            raise AshitaError(f"rgbd image size {self.width}x{self.height} is outside 8x8..640x480")
        if self.spin_frames < 1 or self.up_spin_frames < 0 or not self.spacing > 0:
            raise AshitaError("rgbd spin_frames must be >= 1, up_spin_frames >= 0, spacing > 0")
        if not self.drift >= 0:
            raise AshitaError(f"rgbd drift must be >= 0, got {self.drift}")
        checks.integer("min_points", self.min_points, 1)
        checks.unit_interval("min_area_fraction", self.min_area_fraction)
        if self.association not in ("box", "centroid"):
            raise AshitaError(f"rgbd association must be box or centroid, got '{self.association}'")
        if self.segmenter not in ("gt", "graph"):
            raise AshitaError(f"rgbd segmenter must be gt or graph, got '{self.segmenter}'")
        if self.survey not in ("open", "closed"):
            raise AshitaError(f"rgbd survey must be open or closed, got '{self.survey}'")

    def render_json(self) -> dict[str, Any]:
        """The settings that change the rendered frames."""
        keys = (
            "width",
            "height",
            "spacing",
            "spin_frames",
            "up_spin_frames",
            "drift",
            "drift_seed",
        )
        out = {k: getattr(self, k) for k in keys}
        if self.survey != "closed":  # renders of the closed survey keep their earlier cache keys
            out["survey"] = self.survey
        return out

    def frontend_json(self) -> dict[str, Any]:
        """The settings that change the frontend's output."""
        return {
            "min_points": self.min_points,
            "min_area_fraction": self.min_area_fraction,
            "segmenter": self.segmenter,
            "optimise": self.optimise,
            "merge": self.merge,
            "association": self.association,
        }


@dataclass(frozen=True, eq=False)
class RGBDHouse:
    """What the rgbd setting built for one house."""

    primitives: PrimitiveSet
    primitive_to_object: np.ndarray
    """(N,) object id of each primitive (majority instance), -1 for none."""
    scores: FrontendScores
    """Fidelity of the optimised primitives."""
    scores_before_optimisation: FrontendScores
    """The same primitives with the input (drifting) poses."""
    stats: dict[str, Any] = field(default_factory=dict)


def _digest(payload: Any, arrays: tuple[np.ndarray, ...] = ()) -> str:
    h = hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode("utf-8"))
    for array in arrays:
        h.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def frontend_config(prims: PrimitiveSet, config: RGBDConfig):
    """The frontend settings of the rgbd setting."""
    from ashita.frontend.pipeline import FrontendConfig

    base = FrontendConfig(
        segmenter=config.segmenter, features="gt-text", encoder=prims.encoder, name=prims.name
    )
    association = base.association
    if config.association == "centroid":
        association = replace(
            association, w_distance=0.2, distance_to_box=False, candidate_box_margin=-1.0
        )
    return replace(
        base,
        filters=replace(base.filters, min_area_fraction=config.min_area_fraction),
        backprojection=replace(base.backprojection, min_points=config.min_points),
        association=association,
        merging=replace(base.merging, enabled=config.merge),
        optimisation=replace(base.optimisation, enabled=config.optimise),
    )


def build_rgbd_house(house: House, encoder: Any, name: str, config: RGBDConfig) -> RGBDHouse:
    """Render `house`, run the frontend, and map its primitives to the house's objects (cached)."""
    gt = gt_primitives(house.objects, encoder, name)
    render_key = _digest(
        {"render": config.render_json(), "labels": gt.labels, "format": RECORD_FORMAT},
        (gt.centers, gt.extents),
    )
    front_key = _digest(
        {"frontend": config.frontend_json(), "version": ashita.__version__, "encoder": gt.encoder}
    )
    if config.cache_dir is None:
        with tempfile.TemporaryDirectory(prefix="ashita-rgbd-") as tmp:
            return _build(house, gt, config, Path(tmp), Path(tmp) / "scene")
    root = Path(config.cache_dir) / render_key
    return _build(house, gt, config, root, root / front_key)


def _build(
    house: House, gt: PrimitiveSet, config: RGBDConfig, root: Path, scene_dir: Path
) -> RGBDHouse:
    record_path = scene_dir / RECORD_FILE
    if record_path.is_file():
        cached = _read_record(record_path, scene_dir)
        if cached is not None:
            return cached
    from ashita.frontend.pipeline import run_frontend, write_frontend_output
    from ashita.frontend.render import PoseNoise, container_contents
    from ashita.frontend.synthetic import SurveyConfig, render_survey, survey_world

    rgbd_dir = root / "rgbd"
    survey = SurveyConfig(
        width=config.width,
        height=config.height,
        spacing=config.spacing,
        spin_frames=config.spin_frames,
        up_spin_frames=config.up_spin_frames,
        open_containers=config.survey == "open",
    )
    # what closed furniture hides (the survey opens these boxes when it opens containers)
    contents = container_contents(gt.mins, gt.maxs)
    if not (rgbd_dir / "poses.txt").is_file():
        noise = (
            PoseNoise(drift_translation=config.drift, seed=config.drift_seed)
            if config.drift > 0
            else None
        )
        # Frames first, poses.txt last: an interrupted render is redone, never half-read.
        render_survey(gt, rgbd_dir, survey=survey, pose_noise=noise, contents=contents)
    fconfig = frontend_config(gt, config)
    result = run_frontend(rgbd_dir, fconfig)
    write_frontend_output(result, fconfig, scene_dir)
    # Instance k + 1 is the k-th box of the rendered world, whose source id is the object id.
    source = np.asarray(gt.ids, dtype=np.int64)

    def to_object(instances: np.ndarray) -> np.ndarray:
        instances = np.asarray(instances, dtype=np.int64)
        ok = (instances >= 1) & (instances <= source.size)
        return np.where(ok, source[np.clip(instances - 1, 0, source.size - 1)], NO_OBJECT)

    prim_objects = to_object(result.primitive_instances)
    visible = sorted(set(to_object(result.observation_instances).tolist()) - {NO_OBJECT})
    prims = result.primitives
    scores = score_frontend(prims.centers, prims.extents, prim_objects, house.objects, visible)
    before = score_frontend(
        result.centers_before_optimisation, prims.extents, prim_objects, house.objects, visible
    )
    stats: dict[str, Any] = {
        k: result.stats[k]
        for k in ("frames", "observations", "primitives_merged", "seconds", "frames_per_second")
        if k in result.stats
    }
    stats["association_accuracy"] = result.association_accuracy()
    # what closed furniture hides, and what this survey opened
    stats["containers"] = sum(bool(inner) for inner in contents)
    stats["contained_objects"] = len({i for inner in contents for i in inner})
    labels = gt.labels or ()
    stats["opened_containers"] = sorted(
        str(labels[k]) for k in survey_world(gt, survey, contents=contents)[2].tolist()
    )
    record = {
        "format": RECORD_FORMAT,
        "config": asdict(config) | {"cache_dir": None},
        "primitive_to_object": prim_objects.tolist(),
        "visible_object_ids": visible,
        "scores": scores.to_json(),
        "scores_before_optimisation": before.to_json(),
        "stats": stats,
    }
    atomic_write_json(scene_dir / RECORD_FILE, record)
    return RGBDHouse(prims, prim_objects, scores, before, stats)


def _read_record(path: Path, scene_dir: Path) -> RGBDHouse | None:
    # A damaged cache entry is rebuilt, never trusted.
    try:
        record = read_json(path)
        prims = load_scene(scene_dir)
        prim_objects = np.asarray(record["primitive_to_object"], dtype=np.int64)
        if record.get("format") != RECORD_FORMAT or prim_objects.shape != (len(prims),):
            return None
        return RGBDHouse(
            prims,
            prim_objects,
            FrontendScores.from_json(record["scores"]),
            FrontendScores.from_json(record["scores_before_optimisation"]),
            dict(record.get("stats", {})),
        )
    except (AshitaError, KeyError, TypeError, ValueError):
        return None


def rgbd_case(
    house: House,
    tasks: tuple[TaskCase, ...],
    encoder: Any,
    name: str,
    config: RGBDConfig,
    twin_heavy: bool = False,
):
    """The `NAME-rgbd` benchmark case of a house, and what the frontend built for it."""
    from ashita.eval.cases import BenchmarkCase

    built = build_rgbd_house(house, encoder, f"{name}-{Setting.RGBD.value}", config)
    case = BenchmarkCase(
        name=f"{name}-{Setting.RGBD.value}",
        setting=Setting.RGBD,
        primitives=built.primitives,
        primitive_to_object=built.primitive_to_object,
        objects=house.objects,
        tasks=tasks,
        rooms=house.rooms,
        house=name,
        twin_heavy=twin_heavy,
    )
    return case, built


def cache_dir_default(out_dir: str | os.PathLike) -> str:
    """The bench's rgbd cache folder inside its output folder."""
    return str(Path(out_dir) / "rgbd-cache")


def build_rgbd_cases(
    quick: bool = False,
    encoder_spec: str | None = None,
    seed: int = 0,
    suite: Any = None,
    config: RGBDConfig = RGBDConfig(),
    progress: Any = None,
) -> list[tuple[Any, RGBDHouse]]:
    """The rgbd cases of the suite's first `config.max_houses` houses (same houses and tasks as
    `cases.build_suite` with the same arguments), each with what the frontend built."""
    from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
    from ashita.eval.cases import SuiteConfig, suite_houses
    from ashita.eval.world import generate_house, make_tasks

    suite = suite or SuiteConfig()
    encoder = make_encoder(encoder_spec or DEFAULT_ENCODER)
    out = []
    houses = suite_houses(quick, seed, suite)[: config.max_houses]
    for k, (name, house_seed, house_config) in enumerate(houses):
        house = generate_house(house_seed, house_config, name=name)
        tasks = make_tasks(house, np.random.default_rng([house_seed, 1]), suite.tasks_per_house)
        out.append(rgbd_case(house, tasks, encoder, name, config, house_config.twin_heavy))
        if progress is not None:
            progress(k + 1, len(houses))
    return out


def frontend_report(
    built: list[tuple[Any, RGBDHouse]],
    grid: Any,
    cases: list[Any],
    methods: list[Any],
    survey: str = "open",
) -> dict[str, Any]:
    """Frontend fidelity per house and in all, and the grounding check: per method, s-acc on the
    frontend scenes beside s-acc on the ground-truth scenes of the same houses (all steps, and the
    steps whose target the frontend built a primitive for). `survey` (open / closed containers)
    is recorded with it."""
    from ashita.eval.metrics import score_grounding_case
    from ashita.pipeline import Mode

    houses = []
    for case, house in built:
        houses.append(
            {
                "house": case.house,
                "frontend": house.scores.to_json(),
                "frontend_before_optimisation": house.scores_before_optimisation.to_json(),
                "stats": house.stats,
            }
        )
    total = FrontendScores.combine(h.scores for _, h in built)
    gt_case = {c.house: c for c in cases if c.setting is Setting.GT}
    cells = {(c.case, c.method, c.mode): c for c in grid.cells}
    checks = []
    for method in methods:
        counts = {"steps": 0, "rgbd": 0, "gt": 0, "seen_steps": 0, "rgbd_seen": 0, "gt_seen": 0}
        complete = True
        for case, _ in built:
            gt = gt_case.get(case.house)
            mine = cells.get((case.name, method.name, Mode.GROUNDING))
            theirs = cells.get((gt.name, method.name, Mode.GROUNDING)) if gt else None
            if mine is None or theirs is None or mine.hierarchy is None or theirs.hierarchy is None:
                complete = False
                continue
            ours = score_grounding_case(mine.hierarchy, case).outcomes
            ref = {o.step_id: o for o in score_grounding_case(theirs.hierarchy, gt).outcomes}
            for o in ours:
                counts["steps"] += 1
                counts["rgbd"] += o.correct
                counts["gt"] += ref[o.step_id].correct
                if o.target_perceived:
                    counts["seen_steps"] += 1
                    counts["rgbd_seen"] += o.correct
                    counts["gt_seen"] += ref[o.step_id].correct
        if counts["steps"]:
            checks.append(
                {
                    "method": method.name,
                    "complete": complete,
                    **counts,
                    "s_acc_rgbd": counts["rgbd"] / counts["steps"],
                    "s_acc_gt": counts["gt"] / counts["steps"],
                    "s_acc_rgbd_seen": counts["rgbd_seen"] / max(counts["seen_steps"], 1),
                    "s_acc_gt_seen": counts["gt_seen"] / max(counts["seen_steps"], 1),
                }
            )
    return {
        "survey": survey,
        "houses": houses,
        "frontend": total.to_json(),
        "grounding_check": checks,
    }


def frontend_markdown(report: dict[str, Any]) -> str:
    """The frontend section of the bench report."""

    def num(value: float | None, digits: int = 2) -> str:
        return "–" if value is None else f"{value:.{digits}f}"

    def pct(value: float | None) -> str:
        return "–" if value is None else f"{100 * value:.1f}"

    def opened(stats: dict[str, Any]) -> str:
        if "containers" not in stats:
            return "–"
        return f"{len(stats.get('opened_containers', []))} of {stats['containers']}"

    survey = report.get("survey", "open")
    lines = [
        "## Frontend (rgbd setting: render -> frontend -> ground)",
        "",
        (
            "Survey: containers opened (the robot opens cabinets, showers and shelves as it "
            "surveys, so their contents are seen); `--rgbd-survey closed` renders them solid."
            if survey == "open"
            else "Survey: containers closed (solid boxes: what stands inside cabinets, showers and "
            "shelves is never in view); `--rgbd-survey open` opens them."
        ),
        "",
        "| house | primitives | fragmentation | worst object | coverage | of visible | box IoU "
        "| centre error (m) | frames/s | containers opened |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(h["house"], h["frontend"], h["stats"]) for h in report["houses"]]
    rows.append(("all", report["frontend"], {}))
    for house, s, stats in rows:
        lines.append(
            f"| {house} | {s['primitives']} | {num(s['fragmentation'])} | {s['max_fragments']} "
            f"| {pct(s['coverage'])} | {pct(s['visible_coverage'])} | {num(s['best_iou'])} "
            f"| {num(s['center_error'], 3)} | {num(stats.get('frames_per_second'), 1)} "
            f"| {opened(stats)} |"
        )
    lines += [
        "",
        "Grounding check (grounding mode, same houses): s-acc on the frontend scene and on the "
        "ground-truth scene, over all steps and over the steps whose target the frontend saw.",
        "",
        "| method | steps | s-acc rgbd | s-acc gt | seen steps | s-acc rgbd (seen) | s-acc gt (seen) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in report["grounding_check"]:
        lines.append(
            f"| {c['method']} | {c['steps']} | {pct(c['s_acc_rgbd'])} | {pct(c['s_acc_gt'])} "
            f"| {c['seen_steps']} | {pct(c['s_acc_rgbd_seen'])} | {pct(c['s_acc_gt_seen'])} |"
        )
    return "\n".join(lines) + "\n"
