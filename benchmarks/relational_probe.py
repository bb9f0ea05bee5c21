"""Probe the relational dev suite: per-step outcomes of a few rows in grounding mode (dev only).

python benchmarks/relational_probe.py [--setting gt] [--methods ashita,ashita-context-v1]
"""

from __future__ import annotations

import argparse
import time

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder
from ashita.backends.llm import make_llm
from ashita.eval.cases import build_relational_suite
from ashita.eval.methods import get_method
from ashita.eval.metrics import score_grounding
from ashita.pipeline import Mode


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--setting", default="gt")
    ap.add_argument("--methods", default="ashita")
    ap.add_argument("--houses", type=int, default=None)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    encoder = make_encoder(DEFAULT_ENCODER)
    llm = make_llm("offline", encoder_spec=DEFAULT_ENCODER)
    cases = [c for c in build_relational_suite(dev=True) if c.setting.value == args.setting]
    if args.houses:
        cases = cases[: args.houses]
    for name in args.methods.split(","):
        method = get_method(name)
        steps = correct = tasks = tasks_ok = rel = rel_ok = 0
        start = time.process_time()
        for case in cases:
            h = method.predict(case, llm, encoder, Mode.GROUNDING)
            s = score_grounding(h, case.tasks, case.objects, None, case.missing_object_ids)
            kinds = {st.id: st for _, st in case.steps()}
            steps += s.steps
            correct += s.correct
            tasks += s.tasks
            tasks_ok += s.tasks_correct
            for o in s.outcomes:
                st = kinds[o.step_id]
                if st.reference not in ("", "plain"):
                    rel += 1
                    rel_ok += o.correct
                if args.verbose and not o.correct:
                    sub = next(sb for _, sb in h.subtasks() if sb.id == o.step_id)
                    print(
                        f"  {case.name} {st.reference:9s} {st.text!r} -> {st.target_label}"
                        f" items={[i.name for i in sub.items]}"
                    )
        print(
            f"{name}: s-acc {correct / steps:.3f} t-acc {tasks_ok / tasks:.3f} "
            f"rel {rel_ok}/{rel} steps {steps} tasks {tasks} cpu {time.process_time() - start:.1f}s"
        )


if __name__ == "__main__":
    main()
