"""Tune the relational grounding on the relational DEV suite only (issue 13).

    python benchmarks/relational_sweep.py relation_weight=0.5,1,2 landmark_floor=0.85,0.9,0.95

Each argument NAME=V1,V2,... varies one `ContextConfig` field (the others at their defaults);
prints s-acc / t-acc / relational-steps s-acc in grounding mode per setting. Never run this on the
reported suite.
"""

from __future__ import annotations

import sys
from dataclasses import fields, replace

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
from ashita.backends.llm import make_llm
from ashita.eval.cases import build_relational_suite
from ashita.eval.methods import PipelineMethod
from ashita.eval.metrics import GroundingScores, score_grounding
from ashita.hierarchy.context import ContextConfig
from ashita.pipeline import Mode, PipelineConfig


def main(argv: list[str]) -> None:
    encoder = make_encoder(DEFAULT_ENCODER)
    llm = make_llm("offline", encoder_spec=DEFAULT_ENCODER)
    cases = build_relational_suite(dev=True)
    kinds = {f.name: f.type for f in fields(ContextConfig)}
    variants = [("default", ContextConfig())]
    for arg in argv:
        name, values = arg.split("=")
        cast = float if "float" in str(kinds[name]) else (lambda v: v.lower() in ("1", "true"))
        for value in values.split(","):
            variants.append((f"{name}={value}", replace(ContextConfig(), **{name: cast(value)})))
    for label, context in variants:
        config = PipelineConfig()
        config = replace(config, scene=replace(config.scene, context=context))
        method = PipelineMethod(config)
        for setting in ("gt", "realistic"):
            scores = []
            for case in (c for c in cases if c.setting.value == setting):
                h = method(case, llm, encoder, Mode.GROUNDING)
                scores.append(
                    score_grounding(h, case.tasks, case.objects, None, case.missing_object_ids)
                )
            s = GroundingScores.combine(scores)
            print(
                f"{label:28s} {setting:9s} s-acc {100 * s.s_acc:5.1f} t-acc {100 * s.t_acc:5.1f} "
                f"relational {100 * s.s_acc_relational:5.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main(sys.argv[1:])
