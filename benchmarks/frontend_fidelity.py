"""Frontend fidelity on the benchmark houses: render -> frontend -> ground, against the gt scene.

Run: nice python benchmarks/frontend_fidelity.py [--houses 3] [--variants gt,graph,...]
     [--cache bench-out/rgbd-cache] [--json OUT.json]

Variants: gt (the rgbd setting's defaults: gt masks, box association, merging, exact poses, no
optimisation), *-before (the association before issue 17: centroid candidates, no merging), graph
(the weights-free graph segmenter), gt-opt (pose optimisation on exact poses), gt-drift and
gt-drift-opt (odometry drift of DRIFT m per frame in poses.txt, without and with the optimisation).

For every variant of the rgbd setting (segmenter, association, merging, drift, optimisation) and
every house it prints fragmentation (primitives per covered object, and the worst object), coverage
(of all objects and of the visible ones), box IoU (best primitive, union of the object's
primitives), centre error before and after the pose optimisation, frames/s of the frontend, and the
grounding s-acc of `--method` (grounding mode) on the frontend scene beside the same method on the
ground-truth scene of the same house. Rendered frames, frontend scenes and grounding cells are
cached under --cache, so a rerun only prints.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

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
    """s-acc of both on the steps whose target the frontend built a primitive for."""
    by_step = {o.step_id: o for o in ref.outcomes}
    seen = [o for o in ours.outcomes if o.target_perceived]
    if not seen:
        return None, None
    return (
        sum(o.correct for o in seen) / len(seen),
        sum(by_step[o.step_id].correct for o in seen) / len(seen),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--houses", type=int, default=3)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--cache", default="bench-out/rgbd-cache")
    parser.add_argument("--method", default="ashita")
    parser.add_argument("--quick", action="store_true", help="houses of the quick suite")
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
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
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
