"""End-to-end scaling of grounding and task analysis, and the H-IB of every loop round.

    nice python benchmarks/pipeline_scaling.py ground --sizes 1000 5000 20000 50000 100000
    nice python benchmarks/pipeline_scaling.py building --objects 50000 --tasks 1 3
    nice python benchmarks/pipeline_scaling.py trace --primitives 20000 --plot rounds.png

`ground`: `ashita ground`'s loop (grounding mode, offline reasoner, default settings, 3 rounds) on
synthetic maps: the scenes of `grounding_time.make_problem` (noisy text embeddings of word-bank
names, 50 items in 5 tasks) with the floor stretched so the density stays that of 2,000 primitives
on 20 m x 20 m. `building`: `ashita run` (task analysis) on a building tiled from the real HM3D house
inventories (one house per 25 m x 25 m tile, real labels, positions uniform in the tile), with the
first 1 and 3 of its task texts. Each case runs in its own process, so the peak resident memory
(ru_maxrss) is that case's. Reported: wall and CPU time, peak RSS, time inside H-IB, per round the
H-IB input size, iterations and whether it converged, and per H-IB solve the resident memory the
pipeline holds when it starts and the process's peak when it returns (where the peak is). `trace`: per H-IB iteration, objective and
number of primitives whose cluster changed, for rounds 1-3 (a plot with --plot).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BUILDING_TASKS = ("wash the dishes", "make the bed", "water the plants")


def synthetic_map(n_primitives: int, seed: int = 0):
    from ashita.data import PrimitiveSet
    from grounding_time import make_problem

    prims, hierarchy = make_problem(n_primitives, 50, seed=seed)
    stretch = np.sqrt(n_primitives / 2000.0)
    centers = prims.centers * np.array([stretch, stretch, 1.0])
    prims = PrimitiveSet(
        ids=prims.ids,
        centers=centers,
        extents=prims.extents,
        features=prims.features,
        encoder=prims.encoder,
        labels=prims.labels,
    )
    return prims, hierarchy


def inventory_building(n_objects: int, seed: int = 0, tile: float = 25.0):
    """A building of real HM3D house inventories, one house per tile, until n_objects."""
    from ashita.backends.embedding import make_encoder
    from ashita.data import PrimitiveSet

    folder = Path("/work/shared/data/hm3d_inventories")
    houses = sorted(folder.glob("*.json"))
    if not houses:
        sys.exit(f"no inventories in {folder}")
    rng = np.random.default_rng(seed)
    labels, centers = [], []
    k = 0
    while len(labels) < n_objects:
        inventory = json.loads(houses[k % len(houses)].read_text())
        row, col = divmod(k, 12)
        for _, label in sorted(inventory.values(), key=lambda v: str(v[0])):
            if len(labels) >= n_objects:
                break
            labels.append(str(label).replace("_", " "))
            centers.append(
                [
                    col * tile + rng.uniform(0, tile),
                    row * tile + rng.uniform(0, tile),
                    rng.uniform(0, 2.5),
                ]
            )
        k += 1
    encoder = make_encoder()
    features = encoder.encode(labels) + rng.normal(size=(n_objects, encoder.dim)) / np.sqrt(
        encoder.dim
    )
    return PrimitiveSet(
        ids=np.arange(n_objects),
        centers=np.asarray(centers),
        extents=rng.uniform(0.05, 1.0, size=(n_objects, 3)),
        features=features.astype(np.float32),
        encoder=encoder.spec,
        labels=tuple(labels),
    ), k


def one_case(kind: str, size: int, tasks: int) -> dict:
    """Run one case in this process and return its measurements."""
    import ashita.hierarchy.bottom_up as bottom_up_module
    from ashita.backends.embedding import make_encoder
    from ashita.backends.llm import make_llm
    from ashita.pipeline import Mode, PipelineConfig, initial_hierarchy, run_pipeline

    hib_cpu = [0.0]
    hib_memory: list[tuple[float, float]] = []  # (RSS at the start, peak RSS at the end), MiB
    solve = bottom_up_module.solve_hib

    def timed_solve(*args, **kwargs):
        start, held = time.process_time(), resident_mib()
        try:
            return solve(*args, **kwargs)
        finally:
            hib_cpu[0] += time.process_time() - start
            hib_memory.append((held, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))

    bottom_up_module.solve_hib = timed_solve
    encoder = make_encoder()
    if kind == "building":
        prims, houses = inventory_building(size)
    else:
        prims, hierarchy = synthetic_map(size)
        houses = 0
    llm = make_llm("offline", encoder_spec=encoder.spec)
    wall, cpu = time.perf_counter(), time.process_time()
    if kind == "building":
        hierarchy = initial_hierarchy(list(BUILDING_TASKS[:tasks]), llm)
        mode = Mode.TASK_ANALYSIS
    else:
        mode = Mode.GROUNDING
    result = run_pipeline(prims, hierarchy, encoder, llm, PipelineConfig(), mode=mode)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    items = sum(len(s.items) for t in result.hierarchy.tasks for s in t.subtasks)
    return {
        "kind": kind,
        "size": size,
        "tasks": tasks if kind == "building" else len(hierarchy.tasks),
        "houses": houses,
        "items": items,
        "wall_s": wall,
        "cpu_s": cpu,
        "hib_cpu_s": hib_cpu[0],
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rounds": [
            {
                "kept": entry.kept_primitives,
                "iterations": entry.hib_iterations,
                "converged": entry.hib_converged,
            }
            for entry in result.log
        ],
        "grounded": len(result.scene.groundings),
        "hib_memory_mib": hib_memory,
    }


def resident_mib() -> float:
    """The process's resident memory now (VmRSS), MiB; 0 where /proc is not available."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def run_case(kind: str, size: int, tasks: int = 0) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "_one", kind, str(size), str(tasks)],
        capture_output=True,
        text=True,
        cwd=HERE,
    )
    if out.returncode != 0:
        return {"kind": kind, "size": size, "tasks": tasks, "error": out.stderr.strip()[-300:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_table(rows: list[dict]) -> None:
    print(
        "| case | N | tasks | items | wall s | CPU s | H-IB CPU s | peak RSS MiB "
        "| rounds: kept / iterations / converged | grounded | H-IB solves: RSS at start / peak after, MiB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['kind']} | {r['size']} | {r['tasks']} | failed: {r['error']} |")
            continue
        rounds = "; ".join(
            f"{x['kept']}/{x['iterations']}/{'y' if x['converged'] else 'n'}" for x in r["rounds"]
        )
        memory = "; ".join(f"{held:.0f}/{peak:.0f}" for held, peak in r["hib_memory_mib"])
        print(
            f"| {r['kind']} | {r['size']} | {r['tasks']} | {r['items']} | {r['wall_s']:.1f} "
            f"| {r['cpu_s']:.1f} | {r['hib_cpu_s']:.1f} | {r['peak_rss_mib']:.0f} | {rounds} "
            f"| {r['grounded']} | {memory} |",
            flush=True,
        )


def trace(n_primitives: int, plot: Path | None) -> None:
    """Objective and assignment changes per H-IB iteration in rounds 1-3 of the grounding loop."""
    import ashita.hierarchy.bottom_up as bottom_up_module
    from ashita.backends.embedding import make_encoder
    from ashita.backends.llm import make_llm
    from ashita.pipeline import Mode, PipelineConfig, run_pipeline

    results = []
    solve = bottom_up_module.solve_hib

    def recording_solve(*args, **kwargs):
        out = solve(*args, **kwargs)
        results.append(out)
        return out

    bottom_up_module.solve_hib = recording_solve
    encoder = make_encoder()
    prims, hierarchy = synthetic_map(n_primitives)
    llm = make_llm("offline", encoder_spec=encoder.spec)
    run_pipeline(prims, hierarchy, encoder, llm, PipelineConfig(), mode=Mode.GROUNDING)
    print(
        "| round | H-IB input | iterations | converged | sign flips of dC (last 200) | label changes (last 10) |"
    )
    print("|---|---|---|---|---|---|")
    for k, res in enumerate(results[:3], start=1):
        d = np.diff(res.objective)[-200:]
        flips = int(np.sum(np.sign(d[1:]) != np.sign(d[:-1])))
        print(
            f"| {k} | {res.levels[0].member_group.shape[0]} | {res.iterations} | {res.converged} "
            f"| {flips} | {res.label_changes[-10:].tolist()} |"
        )
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for k, res in enumerate(results[:3], start=1):
            its = np.arange(1, res.iterations + 1)
            axes[0].plot(its[1:], np.abs(np.diff(res.objective)) + 1e-16, label=f"round {k}")
            axes[1].plot(its, np.maximum(res.label_changes, 0.5), label=f"round {k}")
        axes[0].set_yscale("log")
        axes[0].set_ylabel("|C_t - C_t-1| (nats)")
        axes[1].set_yscale("log")
        axes[1].set_ylabel("primitives whose cluster changed")
        axes[1].set_xlabel("H-IB iteration")
        axes[0].legend()
        fig.suptitle(f"H-IB per loop round, {n_primitives} primitives")
        fig.tight_layout()
        fig.savefig(plot, dpi=100)
        print(f"wrote {plot}")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "_one":
        print(json.dumps(one_case(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    g = sub.add_parser("ground")
    g.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 20000, 50000, 100000])
    b = sub.add_parser("building")
    b.add_argument("--objects", type=int, default=50000)
    b.add_argument("--tasks", type=int, nargs="+", default=[1, 3])
    t = sub.add_parser("trace")
    t.add_argument("--primitives", type=int, default=20000)
    t.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    if args.command == "ground":
        rows = []
        for n in args.sizes:
            rows.append(run_case("ground", n))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        print_table(rows)
    elif args.command == "building":
        rows = [run_case("building", args.objects, k) for k in args.tasks]
        print_table(rows)
    else:
        trace(args.primitives, args.plot)


if __name__ == "__main__":
    main()
