"""Honest absence: on scenes with objects missing, how many absent items stay ungrounded and how many
present ones stay grounded, in both grounding modes.

    python benchmarks/absence.py [--seed 1] [--houses 4] [--inventories DIR --inventory-count 12]
                                 [--modes context,paper] [--refinement] [--out absence.json]

Seed 1 is the dev split (tune there); report seed 0. Items are oracle names (a step's target label,
plus one household object per task that the house lacks), so this measures the decision, not the
naming. `--inventories` adds scenes made from real HM3D inventories (random layout).

"its kind visible": present items some primitive of whose objects reads as their kind by the
decision's own test (`absence_suite.visible_present`); the others look like something else to the
map, and no decision that trusts the features keeps them. "ambiguous": items whose kind only shows
through a confusable label or part of another perceived object (scored as neither).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.data.io import atomic_write_json
from ashita.eval.absence_suite import (
    AbsenceScores,
    inventory_cases,
    score_absence,
    visible_present,
    world_cases,
)
from ashita.hierarchy.scene_update import GroundingStrategy, SceneUpdateConfig
from ashita.hierarchy.wordbank import WordBank
from ashita.pipeline import Mode, PipelineConfig, run_pipeline


def _dump(stream, mode_name, case, result) -> None:
    from ashita.eval.metrics import points_in_boxes

    by_id = {item.id: item for _, _, item in result.hierarchy.items()}
    for item_id, present in sorted(case.present.items()):
        ev = result.assessment.evidence.get(item_id)
        if ev is None:
            continue
        g = result.scene.groundings.get(item_id)
        on_kind = False
        if g is not None and present:
            objs = case.kind_objects(ev.name)
            on_kind = any(
                bool(points_in_boxes(g.center_array, o.mins[None], o.maxs[None])[0, 0])
                for o in objs
            )
        row = {
            "mode": mode_name,
            "case": case.name,
            "item": item_id,
            "name": ev.name,
            "present": present,
            "grounded": ev.grounded,
            "on_kind": on_kind,
            "final_grounded": by_id[item_id].grounding is not None,
            "similarity": ev.similarity,
            "nearest": ev.nearest,
            "nearest_similarity": ev.nearest_similarity,
            "kind_match": ev.kind_match,
            "kind_conflict": ev.kind_conflict,
            "standout": ev.standout,
            "twins": ev.twins,
            "raw": ev.raw_confidence,
            "features": ev.features().tolist(),
        }
        stream.write(json.dumps(row) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--houses", type=int, default=4)
    parser.add_argument("--inventories", type=Path)
    parser.add_argument("--inventory-count", type=int, default=12)
    parser.add_argument("--inventory-noise", type=float, default=0.6)
    parser.add_argument("--modes", default="context,paper")
    parser.add_argument("--refinement", action="store_true")
    parser.add_argument("--no-absence", action="store_true", help="baseline: decision off")
    parser.add_argument(
        "--general-names-do-not-confirm",
        action="store_true",
        help="a nearest name more general than the item's does not confirm it (margin decides)",
    )
    parser.add_argument(
        "--kinds-decide",
        action="store_true",
        help="between known, unrelated kinds the item must be within name_tolerance, not margin",
    )
    parser.add_argument("--out", type=Path)
    parser.add_argument(
        "--dump", type=Path, help="write every item's evidence (JSON lines) for tuning on dev"
    )
    args = parser.parse_args(argv)
    encoder = make_encoder()
    llm = make_llm("offline", encoder_spec=encoder.spec)
    wordbank = WordBank.build(encoder)
    cases = world_cases(encoder, seed=args.seed, houses=args.houses)
    if args.inventories:
        paths = sorted(args.inventories.glob("*.json"))
        # Dev and report take disjoint houses: even positions for seed 1, odd for seed 0.
        paths = [p for k, p in enumerate(paths) if k % 2 == args.seed % 2][: args.inventory_count]
        for noise in (0.0, args.inventory_noise):
            cases += inventory_cases(paths, encoder, seed=args.seed, noise=noise)
    results = {}
    dump = open(args.dump, "w", encoding="utf-8") if args.dump else None
    for mode_name in args.modes.split(","):
        config = PipelineConfig(
            scene=SceneUpdateConfig(grounding=GroundingStrategy(mode_name)),
            refinement=args.refinement,
        )
        if args.no_absence:
            config = replace(config, absence=replace(config.absence, enabled=False))
        if args.general_names_do_not_confirm or args.kinds_decide:
            absence = replace(
                config.absence,
                general_names_confirm=not args.general_names_do_not_confirm,
                kinds_decide=args.kinds_decide,
            )
            config = replace(config, absence=absence)
        per_setting: dict[str, list[AbsenceScores]] = {}
        start = time.process_time()
        for case in cases:
            result = run_pipeline(
                case.primitives,
                case.hierarchy,
                encoder,
                llm,
                config,
                mode=Mode.GROUNDING,
                wordbank=wordbank,
            )
            score = score_absence(case, result.hierarchy)
            visible = visible_present(case, encoder, wordbank, config.absence)
            by_id = {item.id: item for _, _, item in result.hierarchy.items()}
            score = dataclasses.replace(
                score,
                present_visible=sum(visible.values()),
                present_visible_grounded=sum(
                    seen and by_id[i].grounding is not None for i, seen in visible.items()
                ),
            )
            if dump is not None and result.assessment is not None:
                _dump(dump, mode_name, case, result)
            source = "hm3d" if case.name.startswith("hm3d") else "world"
            per_setting.setdefault(f"{source}-{case.setting}", []).append(score)
        rows = {k: AbsenceScores.combine(v).to_json() for k, v in sorted(per_setting.items())}
        rows["all"] = AbsenceScores.combine([s for v in per_setting.values() for s in v]).to_json()
        results[mode_name] = {"rows": rows, "cpu_seconds": time.process_time() - start}
        for name, row in rows.items():
            print(
                f"{mode_name:8s} {name:16s} absent->ungrounded {100 * row['absent_rate']:.1f}% "
                f"(n={row['absent']}, confident {row['absent_confident']})  present->grounded "
                f"{100 * row['present_rate']:.1f}% (n={row['present']}, on its kind "
                f"{100 * row['present_correct_rate']:.1f}%; its kind visible "
                f"{row['present_visible']}, of them grounded {row['present_visible_grounded']})  "
                f"ambiguous {row['ambiguous']}",
                flush=True,
            )
    if dump is not None:
        dump.close()
    if args.out:
        atomic_write_json(
            args.out,
            {
                "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                "results": results,
            },
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
