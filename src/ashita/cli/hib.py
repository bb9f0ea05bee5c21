"""`ashita hib PROBLEM.json [--beta B] [--out OUT.json]`: solve one H-IB problem (docs/formats.md)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ashita.data.io import atomic_write_json, read_json, require
from ashita.data.schema import check_document
from ashita.errors import AshitaError, FormatError
from ashita.ib.hib import HIBConfig, KLDirection, StopRule, solve_hib, validate_problem

# Keys a problem file may hold; "description" and "labels" are free-form notes, never read.
PROBLEM_KEYS = {"p_x", "relevance", "chain", "beta", "min_iters", "max_iters", "tol"}
NOTE_KEYS = {"description", "labels"}
#: Entries of p(s_k|s_{k-1}) at or below this are left out by --sparse (default threshold).
SPARSE_THRESHOLD = 1e-9
#: Most matrix entries (relevance and chain together) a problem may have.
MAX_CELLS = 50_000_000


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    defaults = HIBConfig()
    parser = subparsers.add_parser(
        "hib",
        help="solve one Hierarchical Information Bottleneck problem given as JSON",
        description=(
            "Solve the H-IB problem in PROBLEM.json: keys 'relevance' (N x M1, p(t_1|x)), 'chain' "
            "([M1 x M2, ...], p(t_k|t_{k-1})), 'beta', and optional 'p_x', 'min_iters', "
            "'max_iters', 'tol'. Prints the solution as JSON (converged, monotone, iterations, "
            "objective trace, and per level p_s_given_prev, p_s, p_t_given_s, assignment), or "
            "writes it to --out."
        ),
    )
    parser.add_argument("problem", metavar="PROBLEM.json", type=Path, help="the problem file")
    parser.add_argument(
        "--beta", type=float, default=None, help="trade-off beta (overrides the file's 'beta')"
    )
    parser.add_argument(
        "--out", metavar="OUT.json", type=Path, default=None, help="write here instead of stdout"
    )
    parser.add_argument(
        "--kl",
        choices=[d.value for d in KLDirection],
        default=defaults.kl_direction.value,
        help="KL direction of the update: the paper's (default) or the textbook IB's",
    )
    parser.add_argument(
        "--no-merge",
        action="store_true",
        help="do not merge copy clusters (slower; same results, for checking)",
    )
    parser.add_argument(
        "--stop-rule",
        choices=[r.value for r in StopRule],
        default=defaults.stop_rule.value,
        help="'settled' (default): stop when no level's assignments changed for 5 iterations and "
        "the objective changed by < 1e-4; 'strict': stop when it changes by < tol (1e-8), float64",
    )
    parser.add_argument(
        "--sparse",
        nargs="?",
        type=float,
        const=SPARSE_THRESHOLD,
        default=None,
        metavar="THRESHOLD",
        help="write each level's p_s_given_prev in the solver's factored form (active clusters, "
        "the originals' group and share, and COO triplets of the active entries > THRESHOLD; "
        f"default {SPARSE_THRESHOLD:g}: a row omits at most THRESHOLD x the active clusters of "
        "mass), instead of a dense N x N matrix",
    )
    return parser


def _matrix(value: Any, path: Path, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: {what} is not a rectangular matrix of numbers") from None
    require(
        array.ndim == 2, path, f"{what} must be a matrix (list of rows), got shape {array.shape}"
    )
    return array


def _number(problem: dict, key: str, path: Path, integer: bool = False) -> float | int:
    value = problem[key]
    kinds = (int,) if integer else (int, float)
    ok = isinstance(value, kinds) and not isinstance(value, bool)
    require(
        ok and math.isfinite(value),
        path,
        f"'{key}' must be a finite {'integer' if integer else 'number'}, got {value!r}",
    )
    return value


def load_problem(
    path: Path,
    beta: float | None = None,
    kl: KLDirection = KLDirection.PAPER,
    merge: bool = True,
    stop_rule: StopRule = StopRule.SETTLED,
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray | None, HIBConfig]:
    """Read and validate a problem file: relevance, chain, p_x (or None) and the solver config."""
    problem = read_json(path)
    require(isinstance(problem, dict), path, "the problem must be a JSON object")
    unknown = sorted(set(problem) - PROBLEM_KEYS - NOTE_KEYS)
    require(not unknown, path, f"unknown keys {unknown} (allowed: {sorted(PROBLEM_KEYS)})")
    require("relevance" in problem, path, "missing key 'relevance'")
    require("chain" in problem, path, "missing key 'chain' (use [] for a plain IB problem)")
    require("beta" in problem or beta is not None, path, "missing key 'beta' (or give --beta)")
    relevance = _matrix(problem["relevance"], path, "'relevance'")
    require(isinstance(problem["chain"], list), path, "'chain' must be a list of matrices")
    chain = [_matrix(link, path, f"chain[{k}]") for k, link in enumerate(problem["chain"])]
    p_x = None
    if problem.get("p_x") is not None:
        try:
            p_x = np.asarray(problem["p_x"], dtype=np.float64)
        except (TypeError, ValueError):
            raise FormatError(f"{path}: 'p_x' is not a list of numbers") from None
    settings: dict[str, Any] = {"kl_direction": kl, "merge_copies": merge, "stop_rule": stop_rule}
    settings["beta"] = float(beta if beta is not None else _number(problem, "beta", path))
    for key in ("min_iters", "max_iters"):
        if key in problem:
            settings[key] = int(_number(problem, key, path, integer=True))
    if "tol" in problem:
        settings["tol"] = float(_number(problem, "tol", path))
    cells = relevance.size + sum(link.size for link in chain)
    require(cells <= MAX_CELLS, path, f"{cells} matrix entries, more than {MAX_CELLS}")
    try:
        validate_problem(relevance, chain, p_x)
        # the specific checks above passed: the schema adds the documented ranges
        check_document(problem, "hib_problem", path)
        config = HIBConfig(**settings)
    except FormatError:
        raise
    except AshitaError as exc:
        raise FormatError(f"{path}: {exc}") from None
    return relevance, chain, p_x, config


def run(args: argparse.Namespace) -> int:
    if args.beta is not None and not (math.isfinite(args.beta) and args.beta >= 0):
        raise FormatError(f"--beta {args.beta}: must be a finite non-negative number")
    if args.sparse is not None and not (math.isfinite(args.sparse) and 0 <= args.sparse < 1):
        raise FormatError(f"--sparse {args.sparse}: the threshold must be in [0, 1)")
    relevance, chain, p_x, config = load_problem(
        args.problem,
        args.beta,
        KLDirection(args.kl),
        merge=not args.no_merge,
        stop_rule=StopRule(args.stop_rule),
    )
    result = solve_hib(relevance, chain, p_x=p_x, config=config).to_json(args.sparse)
    if args.out is None:
        print(json.dumps(result, allow_nan=False))
    else:
        atomic_write_json(args.out, result)
    return 0
