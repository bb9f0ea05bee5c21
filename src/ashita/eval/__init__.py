"""Evaluation: the procedural benchmark world, benchmark cases and files, the metrics of docs/metrics.md.

Modules: `world` (houses, tasks, perception settings), `cases` (BenchmarkCase, suites, the
`ashita.bench_tasks/1` files, grounding-mode inputs), `metrics` (grounding s-acc / t-acc, task
analysis s-rec / s-prec / t-acc), `sg3d` (real SG3D annotations into benchmark cases). Nothing is
imported here so that `import ashita.eval.<module>` stays light.
"""
