"""Frontend fidelity on the benchmark houses: render -> frontend -> ground, against the gt scene.

Run: nice python benchmarks/frontend_fidelity.py [--houses 3] [--variants gt,graph,...]
     [--cache bench-out/rgbd-cache] [--json OUT.json] [--attribute]

Variants: gt (the rgbd setting's defaults: gt masks, box association, merging, exact poses, no
optimisation, a survey that opens containers), gt-closed and graph-closed (containers closed:
their contents are never seen), gt-320 (320x240 images instead of 160x120), *-before (the association before issue 17: centroid candidates, no merging), graph
(the weights-free graph segmenter), gt-opt (pose optimisation on exact poses), gt-drift and
gt-drift-opt (odometry drift of DRIFT m per frame in poses.txt, without and with the optimisation).

For every variant of the rgbd setting (segmenter, association, merging, drift, optimisation) and
every house it prints fragmentation (primitives per covered object, and the worst object), coverage
(of all objects and of the visible ones), box IoU (best primitive, union of the object's
primitives), centre error before and after the pose optimisation, frames/s of the frontend, and the
grounding s-acc of `--method` (grounding mode) on the frontend scene beside the same method on the
ground-truth scene of the same house. Rendered frames, frontend scenes and grounding cells are
cached under --cache, so a rerun only prints.

--attribute splits each variant's gap per house by grounding hybrid scenes: the gt scene without
the objects the frontend missed (the context they take away), the frontend's primitives with
their objects' clean text features (the per-view feature noise of gt-text features), and with
their objects' ground-truth boxes (the geometry). --orders N grounds the gt scene with its
primitives in N other orders: the grounding's own noise floor.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from ashita.eval.cases import SuiteConfig, build_suite
from ashita.eval.frontend_metrics import FrontendScores
from ashita.eval.methods import get_method
from ashita.eval.metrics import GroundingScores, score_grounding_case
from ashita.eval.rgbd import RGBDConfig, build_rgbd_cases
from ashita.eval.runner import run_grid
from ashita.eval.world import Setting
from ashita.pipeline import Mode

DRIFT = 0.01
"""Odometry drift per frame of the drift variants (metres): about 0.1-0.3 m after a house."""

VARIANTS = {
    "gt": RGBDConfig(),
    "gt-closed": RGBDConfig(survey="closed"),
    "graph-closed": RGBDConfig(segmenter="graph", survey="closed"),
    "gt-320": RGBDConfig(width=320, height=240),
    "gt-before": RGBDConfig(merge=False, association="centroid"),
    "gt-no-merge": RGBDConfig(merge=False),
    "graph": RGBDConfig(segmenter="graph"),
    "graph-before": RGBDConfig(segmenter="graph", merge=False, association="centroid"),
    "gt-opt": RGBDConfig(optimise=True),
    "gt-drift": RGBDConfig(drift=DRIFT),
    "gt-drift-opt": RGBDConfig(drift=DRIFT, optimise=True),
}


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _num(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _seen(ours: GroundingScores, ref: GroundingScores) -> tuple[float | None, float | None]:
    """s-acc of both on the steps whose target the frontend built a primitive for.

    The outcomes pair up by position (same tasks, same order; combined scores concatenate the
    houses in one order): step ids repeat across houses, so they cannot key the pairs."""
    if [o.step_id for o in ours.outcomes] != [o.step_id for o in ref.outcomes]:
        raise ValueError("the two scores are not over the same steps in the same order")
    seen = [(o, r) for o, r in zip(ours.outcomes, ref.outcomes, strict=True) if o.target_perceived]
    if not seen:
        return None, None
    return (
        sum(o.correct for o, _ in seen) / len(seen),
        sum(r.correct for _, r in seen) / len(seen),
    )


def _attribution(built, gt_cases, method, cache: str, gt_by_house, rgbd_scores) -> list[dict]:
    """Correct steps per house on the gt scene, the gt scene less the objects the frontend missed,
    the frontend scene with clean features, with ground-truth boxes, and as built.

    The gt and as-built scenes are graded by `main` already: `gt_by_house` (house -> scores) and
    `rgbd_scores` (per built case, in order); only the hybrids are run and graded here."""
    names = ("gt", "gt-less-missed", "rgbd-clean-features", "rgbd-gt-boxes", "rgbd")
    variants = []
    for gt_case, (case, _) in zip(gt_cases, built, strict=True):
        covered = set(case.primitive_to_object.tolist())
        keep = np.flatnonzero([o in covered for o in gt_case.primitive_to_object.tolist()])
        less = replace(
            gt_case,
            name=f"{gt_case.house}-gt-less-missed-{case.name}",
            primitives=gt_case.primitives.subset(keep),
            primitive_to_object=gt_case.primitive_to_object[keep],
        )
        row_of = {int(o): k for k, o in enumerate(gt_case.primitive_to_object)}
        prims, objects = case.primitives, case.primitive_to_object
        # spurious primitives (no object) keep what the frontend gave them
        rows = [row_of.get(int(o), -1) for o in objects]
        features = np.array(
            [
                gt_case.primitives.features[r] if r >= 0 else prims.features[i]
                for i, r in enumerate(rows)
            ],
            dtype=np.float32,
        )
        centers = np.array(
            [
                gt_case.primitives.centers[r] if r >= 0 else prims.centers[i]
                for i, r in enumerate(rows)
            ]
        )
        extents = np.array(
            [
                gt_case.primitives.extents[r] if r >= 0 else prims.extents[i]
                for i, r in enumerate(rows)
            ]
        )
        clean = replace(
            case, name=f"{case.name}-clean-features", primitives=replace(prims, features=features)
        )
        boxes = replace(
            case,
            name=f"{case.name}-gt-boxes",
            primitives=replace(prims, centers=centers, extents=extents),
        )
        variants.append((less, clean, boxes))
    grid = run_grid(
        [c for row in variants for c in row],
        [method],
        (Mode.GROUNDING,),
        cache_dir=f"{cache}/cells",
    )
    out = []
    for gt_case, row, rgbd_score in zip(gt_cases, variants, rgbd_scores, strict=True):
        correct = [
            gt_by_house[gt_case.house].correct,
            *(
                score_grounding_case(
                    grid.cell(c.name, method.name, Mode.GROUNDING).hierarchy, c
                ).correct
                for c in row
            ),
            rgbd_score.correct,
        ]
        steps = sum(len(t.steps) for t in gt_case.tasks)
        out.append(
            {"house": gt_case.house, "steps": steps, **dict(zip(names, correct, strict=True))}
        )
    total = {"house": "all", "steps": sum(r["steps"] for r in out)}
    total |= {n: sum(r[n] for r in out) for n in names}
    return [*out, total]


def _order_floor(gt_cases, method, cache: str, orders: int, gt_by_house) -> list[dict]:
    """Correct steps per house on the gt scene (graded by `main`: `gt_by_house`) and on it with
    its primitives permuted (seeds 1..orders): what the grounding's order sensitivity alone moves."""
    permuted = []
    for case in gt_cases:
        for seed in range(1, orders + 1):
            order = np.random.default_rng(seed).permutation(len(case.primitives))
            permuted.append(
                replace(
                    case,
                    name=f"{case.name}-order{seed}",
                    primitives=case.primitives.subset(order),
                    primitive_to_object=case.primitive_to_object[order],
                )
            )
    grid = run_grid(permuted, [method], (Mode.GROUNDING,), cache_dir=f"{cache}/cells")
    out = []
    for case in gt_cases:
        correct = [gt_by_house[case.house].correct] + [
            score_grounding_case(
                grid.cell(c.name, method.name, Mode.GROUNDING).hierarchy, c
            ).correct
            for c in permuted
            if c.house == case.house
        ]
        out.append({"house": case.house, "correct": correct})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--houses", type=int, default=3)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--cache", default="bench-out/rgbd-cache")
    parser.add_argument("--method", default="ashita")
    parser.add_argument("--quick", action="store_true", help="houses of the quick suite")
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
    parser.add_argument(
        "--attribute", action="store_true", help="split each variant's gap by hybrid scenes"
    )
    parser.add_argument(
        "--orders",
        type=int,
        default=0,
        metavar="N",
        help="noise floor: ground the gt scene with its primitives in N other (seeded) orders",
    )
    args = parser.parse_args()
    method = get_method(args.method)
    suite = SuiteConfig(settings=(Setting.GT,))
    gt_cases = build_suite(quick=args.quick, config=suite)[: args.houses]
    grid = run_grid(gt_cases, [method], (Mode.GROUNDING,), cache_dir=f"{args.cache}/cells")
    gt_by_house = {
        c.house: score_grounding_case(grid.cell(c.name, method.name, Mode.GROUNDING).hierarchy, c)
        for c in gt_cases
    }
    rows = []
    header = (
        f"{'variant':16s} {'house':8s} {'frag':>5s} {'worst':>5s} {'cov':>5s} {'cov-vis':>7s} "
        f"{'IoU':>5s} {'IoU-u':>5s} {'err-0':>6s} {'err':>6s} {'fps':>6s} {'s-acc':>6s} {'gt':>6s}"
    )
    print(header)
    for name in [v.strip() for v in args.variants.split(",") if v.strip()]:
        config = replace(VARIANTS[name], max_houses=args.houses, cache_dir=args.cache)
        start = time.perf_counter()
        built = build_rgbd_cases(quick=args.quick, suite=suite, config=config)
        seconds = time.perf_counter() - start
        cases = [case for case, _ in built]
        g = run_grid(cases, [method], (Mode.GROUNDING,), cache_dir=f"{args.cache}/cells")
        per_house = []
        for case, house in built:
            score = score_grounding_case(
                g.cell(case.name, method.name, Mode.GROUNDING).hierarchy, case
            )
            per_house.append((case.house, house, score))
        totals = (
            "all",
            FrontendScores.combine(h.scores for _, h, _ in per_house),
            FrontendScores.combine(h.scores_before_optimisation for _, h, _ in per_house),
            GroundingScores.combine(s for _, _, s in per_house),
            GroundingScores.combine(gt_by_house[h] for h, _, _ in per_house),
            sum(h.stats.get("frames", 0) for _, h, _ in per_house)
            / max(sum(h.stats.get("seconds", 0.0) for _, h, _ in per_house), 1e-9),
        )
        lines = [
            (
                house_name,
                house.scores,
                house.scores_before_optimisation,
                score,
                gt_by_house[house_name],
                house.stats.get("frames_per_second"),
            )
            for house_name, house, score in per_house
        ] + [totals]
        for house_name, s, before, ground, gt, fps in lines:
            seen, gt_seen = _seen(ground, gt)
            print(
                f"{name:16s} {house_name:8s} {_num(s.fragmentation):>5s} {s.max_fragments:5d} "
                f"{_pct(s.coverage):>5s} {_pct(s.visible_coverage):>7s} {_num(s.best_iou):>5s} "
                f"{_num(s.union_iou):>5s} {_num(before.center_error, 3):>6s} "
                f"{_num(s.center_error, 3):>6s} {_num(fps, 1):>6s} {_pct(ground.s_acc):>6s} "
                f"{_pct(gt.s_acc):>6s} {_pct(seen):>6s} {_pct(gt_seen):>7s}"
            )
            rows.append(
                {
                    "variant": name,
                    "house": house_name,
                    "frontend": s.to_json(),
                    "frontend_before_optimisation": before.to_json(),
                    "s_acc": ground.s_acc,
                    "gt_s_acc": gt.s_acc,
                    "s_acc_seen": seen,
                    "gt_s_acc_seen": gt_seen,
                    "frames_per_second": fps,
                }
            )
        print(f"# {name}: {seconds:.0f} s (render + frontend, cached parts excluded)", flush=True)
        if args.attribute:
            rgbd_scores = [s for _, _, s in per_house]
            for r in _attribution(built, gt_cases, method, args.cache, gt_by_house, rgbd_scores):
                print(
                    f"# {name} {r['house']:8s} correct of {r['steps']}: gt {r['gt']}, "
                    f"gt less missed {r['gt-less-missed']}, rgbd clean features "
                    f"{r['rgbd-clean-features']}, rgbd gt boxes {r['rgbd-gt-boxes']}, "
                    f"rgbd {r['rgbd']}"
                )
                rows.append({"variant": name, "attribution": r})
    if args.orders > 0:
        for row in _order_floor(gt_cases, method, args.cache, args.orders, gt_by_house):
            print(f"# gt scene in other orders {row['house']:8s} correct {row['correct']}")
            rows.append({"variant": "gt-orders", **row})
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
