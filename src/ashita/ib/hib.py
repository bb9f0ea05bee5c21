"""The Hierarchical Information Bottleneck (H-IB) of ASHiTA (docs/hib.md).

Levels: S_0 = X (the N primitives, prior p(x)); cluster levels S_1..S_n; relevance variables
T_1..T_n with p(t_1|x) given and p(t_k|x) = sum_{t_{k-1}} p(t_k|t_{k-1}) p(t_{k-1}|x).
Minimises  sum_k I(S_{k-1}; S_k) - beta * sum_k I(T_k; S_k)  over the maps p(s_k|s_{k-1}) by the
update of the paper, level by level, bottom to top:

    p(s_k|s_{k-1}) = p(s_k) / Z(s_{k-1}) * exp(-beta * d(s_{k-1}, s_k))
    d = KL(p(t_k|s_k) || p(t_k|s_{k-1}))
        + sum_{i>k} sum_{s_i} p(s_i|s_k) KL(p(t_i|s_i) || p(t_i|s_{k-1}))

(KL direction as in the paper, cluster first; the textbook IB direction is an option).
Everything is vectorised: the composition p(s_i|s_k) is never formed, only its products with
(C_i, T_i) matrices, evaluated right to left (Horner), and distance, offsets and prior of an
update come out of one matrix product, so an iteration costs O(sum_k C_{k-1} C_k T).

Monotonicity: with the textbook direction and n = 1 this is Blahut-Arimoto and the objective
never increases. With the paper's direction (and, slightly, with n >= 2) the update is not a
coordinate descent and the objective can rise, so convergence is |C_tau - C_tau+1| < tol and
`HIBResult.monotone` reports whether the trace ever rose.

Speed-up that leaves results unchanged: clusters that are copies (same p(t_i|s_k) at every level
i >= k and same map to the level above) get identical updates forever, with constant mass ratios.
They are merged into one active cluster that remembers each original's share of its mass; the
result expands back to all clusters in initialisation order. `merge_tol` sets how close two
clusters must be to count as copies (0 = exact only).

Dead clusters: a cluster (or a merged original) whose mass falls below MASS_FLOOR (1e-280) is set
to exactly zero mass and stays dead, with or without merging; below that its p(t|s) would be a
ratio of subnormal numbers, i.e. rounding noise. Dead clusters are dropped from the work.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, TypeAlias

import numpy as np
from scipy import sparse
from scipy.special import xlogy

from ashita import checks
from ashita.errors import AshitaError, ConfigError
from ashita.ib.measures import LOG_FLOOR, safe_log


class StopRule(str, Enum):
    """When the solver stops."""

    SETTLED = "settled"
    """The assignments of every level (each primitive's most likely cluster at every level) have
    not changed for `settle_iters` iterations and the objective changed by less than `settle_tol`
    in the last iteration (default): the partitions are stationary, the tail of the trace only
    polishes probabilities nobody reads as a partition."""
    STRICT = "strict"
    """|C_tau - C_tau+1| < `tol` (1e-8): the maps themselves are stationary. Hundreds of
    iterations more on the benchmark problems, with (almost) the same assignments."""


class Precision(str, Enum):
    """Floating-point precision of the update's logits."""

    AUTO = "auto"
    """float32 under the settled rule, float64 under the strict rule."""
    FLOAT32 = "float32"
    """float32 logits and exp (about twice as fast)."""
    FLOAT64 = "float64"
    """float64 throughout."""


class KLDirection(str, Enum):
    """Which KL divergence the assignment update uses."""

    PAPER = "paper"
    """KL(p(t|s_k) || p(t|s_{k-1})): cluster first, as in the paper and its tutorial (default)."""
    TEXTBOOK = "textbook"
    """KL(p(t|s_{k-1}) || p(t|s_k)): Tishby's IB, for ablations."""


#: Largest beta accepted (results stop changing long before: every map is a hard assignment).
MAX_BETA = 1e6
#: Largest iteration budget accepted.
MAX_ITERS = 10_000_000


@dataclass(frozen=True)
class HIBConfig:
    """Settings of the H-IB solver."""

    beta: float = 10.0
    """Trade-off between compression and relevance (10 in the pipeline, 100 in the tutorial)."""
    min_iters: int = 10
    """Iterations run before convergence is tested."""
    max_iters: int = 1000
    """Iterations after which the solver stops unconverged."""
    tol: float = 1e-8
    """Strict rule: converged when the objective changes by less than this between iterations."""
    stop_rule: StopRule = StopRule.SETTLED
    """Settled assignments (default) or the strict |change| < tol rule."""
    settle_iters: int = 5
    """Settled rule: iterations without any change of assignments at any level."""
    settle_tol: float = 1e-4
    """Settled rule: largest |change| of the objective (nats) in the last iteration."""
    kl_direction: KLDirection = KLDirection.PAPER
    """Direction of the divergence in the update."""
    merge_copies: bool = True
    """Merge clusters that are copies of each other (a speed-up; results do not change)."""
    merge_tol: float | None = None
    """Largest absolute difference between two clusters' distributions (p(t_k|s_k) and the map to
    the level above) for them to be merged as copies. None: 1e-4 under the settled rule (near-copies
    have near-identical updates and end up as copies; merging them early is most of the speed-up,
    checked against the strict solution in `benchmarks/hib_scaling.py`), 1e-12 (copies up to
    rounding: results do not change) under the strict rule."""
    precision: Precision = Precision.AUTO
    """Precision of the update's logits and their exp() (masses, joints and conditionals are always
    float64; maps are float64 too, except that under float32 logits a map of at least
    FLOAT32_MIN_ELEMS entries stores its values in float32). In float32, entries below exp(-80) of
    their row's largest are exactly 0 (in float64 they would be < 2e-35 of it). auto: float32 under
    the settled rule, float64 under the strict one; the benchmark reports the fraction of points
    assigned as in the strict float64 solution."""
    stop_when_not_decreasing: bool = False
    """Stop at the first iteration (after min_iters) whose objective did not fall by tol: the
    paper's rule C_tau - C_tau+1 < tol read literally. With the paper's KL direction the objective
    can rise, so this stops early, before the maps are stationary; off by default (|change| < tol)."""

    @property
    def effective_merge_tol(self) -> float:
        """`merge_tol`, or its default for the stop rule."""
        if self.merge_tol is not None:
            return float(self.merge_tol)
        return 1e-4 if self.stop_rule is StopRule.SETTLED else 1e-12

    @property
    def effective_float32(self) -> bool:
        """Whether the logits are float32 (`precision`, auto resolved by the stop rule)."""
        if self.precision is Precision.AUTO:
            return self.stop_rule is StopRule.SETTLED
        return self.precision is Precision.FLOAT32

    def __post_init__(self) -> None:
        # beta multiplies divergences inside exp(); past MAX_BETA the update is a hard assignment
        # in floating point anyway, and 1e308 overflows to inf * 0 = NaN.
        checks.finite("beta", self.beta, 0.0, MAX_BETA)
        checks.integer("min_iters", self.min_iters, 1, MAX_ITERS)
        checks.integer("max_iters", self.max_iters, 1, MAX_ITERS)
        if self.max_iters < self.min_iters:
            raise ConfigError(
                f"need 1 <= min_iters <= max_iters, got {self.min_iters}, {self.max_iters}"
            )
        checks.finite("tol", self.tol, 0.0)
        if self.merge_tol is not None:
            checks.finite("merge_tol", self.merge_tol, 0.0)
        checks.finite("settle_tol", self.settle_tol, 0.0)
        checks.integer("settle_iters", self.settle_iters, 1, MAX_ITERS)
        if not isinstance(self.stop_rule, StopRule):
            raise ConfigError(f"stop_rule must be a StopRule, got {self.stop_rule!r}")


@dataclass(frozen=True)
class HIBLevel:
    """One cluster level S_k in compact form: active clusters plus a map from the original ones.

    Originals are the clusters of the Kronecker initialisation, as many as the members of the level
    below. `group[c]` is the active cluster standing for original c (-1 when c died) and
    `share[c]` its fraction of that active cluster's mass.
    """

    active_p_s_given_prev: np.ndarray  # (A_{k-1}, A_k): rows = active members of the level below
    active_p_s: np.ndarray  # (A_k,)
    active_p_t_given_s: np.ndarray  # (A_k, T_k)
    group: np.ndarray  # (C_k,) int
    share: np.ndarray  # (C_k,) float
    member_group: (
        np.ndarray
    )  # (C_{k-1},) int: active row standing for each original member (-1: dead)

    @property
    def n_clusters(self) -> int:
        return int(self.group.shape[0])

    @property
    def n_active(self) -> int:
        return int(self.active_p_s.shape[0])

    @property
    def p_s_given_prev(self) -> np.ndarray:
        """p(s_k|s_{k-1}): (C_{k-1}, C_k), rows = original members below, columns = original clusters."""
        alive = self.group >= 0
        # A member of zero mass carries no information: its row is the prior p(s_k).
        rows = np.vstack([self.active_p_s_given_prev, self.active_p_s[None, :]])
        member_rows = np.where(self.member_group >= 0, self.member_group, rows.shape[0] - 1)
        full = np.zeros((self.member_group.shape[0], self.n_clusters))
        full[:, alive] = rows[member_rows][:, self.group[alive]] * self.share[alive]
        return full

    @property
    def p_s(self) -> np.ndarray:
        """p(s_k): (C_k,), dead clusters 0."""
        out = np.zeros(self.n_clusters)
        alive = self.group >= 0
        out[alive] = self.active_p_s[self.group[alive]] * self.share[alive]
        return out

    @property
    def p_t_given_s(self) -> np.ndarray:
        """p(t_k|s_k): (C_k, T_k); rows of dead clusters are uniform."""
        n_t = self.active_p_t_given_s.shape[1]
        out = np.full((self.n_clusters, n_t), 1.0 / n_t)
        alive = self.group >= 0
        out[alive] = self.active_p_t_given_s[self.group[alive]]
        return out

    def _member_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Active rows plus the prior (for zero-mass members), and each original member's row."""
        rows = np.vstack([self.active_p_s_given_prev, self.active_p_s[None, :]])
        member_rows = np.where(self.member_group >= 0, self.member_group, rows.shape[0] - 1)
        return rows, member_rows

    @property
    def assignment(self) -> np.ndarray:
        """argmax_c p(c|member) for every original member (ties: lowest original index).

        Computed on the active form: within an active cluster the original with the largest share
        (lowest index on ties) is the only candidate, so the dense map is never formed.
        """
        alive = np.flatnonzero(self.group >= 0)
        n_active = self.n_active
        top_share = np.zeros(n_active)
        np.maximum.at(top_share, self.group[alive], self.share[alive])
        is_top = self.share[alive] == top_share[self.group[alive]]
        top_orig = np.full(n_active, self.n_clusters, dtype=np.int64)
        np.minimum.at(top_orig, self.group[alive][is_top], alive[is_top])
        rows, member_rows = self._member_rows()
        scores = rows * top_share[None, :]
        best = scores.max(axis=1, keepdims=True)
        candidates = np.where(scores == best, top_orig[None, :], self.n_clusters)
        return candidates.min(axis=1)[member_rows]

    @property
    def active_assignment(self) -> np.ndarray:
        """argmax over active clusters for every active member: (A_{k-1},)."""
        return np.argmax(self.active_p_s_given_prev, axis=1)


@dataclass(frozen=True)
class HIBResult:
    """Output of `solve_hib`."""

    levels: tuple[HIBLevel, ...]
    objective: np.ndarray  # one value per iteration
    converged: bool
    monotone: bool
    """The objective never rose by more than MONOTONE_SLACK between iterations.

    Not guaranteed: with the paper's KL direction the update is not a coordinate descent on the
    objective, which can rise; with the textbook direction and n = 1 (Blahut-Arimoto) it cannot.
    """
    iterations: int
    p_x: np.ndarray
    relevance: tuple[np.ndarray, ...]  # p(t_k|x) for k = 1..n, each (N, T_k)
    config: HIBConfig = field(default_factory=HIBConfig)
    label_changes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Per iteration, how many primitives changed their cluster at some level (the first: N)."""

    def to_json(self, sparse_threshold: float | None = None) -> dict:
        """The `ashita hib` output contract (docs/formats.md): dense, all clusters as columns.

        Extra keys beyond the contract: "monotone" and the resolved "config". With `sparse_threshold`,
        each level's "p_s_given_prev" is the solver's factored form, {"format": "factored",
        "shape": [C_prev, C], "threshold", "active_shape", "member_row", "group", "share", "rows",
        "cols", "values"}: p(c | m) = A[member_row[m], group[c]] * share[c] (0 where group[c] = -1), with
        the active matrix A given by the COO triplets of its entries > threshold (its last row is
        the prior, for members of zero mass). A row omits at most threshold x (active clusters) of
        mass, and the file grows with the non-negligible active entries, not with N^2.
        """

        def maps(level: HIBLevel) -> object:
            if sparse_threshold is None:
                return level.p_s_given_prev.tolist()
            rows, member_rows = level._member_rows()
            coo = sparse.coo_matrix(np.where(rows > sparse_threshold, rows, 0.0))
            return {
                "format": "factored",
                "shape": [int(level.member_group.shape[0]), level.n_clusters],
                "threshold": float(sparse_threshold),
                "active_shape": [int(v) for v in rows.shape],
                "member_row": member_rows.tolist(),
                "group": level.group.tolist(),
                "share": level.share.tolist(),
                "rows": coo.row.tolist(),
                "cols": coo.col.tolist(),
                "values": coo.data.tolist(),
            }

        return {
            "converged": bool(self.converged),
            "monotone": bool(self.monotone),
            "iterations": int(self.iterations),
            "objective": [float(v) for v in self.objective],
            "config": {
                "beta": float(self.config.beta),
                "min_iters": int(self.config.min_iters),
                "max_iters": int(self.config.max_iters),
                "tol": float(self.config.tol),
                "kl_direction": self.config.kl_direction.value,
                "merge_copies": bool(self.config.merge_copies),
                "merge_tol": self.config.effective_merge_tol,
                "precision": "float32" if self.config.effective_float32 else "float64",
                "stop_rule": self.config.stop_rule.value,
                "settle_iters": int(self.config.settle_iters),
                "settle_tol": float(self.config.settle_tol),
            },
            "levels": [
                {
                    "p_s_given_prev": maps(level),
                    "p_s": level.p_s.tolist(),
                    "p_t_given_s": level.p_t_given_s.tolist(),
                    "assignment": level.assignment.tolist(),
                }
                for level in self.levels
            ],
        }


def chain_relevance(relevance: np.ndarray, chain: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """p(t_k|x) for k = 1..n from p(t_1|x) and the hierarchy's p(t_k|t_{k-1})."""
    out = [np.asarray(relevance, dtype=np.float64)]
    for link in chain:
        out.append(out[-1] @ np.asarray(link, dtype=np.float64))
    return tuple(out)


def validate_problem(
    relevance: np.ndarray, chain: Sequence[np.ndarray], p_x: np.ndarray | None
) -> None:
    """Raise AshitaError with a one-line reason if the H-IB inputs are malformed."""

    def check_stochastic(matrix: np.ndarray, name: str) -> None:
        if matrix.ndim != 2 or 0 in matrix.shape:
            raise AshitaError(f"{name} must be a non-empty 2-D matrix, got shape {matrix.shape}")
        if not np.all(np.isfinite(matrix)):
            raise AshitaError(f"{name} has NaN or infinite entries")
        if np.any(matrix < 0):
            raise AshitaError(f"{name} has negative entries")
        sums = matrix.sum(axis=1)
        bad = np.flatnonzero(np.abs(sums - 1) > 1e-6)
        if bad.size:
            raise AshitaError(f"{name} row {bad[0]} sums to {sums[bad[0]]:.6g}, not 1")

    check_stochastic(relevance, "relevance")
    width = relevance.shape[1]
    for k, link in enumerate(chain):
        name = f"chain[{k}]"
        if link.ndim != 2 or link.shape[0] != width:
            raise AshitaError(
                f"{name} has shape {link.shape}, expected {width} rows (one per value of the level below)"
            )
        check_stochastic(link, name)
        width = link.shape[1]
    if p_x is not None:
        if p_x.shape != (relevance.shape[0],):
            raise AshitaError(f"p_x has shape {p_x.shape}, expected ({relevance.shape[0]},)")
        if not np.all(np.isfinite(p_x)) or np.any(p_x < 0) or abs(p_x.sum() - 1) > 1e-6:
            raise AshitaError("p_x must be non-negative, finite and sum to 1")


#: A map p(s_k|s_{k-1}) over active clusters: a dense np.ndarray, or a scipy.sparse.csr_matrix
#: when large under float32 logits (`_State._update_sparse`). (Any: scipy has no type stubs.)
Map: TypeAlias = Any
#: Maps with at least this many entries (members x clusters) are kept sparse under float32 logits.
SPARSE_MIN_ELEMS = 1 << 20
#: Maps with at least this many entries store their values in float32 under float32 logits
#: (smaller maps: float64, as the strict rule's).
FLOAT32_MIN_ELEMS = 1 << 20
#: Problems of at least this many (N^2) Kronecker entries merge near-copies of a level together
#: with the identity levels above at the start (float32 logits; `_State._start_merge`).
START_MERGE_MIN_ELEMS = 1 << 20
#: Sparse updates over more entries than this take their candidate clusters from the previous map.
FULL_UPDATE_ELEMS = 1 << 24
#: A sparse update whose first row block keeps more than this fraction of its entries is dense.
DENSE_FRACTION = 0.5
# Rows per block of a candidate-restricted sparse update.
_CANDIDATE_ROWS = 128
# Rows sampled to estimate a sparse update's density.
_DENSITY_SAMPLE = 256
# Stand-in for log(0) of a dead cluster's mass: exp() of it is an exact 0 and 0 * it is 0, not NaN.
_DEAD_LOG = -1e300
# Elements of one row block of the softmax: bounds the logits buffer (4 MB), not slower than one block.
_BLOCK_ELEMS = 1 << 19
# Clusters whose mass falls below this die (exact zero): far below anything that matters, far
# enough above the subnormal range (1e-308) that the conditionals of live clusters keep full precision.
MASS_FLOOR = 1e-280
# Logits (after subtracting the row maximum) are clipped here before exp(): exp(-700) ~ 1e-304 is
# still a normal number, so exp stays on its fast path, and a cluster fed only such entries has mass
# below MASS_FLOOR and dies exactly as it would have with the underflowed zeros.
LOGIT_FLOOR = -700.0
# The same in float32 (whose smallest normal number is 1.2e-38), and exp() of it.
_LOGIT_FLOOR_32 = np.float32(-80.0)
_EXP_FLOOR_32 = np.exp(_LOGIT_FLOOR_32)
#: Sparse maps keep the entries above this fraction of their row's largest (see `_update_sparse`).
SPARSE_FLOOR = 1e-12
_SPARSE_LOGIT_FLOOR = np.float32(np.log(SPARSE_FLOOR))
_SPARSE_EXP_FLOOR = np.exp(_SPARSE_LOGIT_FLOOR)
# Entries of a float32 map converted to float64 at a time when it meets float64 operands (masses,
# joints, lifted features): bounded temporaries (8 MB), never a float64 copy of the whole map.
_CAST_BLOCK_ELEMS = 1 << 20
# Largest rise of the objective between iterations still counted as rounding (`HIBResult.monotone`).
MONOTONE_SLACK = 1e-12


class _State:
    """Active maps, masses and conditionals of all levels (index 0 = the primitives).

    Only p(s_k, t_k) is stored per level: p(t_i|s_k) for i > k follows through the hierarchy's
    chain, p(t_i|s_k) = p(t_k|s_k) @ p(t_i|t_k), because T_i <- T_k <- X is a Markov chain.
    """

    def __init__(
        self,
        relevance: tuple[np.ndarray, ...],
        links: Sequence[np.ndarray],
        p_x: np.ndarray,
        beta: float,
        direction: KLDirection,
        dtype: type = np.float64,
    ):
        self.n = len(relevance)
        self.dtype = np.dtype(dtype)
        self.beta = beta
        self.paper = direction is KLDirection.PAPER
        self.links = [np.zeros((0, 0))] + list(links)  # links[j] = p(t_{j+1} | t_j), j = 1..n-1
        widths = [r.shape[1] for r in relevance]
        # expand[j] = [I | p(t_{j+1}|t_j) | p(t_{j+2}|t_j) | ...]: (T_j, T_j + ... + T_n)
        self.expand: list[np.ndarray] = [np.zeros((0, 0))] * (self.n + 1)
        for j in range(self.n, 0, -1):
            blocks = [np.eye(widths[j - 1])]
            if j < self.n:
                blocks.append(self.links[j] @ self.expand[j + 1])
            self.expand[j] = np.concatenate(blocks, axis=1)
        n_x = p_x.shape[0]
        members = np.concatenate(relevance, axis=1)  # p(t_i|x) for i = 1..n: (N, W_1)
        # The primitives' side of the level-1 update never changes: built once.
        self.members0 = np.concatenate(
            [beta * (safe_log(members) if self.paper else members), np.ones((n_x, 1))], axis=1
        ).astype(self.dtype)
        # None: the identity of the Kronecker start, never formed (N x N) until needed.
        self.maps: list[Map | None] = [np.zeros((0, 0))] + [None] * self.n
        self.group = [np.arange(n_x) for _ in range(self.n + 1)]
        self.share = [np.ones(n_x) for _ in range(self.n + 1)]
        self.mass: list[np.ndarray] = [p_x] * (self.n + 1)
        self.joint0 = p_x[:, None] * relevance[0]  # p(x, t_1)
        self.joint: list[np.ndarray] = [self.joint0] * (self.n + 1)  # joint[k] = p(s_k, t_k)
        self.q: list[np.ndarray] = [relevance[0]] + [np.zeros((0, 0))] * self.n  # p(t_k | s_k)
        self.row_plogp: list[np.ndarray] = [np.zeros(n_x) for _ in range(self.n + 1)]
        # best[k]: most likely active cluster of level k for each active member (from `update`).
        self.best: list[np.ndarray] = [np.arange(n_x) for _ in range(self.n + 1)]
        # support[k]: a sparse maps[k]'s nonzeros, columns relabelled by compaction (see `update`).
        self.support: list[_Support | None] = [None] * (self.n + 1)
        self.refresh(1)

    def refresh(self, start: int) -> None:
        """Recompute masses, joints and conditionals of levels >= start from the maps.

        Mass and joint come out of one product: the column of ones appended to p(s_{k-1}, t_k)
        sums the map's rows weighted by p(s_{k-1}), i.e. p(s_k).
        """
        for j in range(start, self.n + 1):
            below = self.joint0 if j == 1 else self.joint[j - 1] @ self.links[j - 1]
            below = np.concatenate([below, self.mass[j - 1][:, None]], axis=1)
            # (below^T @ map)^T: BLAS is faster on this orientation than on map^T @ below.
            below_t = np.ascontiguousarray(below.T)
            both = below_t.copy() if self.maps[j] is None else _left_product(below_t, self.maps[j])
            dying = (both[-1] > 0) & (both[-1] < MASS_FLOOR)
            if dying.any():
                self.mass[j] = both[-1]
                self.bury(j, dying)
                both = _left_product(below_t, self.maps[j])
            self.mass[j] = both[-1]
            self.joint[j] = both[:-1].T
            self.q[j] = self.joint[j] / np.maximum(self.mass[j], LOG_FLOOR)[:, None]

    def dense_map(self, j: int) -> Map:
        """maps[j], formed if it is still the identity (sparse where maps may be sparse)."""
        matrix = self.maps[j]
        if matrix is None:
            size = self.mass[j - 1].shape[0]
            matrix = (
                sparse.identity(size, dtype=self._map_dtype(size, size), format="csr")
                if self._sparse_size(size, size)
                else np.eye(size)
            )
            self.maps[j] = matrix
        return matrix

    def _sparse_size(self, n_members: int, n_clusters: int) -> bool:
        """Whether a map of this shape is kept sparse (when sparse enough): float32 logits
        (entries below exp(-80) of their row's largest are exact zeros, so the sparse map holds
        exactly the nonzeros) and at least SPARSE_MIN_ELEMS entries (small maps stay dense: no
        sparse overhead)."""
        return self.dtype == np.float32 and n_members * n_clusters >= SPARSE_MIN_ELEMS

    def _map_dtype(self, n_members: int, n_clusters: int) -> type:
        """Storage of a map's values: float32 for maps of at least FLOAT32_MIN_ELEMS entries under
        float32 logits (half the memory; the values have float32 precision already, from the
        float32 exp), else float64 (small maps: results as before). Masses, joints and lifted
        features are always summed in float64 (`_left_product`, `_right_product`)."""
        if self.dtype == np.float32 and n_members * n_clusters >= FLOAT32_MIN_ELEMS:
            return np.float32
        return np.float64

    def _start_merge(self, k: int) -> bool:
        """Whether compaction of level k merges the levels above along with it: large problems
        (float32 logits, N^2 >= START_MERGE_MIN_ELEMS) at the start, when every map above level k
        is still the identity of the Kronecker start.

        Then two clusters of level k whose p(t_k|s_k) agree (so do p(t_j|s_k), j > k, through
        the chain) are copies together with the clusters of every level above they map to: the
        whole column is merged, the maps above stay identities over fewer clusters. Without it
        these near-copies are merged one iteration later, after the first update of the level
        above has formed an A_{k} x A_{k+1} map over all of them (the first iteration's peak
        of memory and time on large problems)."""
        if k >= self.n or self.dtype != np.float32:
            return False
        size = self.mass[k].shape[0]
        if size * size < START_MERGE_MIN_ELEMS:
            return False
        return all(
            self.maps[j] is None and self.mass[j].shape[0] == size for j in range(k + 1, self.n + 1)
        )

    def bury(self, j: int, dying: np.ndarray) -> None:
        """Set clusters of level j whose mass fell below MASS_FLOOR to exactly zero mass.

        Their conditionals would be ratios of subnormal numbers, so their p(t|s) (and the maps of
        members that feed them) would depend on rounding noise; dead clusters stay dead.
        """
        probs = self.dense_map(j)
        if sparse.issparse(probs):
            self._bury_sparse(j, dying, probs)
            return
        probs[:, dying] = 0.0
        alive_prior = np.where(dying, 0.0, self.mass[j])
        if probs.dtype == np.float32:
            # The same steps in place (no float64 or fancy-indexed copy of the map).
            sums = probs.sum(axis=1, dtype=np.float64)
            empty = sums <= 0
            probs *= (1.0 / np.where(empty, 1.0, sums))[:, None]
            probs[empty] = alive_prior / alive_prior.sum()
            self.row_plogp[j] = _row_plogp(probs)
            self.mass[j] = _left_product(self.mass[j - 1][None, :], probs)[0]
            return
        sums = probs.sum(axis=1)
        empty = sums <= 0
        probs[~empty] /= sums[~empty, None]
        # A member that fed only dying clusters has mass below the floor itself: give it the prior.
        probs[empty] = alive_prior / alive_prior.sum()
        self.row_plogp[j] = np.sum(xlogy(probs, probs), axis=1)
        self.mass[j] = self.mass[j - 1] @ probs

    def _bury_sparse(self, j: int, dying: np.ndarray, probs: sparse.csr_matrix) -> None:
        """`bury` on a sparse map: the same steps on its nonzeros."""
        probs = probs.tocsr(copy=True)
        probs.data[dying[probs.indices]] = 0.0
        probs.eliminate_zeros()
        sums = np.asarray(probs.sum(axis=1)).ravel()
        empty = sums <= 0
        counts = np.diff(probs.indptr)
        probs.data /= np.repeat(np.where(empty, 1.0, sums), counts)
        if empty.any():
            alive_prior = np.where(dying, 0.0, self.mass[j])
            prior = sparse.csr_matrix(alive_prior / alive_prior.sum())
            picks = sparse.csr_matrix(
                (np.ones(int(empty.sum())), (np.flatnonzero(empty), np.zeros(int(empty.sum())))),
                shape=(probs.shape[0], 1),
            )
            probs = (probs + picks @ prior).tocsr()
            probs.sort_indices()
            counts = np.diff(probs.indptr)
        self.maps[j] = probs
        rows = np.repeat(np.arange(probs.shape[0]), counts)
        values = probs.data.astype(np.float64)
        self.row_plogp[j] = np.bincount(
            rows, weights=xlogy(values, values), minlength=probs.shape[0]
        )
        self.mass[j] = _left_product(self.mass[j - 1][None, :], probs)[0]

    def cluster_features(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Clusters' side of the level-k distance: (A_k, W_k) features and (A_k,) offsets.

        Column blocks i = k..n hold p(s_i|s_k) @ f(p(t_i|s_i)) (f = identity for the paper's
        direction, log for the textbook one), evaluated right to left (Horner), so each map is
        applied once and the composition p(s_i|s_k) is never formed. The paper's offset is
        sum_i p(s_i|s_k) @ sum_t p log p.
        """
        features: np.ndarray | None = None
        offset: np.ndarray | None = None
        for i in range(self.n, k - 1, -1):
            q = self.q[i]
            own = q if self.paper else safe_log(q)
            neg_entropy = np.sum(xlogy(q, q), axis=1) if self.paper else np.zeros(q.shape[0])
            if features is None:
                features, offset = own, neg_entropy
            else:
                assert offset is not None
                stacked = np.concatenate([features, offset[:, None]], axis=1)
                up = self.maps[i + 1]
                lifted = stacked if up is None else _right_product(up, stacked)
                features = np.concatenate([own, lifted[:, :-1]], axis=1)
                offset = neg_entropy + lifted[:, -1]
        assert features is not None and offset is not None
        return features, offset

    def _support_of(self, k: int, matrix: sparse.csr_matrix) -> _Support:
        """The support of level k's sparse map `matrix`; level 1 orders its rows by the update's
        argmax (`best`), the others by their first nonzero column."""
        return _Support.of(matrix, self.best[k] if k == 1 else None)

    def update(self, k: int) -> None:
        """The H-IB update of p(s_k|s_{k-1}) with all else fixed.

        logits = log p(s_k) - beta * d = [beta * member features, 1] @ [cluster features, bias]^T,
        so the distance, offsets and prior come out of one matrix product; the softmax runs over
        row blocks that stay in cache. Terms constant per member cancel in the normalisation.
        """
        previous = self.maps[k]
        # Candidates of `_update_sparse`: the previous sparse map's support (relabelled by
        # `compact`, or the map itself when compaction left the level as it was), handed over
        # through the state, which drops it once its candidate blocks are known (its indices are
        # as large as the previous map's).
        if (
            self.support[k] is None
            and previous is not None
            and sparse.issparse(previous)
            and previous.shape[0] * previous.shape[1] > FULL_UPDATE_ELEMS
        ):
            self.support[k] = self._support_of(k, previous)
        del previous  # (the support keeps only the sparse map's indices)
        self.maps[k] = None  # not read below; frees the old map before the new one is allocated
        features, offset = self.cluster_features(k)
        mass = self.mass[k]
        with np.errstate(divide="ignore"):
            log_mass = np.where(mass > 0, np.log(mass), _DEAD_LOG)
        bias = log_mass - self.beta * offset
        clusters_t = np.ascontiguousarray(np.concatenate([features, bias[:, None]], axis=1).T)
        if k == 1:
            members = self.members0
        else:
            below = self.q[k - 1] @ self.expand[k - 1][:, self.q[k - 1].shape[1] :]
            side = safe_log(below) if self.paper else below
            members = np.concatenate([self.beta * side, np.ones((side.shape[0], 1))], axis=1)
        n_members, n_clusters = members.shape[0], clusters_t.shape[1]
        members = members.astype(self.dtype, copy=False)
        clusters_t = clusters_t.astype(self.dtype, copy=False)
        single = self.dtype == np.float32
        floor = _LOGIT_FLOOR_32 if single else LOGIT_FLOOR
        if self._sparse_size(n_members, n_clusters):
            if self._update_sparse(k, members, clusters_t):
                return
        self.support[k] = None
        # Large maps (float32 logits) are stored in float32: half the memory, and their values
        # have float32 precision already; masses and joints are still summed in float64.
        probs: np.ndarray = np.empty(
            (n_members, n_clusters), dtype=self._map_dtype(n_members, n_clusters)
        )
        plogp = np.empty(n_members)
        best = np.empty(n_members, dtype=np.int64)
        step = max(8, _BLOCK_ELEMS // max(n_clusters, 1))
        buffer = np.empty((min(step, n_members), n_clusters), dtype=self.dtype)
        scratch = np.empty_like(buffer) if single else None
        for start in range(0, n_members, step):
            stop = min(start + step, n_members)
            logits = buffer[: stop - start]
            np.matmul(members[start:stop], clusters_t, out=logits)
            top = np.argmax(logits, axis=1)
            best[start:stop] = top
            logits -= logits[np.arange(stop - start), top][:, None]
            # exp() of a logit below the floor would be subnormal or 0 (and 8-75x slower):
            # clipped, it is ~1e-304, which no sum, mass or entropy can tell from 0.
            np.maximum(logits, floor, out=logits)
            block = probs[start:stop]
            if single:
                # exp in float32, then minus exp(floor) into the float64 block: clipped entries
                # become exact zeros (so clusters fed only by them die), the others move by 2e-35.
                assert scratch is not None
                ex = scratch[: stop - start]
                np.exp(logits, out=ex)
                np.subtract(ex, _EXP_FLOOR_32, out=block)
                plogp_num = np.einsum("ij,ij->i", ex, logits, dtype=np.float64)
            else:
                np.exp(logits, out=block)
                plogp_num = np.einsum("ij,ij->i", block, logits)
            norm = block.sum(axis=1, dtype=np.float64)
            # sum_c p log p = sum_c e^l l / Z - log Z, with e^l = Z p.
            plogp[start:stop] = plogp_num / norm - np.log(norm)
            block *= (1.0 / norm)[:, None]
        self.maps[k] = probs
        self.row_plogp[k] = plogp
        self.best[k] = best
        self.refresh(k)

    def _update_sparse(
        self,
        k: int,
        members: np.ndarray,
        clusters_t: np.ndarray,
    ) -> bool:
        """`update` (float32) into a sparse map: only the entries above the floor are kept.

        Returns False (and changes nothing) when a sample of rows keeps more than DENSE_FRACTION
        of its entries: such a map (the top level's at the start, whose few relevance values put
        all its clusters near one another, or a flat relevance's) is cheaper dense.

        The logits of a row block are formed densely (bounded buffer), as in `update`; the entries
        at or below exp(-80) of their row's largest, exact zeros in the dense float32 update, are
        not stored, so the map's memory grows with its nonzeros (tens to a few hundred per row at
        beta = 10), not with members x clusters, and exp() runs only on the kept entries.

        Candidates: while members x clusters exceeds FULL_UPDATE_ELEMS and the previous map is
        known (`support[k]`, its columns merged as the clusters were), a block of rows gets logits
        only for the clusters some row of the block had a nonzero entry for in the previous
        iteration; rows are blocked in order of their previous most likely cluster, so a block's
        rows share most of their support. Clusters only merge or die between iterations, and an
        entry that was below exp(-80) of its row's largest rarely rises above it in one update;
        once the problem is small enough every update is over all clusters again, so the
        solver ends on full updates. `benchmarks/hib_scaling.py` measures the effect (fraction
        of points with the strict solution's clusters).
        """
        n_members, n_clusters = members.shape[0], clusters_t.shape[1]
        support = self.support[k]
        self.support[k] = None
        plogp = np.empty(n_members)
        best = np.empty(n_members, dtype=np.int64)
        # Entries are produced block by block in the order of `order`'s rows, each row's columns
        # ascending: a CSR over the rows in that order, put back in member order at the end.
        counts = np.empty(n_members, dtype=np.int64)
        blocks: list[tuple[np.ndarray | slice, np.ndarray | None]] = []
        order: np.ndarray | None = None
        # Density of the map from a sample of rows spread over all members (all clusters).
        sample = members[:: max(1, n_members // _DENSITY_SAMPLE)] @ clusters_t
        sample -= sample.max(axis=1, keepdims=True)
        kept_in_sample = np.count_nonzero(sample > _SPARSE_LOGIT_FLOOR)
        if kept_in_sample > DENSE_FRACTION * sample.size:
            return False
        expected = int(kept_in_sample / sample.shape[0] * n_members)
        if support is not None and n_members * n_clusters > FULL_UPDATE_ELEMS:
            order = np.argsort(support.renamed_lead, kind="stable")
            marks = np.zeros(n_clusters, dtype=bool)
            for start in range(0, n_members, _CANDIDATE_ROWS):
                chunk = order[start : start + _CANDIDATE_ROWS]
                blocks.append((chunk, support.candidates(chunk, marks)))
            del support  # its indices are not needed any more: freed before the new map is built
        else:
            step = max(8, _BLOCK_ELEMS // max(n_clusters, 1))
            blocks = [
                (slice(start, min(start + step, n_members)), None)
                for start in range(0, n_members, step)
            ]
        # The map's entries go straight into buffers sized from the expected count (grown if
        # short): no list of blocks to concatenate, i.e. no second copy of the map at its peak.
        store = self._map_dtype(n_members, n_clusters)
        data: np.ndarray = np.empty(int(expected * 1.2) + 1024, dtype=store)
        indices = np.empty(data.shape[0], dtype=np.int32)
        done = nnz = 0
        for rows, candidates in blocks:
            block_members = members[rows]
            block_clusters = clusters_t if candidates is None else clusters_t[:, candidates]
            logits = block_members @ block_clusters
            n_rows = logits.shape[0]
            top = np.argmax(logits, axis=1)
            best[rows] = top if candidates is None else candidates[top]
            logits -= logits[np.arange(n_rows), top][:, None]
            mask = logits > _SPARSE_LOGIT_FLOOR
            flat = np.flatnonzero(mask)
            block_counts = np.count_nonzero(mask, axis=1)
            row = np.repeat(np.arange(n_rows), block_counts)
            col = flat - row * logits.shape[1]
            kept = logits.reshape(-1)[flat]
            ex = np.exp(kept)
            value = (ex - _SPARSE_EXP_FLOOR).astype(np.float64)
            norm = np.bincount(row, weights=value, minlength=n_rows)
            plogp_num = np.bincount(row, weights=ex.astype(np.float64) * kept, minlength=n_rows)
            plogp[rows] = plogp_num / norm - np.log(norm)
            value *= np.repeat(1.0 / norm, block_counts)
            counts[done : done + n_rows] = block_counts
            done += n_rows
            if nnz + value.shape[0] > data.shape[0]:
                size = max(int(data.shape[0] * 1.5), nnz + value.shape[0])
                data = np.concatenate([data[:nnz], np.empty(size - nnz, dtype=store)])
                indices = np.concatenate([indices[:nnz], np.empty(size - nnz, dtype=np.int32)])
            data[nnz : nnz + value.shape[0]] = value
            indices[nnz : nnz + value.shape[0]] = col if candidates is None else candidates[col]
            nnz += value.shape[0]
        # Trimmed to the entries (in place: realloc shrinks without a copy), so the map holds no
        # slack from the estimate.
        data.resize(nnz, refcheck=False)
        indices.resize(nnz, refcheck=False)
        index_type = np.int32 if nnz < np.iinfo(np.int32).max else np.int64
        indptr = np.zeros(n_members + 1, dtype=index_type)
        np.cumsum(counts, out=indptr[1:])
        probs = sparse.csr_matrix(
            (data, indices.astype(index_type, copy=False), indptr),
            shape=(n_members, n_clusters),
        )
        del data, indices
        if order is not None:
            probs = probs[np.argsort(order, kind="stable")]  # (the row-ordered copy is freed)
        self.maps[k] = probs
        self.row_plogp[k] = plogp
        self.best[k] = best
        self.refresh(k)
        return True

    def objective(self) -> float:
        """sum_k I(S_{k-1}; S_k) - beta * sum_k I(T_k; S_k), in nats."""
        total = 0.0
        for k in range(1, self.n + 1):
            mass = self.mass[k]
            total += float(self.mass[k - 1] @ self.row_plogp[k]) - float(np.sum(xlogy(mass, mass)))
            joint_t = self.joint[k]
            p_t = joint_t.sum(axis=0)
            ratio_t = self.q[k] / np.maximum(p_t, LOG_FLOOR)[None, :]
            total -= self.beta * float(np.sum(xlogy(joint_t, np.where(joint_t > 0, ratio_t, 1.0))))
        return total

    def labels(self) -> np.ndarray:
        """(n, N) int: each primitive's most likely cluster at every level, as an original index.

        Level k's label of primitive x is the first original of the active cluster that the
        primitive's level-(k-1) cluster is most likely mapped to (hard assignments composed up the
        levels), so labels do not depend on how active clusters are numbered.
        """
        out = np.empty((self.n, self.best[1].shape[0]), dtype=np.int64)
        path = np.arange(self.best[1].shape[0])
        for k in range(1, self.n + 1):
            group = self.group[k]
            alive = np.flatnonzero(group >= 0)
            first = np.full(self.mass[k].shape[0], group.shape[0], dtype=np.int64)
            np.minimum.at(first, group[alive], alive)
            path = self.best[k][path]
            out[k - 1] = first[path]
        return out

    def compact(self, k: int, tol: float) -> None:
        """Drop dead clusters of level k and merge copies (see module docstring).

        Runs only right before `update(k)`: maps[k] is left without valid columns."""
        self.group[k], self.share[k], emptied = _prune_originals(
            self.group[k], self.share[k], self.mass[k]
        )
        if emptied.any():
            self.bury(k, emptied)
            self.joint[k][emptied] = 0.0
            self.q[k][emptied] = 0.0
        mass = self.mass[k]
        alive = mass > 0
        up = self.maps[k + 1] if k < self.n else None
        # Under the identity map above (the start) no two clusters are copies, unless the
        # levels above are merged with them (`_start_merge`).
        start = self._start_merge(k)
        groups = np.where(
            alive,
            np.arange(mass.shape[0])
            if k < self.n and up is None and not start
            else _copy_groups(self.q[k], up, tol),
            -1,
        )
        if alive.all() and np.unique(groups).shape[0] == groups.shape[0]:
            return
        if k < self.n and not start:
            self.dense_map(k + 1)  # formed while mass[k] still has its old size
        # Active clusters are renumbered in order of their first original, so ordering stays stable.
        _, first, inverse = np.unique(groups, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        live_groups = np.flatnonzero(groups[first] >= 0)
        live_groups = live_groups[np.argsort(first[live_groups], kind="stable")]
        relabel = np.full(first.shape[0], -1)
        relabel[live_groups] = np.arange(live_groups.shape[0])
        target = relabel[inverse]  # active cluster -> new active cluster, -1 if dead
        merged = _GroupSum(target, live_groups.shape[0])
        new_mass = merged.rows(mass)
        rows = merged.members
        within = np.zeros_like(mass)
        within[rows] = mass[rows] / new_mass[target[rows]]
        # Originals: rewrite group and share through the merge.
        self.group[k], self.share[k] = _merged_originals(
            self.group[k], self.share[k], target, within
        )
        # maps[k]'s columns are not merged: `update(k)` rewrites maps[k] before anything reads it
        # (compaction runs only right before the update of its level). A sparse map's support is
        # kept, relabelled: it gives `update(k)` its candidate clusters.
        previous = self.maps[k]
        self.maps[k] = np.empty((0, 0))
        if (
            previous is not None
            and sparse.issparse(previous)
            and previous.shape[0] * new_mass.shape[0] > FULL_UPDATE_ELEMS
        ):
            known = self.support[k]
            if known is None:
                known = self._support_of(k, previous)
            self.support[k] = known.renamed(target)
        del previous  # its values are not needed: freed before the merges below allocate
        self.mass[k] = new_mass
        self.joint[k] = merged.rows(self.joint[k])
        self.q[k] = self.joint[k] / np.maximum(new_mass, LOG_FLOOR)[:, None]
        if start:
            # The levels above, still the identity over level k's clusters, merge the same way:
            # their clusters stand for the same mass and p(t_j|.) = p(t_k|.) @ p(t_j|t_k).
            for j in range(k + 1, self.n + 1):
                self.group[j], self.share[j] = _merged_originals(
                    self.group[j], self.share[j], target, within
                )
                self.mass[j] = new_mass.copy()
                self.joint[j] = merged.rows(self.joint[j])
                self.q[j] = self.joint[j] / np.maximum(new_mass, LOG_FLOOR)[:, None]
                self.row_plogp[j] = np.zeros(new_mass.shape[0])
                self.best[j] = np.arange(new_mass.shape[0])
        elif k < self.n:
            # Merged members' rows above are copies; their mass-weighted mean keeps rounding exact.
            denom = np.maximum(new_mass, LOG_FLOOR)
            above = self.maps[k + 1]
            assert above is not None  # formed above, before the merge
            if above.dtype == np.float32:
                # The same mean with the weights mass / merged mass (<= 1) in float32: no float64
                # copy of the map (masses themselves can be far below float32's range).
                self.maps[k + 1] = merged.weighted_rows(above, within.astype(np.float32))
            else:
                self.maps[k + 1] = _divide_rows(merged.weighted_rows(above, mass), denom)
            self.row_plogp[k + 1] = merged.rows(self.row_plogp[k + 1] * mass) / denom
        # Levels above are unchanged: they see level k only through sums over copies.


@dataclass(frozen=True)
class _Support:
    """Where a sparse map's rows are nonzero (CSR indptr / indices), the column of each row's
    largest entry (`lead`, to block rows by), and the renaming of columns by compaction since
    (`target`: old -> new active cluster, -1 dead; None: not renamed)."""

    indptr: np.ndarray
    indices: np.ndarray
    lead: np.ndarray
    target: np.ndarray | None = None

    @staticmethod
    def of(matrix: sparse.csr_matrix, lead: np.ndarray | None = None) -> _Support:
        """The support of `matrix`; `lead` if known (the update's argmax), else each row's first
        nonzero column (a key that only orders rows into blocks; no pass over all entries)."""
        if lead is None:
            starts = np.minimum(matrix.indptr[:-1], max(matrix.indices.shape[0] - 1, 0))
            lead = matrix.indices[starts] if matrix.indices.shape[0] else np.zeros(0, np.int64)
            lead = np.where(np.diff(matrix.indptr) > 0, lead, 0)
        return _Support(matrix.indptr, matrix.indices, lead)

    def renamed(self, target: np.ndarray) -> _Support:
        """Columns renamed through `target` (old -> new, -1 dropped), composed with any earlier."""
        if self.target is not None:
            target = np.where(self.target >= 0, target[np.maximum(self.target, 0)], -1)
        return _Support(self.indptr, self.indices, self.lead, target)

    def candidates(self, rows: np.ndarray, marks: np.ndarray) -> np.ndarray:
        """Ascending (renamed) columns where any of `rows` is nonzero. `marks`: zeroed scratch
        of the new column count, left zeroed (it also removes the repeats)."""
        starts, stops = self.indptr[rows], self.indptr[rows + 1]
        lengths = stops - starts
        offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
        old = self.indices[np.arange(int(lengths.sum())) + offsets]
        if self.target is not None:
            old = self.target[old]
            old = old[old >= 0]
        marks[old] = True
        out = np.flatnonzero(marks)
        marks[out] = False
        return out

    @property
    def renamed_lead(self) -> np.ndarray:
        if self.target is None:
            return self.lead
        return np.maximum(self.target[self.lead], 0)


class _GroupSum:
    """Sums of rows over groups: target[i] = new index of i, -1 = dropped.

    Each group's first member is gathered, the others are added rank by rank (in member order,
    as a plain sum would): merges are few per call, so this beats reduceat, which is slow along
    the columns of a C-ordered matrix.
    """

    def __init__(self, target: np.ndarray, n_groups: int):
        kept = np.flatnonzero(target >= 0)
        self.members = kept
        order = kept[np.argsort(target[kept], kind="stable")]
        sorted_target = target[order]
        starts = np.flatnonzero(np.r_[True, sorted_target[1:] != sorted_target[:-1]])
        sizes = np.diff(np.r_[starts, order.shape[0]])
        self.first = order[starts]
        rank = np.arange(order.shape[0]) - np.repeat(starts, sizes)
        group_of = np.repeat(np.arange(n_groups), sizes)
        # extras[r] = (groups, members) of the members of rank r >= 1 (each group once per rank).
        self.extras = [
            (group_of[rank == r], order[rank == r]) for r in range(1, int(sizes.max(initial=1)))
        ]
        self.aggregation = sparse.csr_matrix(
            (np.ones(order.shape[0]), (group_of, order)), shape=(n_groups, target.shape[0])
        )

    def rows(self, matrix: np.ndarray) -> np.ndarray:
        if len(self.extras) > 4:
            # Large groups (near-copies merged): one sparse aggregation product, not a pass per rank.
            return np.asarray(self.aggregation @ matrix)
        out = matrix[self.first]
        for groups, members in self.extras:
            out[groups] += matrix[members]
        return out

    def weighted_rows(self, matrix: Map, weights: np.ndarray) -> Map:
        """rows(matrix * weights[:, None]) without forming the weighted copy of `matrix`."""
        if len(self.extras) > 4 or sparse.issparse(matrix):
            weighted = sparse.csr_matrix(
                (
                    weights[self.aggregation.indices],
                    self.aggregation.indices,
                    self.aggregation.indptr,
                ),
                shape=self.aggregation.shape,
            )
            out = weighted @ matrix  # float32 weights and map: a float32 result
            return out.tocsr() if sparse.issparse(out) else np.asarray(out)
        out = matrix[self.first]
        out *= weights[self.first, None]
        for groups, members in self.extras:
            out[groups] += matrix[members] * weights[members, None]
        return out


def _merged_originals(
    group: np.ndarray, share: np.ndarray, target: np.ndarray, within: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Originals' active cluster and share after compaction: active cluster a became target[a]
    (-1: dead) and holds within[a] of its mass."""
    alive = group >= 0
    new_group = np.full_like(group, -1)
    new_share = np.zeros_like(share)
    new_group[alive] = target[group[alive]]
    new_share[alive] = share[alive] * within[group[alive]]
    new_group[new_share == 0] = -1
    return new_group, new_share


def _prune_originals(
    group: np.ndarray, share: np.ndarray, mass: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kill originals whose own mass (share of an active cluster) fell below MASS_FLOOR.

    Without merging such a cluster would have died on its own (see `_State.bury`), so merging
    must not keep it alive. Returns the new group and share, and a mask of active clusters left
    with no original (to be buried).
    """
    group, share = group.copy(), share.copy()
    alive = group >= 0
    own = np.zeros_like(share)
    own[alive] = mass[group[alive]] * share[alive]
    dying = alive & (own < MASS_FLOOR)
    emptied = np.zeros(mass.shape[0], dtype=bool)
    if not dying.any():
        return group, share, emptied
    group[dying], share[dying] = -1, 0.0
    alive &= ~dying
    totals = np.bincount(group[alive], weights=share[alive], minlength=mass.shape[0])
    share[alive] /= totals[group[alive]]
    emptied = (totals <= 0) & (mass > 0)
    return group, share, emptied


def _copy_groups(q: np.ndarray, up: Map | None, tol: float) -> np.ndarray:
    """Group ids (any integers) such that rows in one group differ by at most `tol` entrywise.

    Candidates share a hash of p(t_k|s_k) snapped to a grid of pitch `tol` (p(t_i|s_k) for i > k
    follows from it); each candidate is then checked against its group's first row on p(t_k|s_k)
    and on the map to the level above, `up`, and split off if either differs by more than `tol`
    (grid or hash accidents, or a different map above), so a group never holds rows that are not
    copies. Missing a merge only costs speed.
    """
    keys = np.round(q / tol) if tol > 0 else q
    weights = np.asarray(np.random.default_rng(12345).uniform(0.5, 1.5, size=q.shape[1]))
    # Row-wise sums in a fixed order, so equal keys give bit-equal hashes.
    hashes = np.sum(keys * weights[None, :], axis=1)
    _, first, inverse = np.unique(hashes, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    group = inverse.astype(np.int64)
    candidates = np.flatnonzero(np.bincount(inverse)[inverse] > 1)
    if candidates.size == 0:
        return group
    reference = first[inverse[candidates]]
    far = np.abs(q[candidates] - q[reference]).max(axis=1) > tol
    if up is not None and sparse.issparse(up):
        up = sparse.csr_matrix(up)
        step = max(1, _BLOCK_ELEMS // max(1, up.nnz // max(1, up.shape[0])))  # bounded temporaries
        for start in range(0, candidates.shape[0], step):
            block = slice(start, start + step)
            diff = abs(up[candidates[block]] - up[reference[block]])
            far[block] |= diff.max(axis=1).toarray().ravel() > tol
    elif up is not None:
        step = max(1, _BLOCK_ELEMS // max(up.shape[1], 1))  # bounded temporaries
        for start in range(0, candidates.shape[0], step):
            block = slice(start, start + step)
            diff = np.abs(up[candidates[block]] - up[reference[block]]).max(axis=1)
            far[block] |= diff > tol
    split = candidates[far]
    group[split] = first.shape[0] + split
    return group


def _formed(matrix: Map | None) -> np.ndarray:
    """A map after the loop, dense: every level was updated at least once, so none is the
    identity, and the active clusters are few by then."""
    assert matrix is not None
    dense = matrix.toarray() if sparse.issparse(matrix) else matrix
    return dense.astype(np.float64, copy=False)


def _blocks64(matrix: Map) -> Iterator[tuple[int, int, Map]]:
    """(start, stop, rows start:stop of a float32 map in float64), blocks of about
    _CAST_BLOCK_ELEMS stored entries. A sparse block shares the map's indices (views): only its
    values are copied, in float64."""
    n_rows = matrix.shape[0]
    if not sparse.issparse(matrix):
        step = max(1, _CAST_BLOCK_ELEMS // max(matrix.shape[1], 1))
        for start in range(0, n_rows, step):
            stop = min(start + step, n_rows)
            yield start, stop, matrix[start:stop].astype(np.float64)
        return
    indptr = matrix.indptr
    # Row boundaries every ~_CAST_BLOCK_ELEMS entries (at least one row per block).
    cuts = np.searchsorted(indptr, np.arange(0, int(indptr[-1]), _CAST_BLOCK_ELEMS), side="right")
    bounds = np.unique(np.concatenate([[0], np.maximum(cuts - 1, 0), [n_rows]]))
    for start, stop in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        lo, hi = int(indptr[start]), int(indptr[stop])
        block = sparse.csr_matrix(
            (
                matrix.data[lo:hi].astype(np.float64),
                matrix.indices[lo:hi],
                indptr[start : stop + 1] - lo,
            ),
            shape=(stop - start, matrix.shape[1]),
        )
        yield start, stop, block


def _left_product(left: np.ndarray, matrix: Map) -> np.ndarray:
    """left @ matrix, dense result, for a dense or sparse (CSR) map.

    A float32 map is multiplied in float64, a block of its rows at a time (masses and joints
    keep float64 range and precision; no float64 copy of the whole map)."""
    if matrix.dtype != np.float32:
        if sparse.issparse(matrix):
            return np.ascontiguousarray(np.asarray(matrix.T @ left.T).T)
        return left @ matrix
    if sparse.issparse(matrix):
        out_t = np.zeros((matrix.shape[1], left.shape[0]))
        for start, stop, block in _blocks64(matrix):
            out_t += np.asarray(block.T @ left[:, start:stop].T)
        return np.ascontiguousarray(out_t.T)
    out = np.zeros((left.shape[0], matrix.shape[1]))
    for start, stop, block in _blocks64(matrix):
        out += left[:, start:stop] @ block
    return out


def _right_product(matrix: Map, right: np.ndarray) -> np.ndarray:
    """matrix @ right, dense float64 result; a float32 map in float64 row blocks."""
    if matrix.dtype != np.float32:
        return np.asarray(matrix @ right)
    out = np.empty((matrix.shape[0], right.shape[1]))
    for start, stop, block in _blocks64(matrix):
        out[start:stop] = np.asarray(block @ right)
    return out


def _row_plogp(matrix: np.ndarray) -> np.ndarray:
    """sum_c p log p per row of a dense map, in float64 row blocks."""
    out = np.empty(matrix.shape[0])
    for start, stop, block in _blocks64(matrix):
        out[start:stop] = np.sum(xlogy(block, block), axis=1)
    return out


def _divide_rows(matrix: Map, denom: np.ndarray) -> Map:
    """matrix / denom[:, None], in place, for a dense or sparse (CSR) map (a division, as the
    dense code always did: multiplying by 1 / denom rounds differently)."""
    if sparse.issparse(matrix):
        matrix.data /= np.repeat(denom, np.diff(matrix.indptr))
    else:
        matrix /= denom[:, None]
    return matrix


def solve_hib(
    relevance: np.ndarray,
    chain: Sequence[np.ndarray] = (),
    p_x: np.ndarray | None = None,
    config: HIBConfig | None = None,
) -> HIBResult:
    """Solve an H-IB problem.

    relevance: p(t_1|x), (N, T_1), rows sum to 1.
    chain: p(t_k|t_{k-1}) for k = 2..n, each (T_{k-1}, T_k), rows sum to 1. Empty: plain IB.
    p_x: prior over the N inputs, uniform if None.

    BLAS runs single-threaded here: the products are many and small to medium, and OpenBLAS's
    threads cost more than they give (measured: docs/benchmark-notes.md); results are then also
    bitwise independent of the machine's thread count.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _solve_hib(relevance, chain, p_x, config)


def _solve_hib(
    relevance: np.ndarray,
    chain: Sequence[np.ndarray],
    p_x: np.ndarray | None,
    config: HIBConfig | None,
) -> HIBResult:
    config = config or HIBConfig()
    relevance = np.asarray(relevance, dtype=np.float64)
    chain = [np.asarray(link, dtype=np.float64) for link in chain]
    p_x_arr = None if p_x is None else np.asarray(p_x, dtype=np.float64)
    validate_problem(relevance, chain, p_x_arr)
    n_x = relevance.shape[0]
    p_x_arr = np.full(n_x, 1.0 / n_x) if p_x_arr is None else p_x_arr / p_x_arr.sum()
    # Renormalise rows exactly: tolerance-level errors in the input would otherwise bias entropies.
    links = [link / link.sum(axis=1, keepdims=True) for link in chain]
    levels_relevance = tuple(
        r / r.sum(axis=1, keepdims=True)
        for r in chain_relevance(relevance / relevance.sum(axis=1, keepdims=True), links)
    )
    state = _State(
        levels_relevance,
        links,
        p_x_arr,
        config.beta,
        config.kl_direction,
        np.float32 if config.effective_float32 else np.float64,
    )
    trace: list[float] = []
    converged = False
    settled = config.stop_rule is StopRule.SETTLED
    labels, unchanged, changes = None, 0, []
    for iteration in range(1, config.max_iters + 1):
        for k in range(1, state.n + 1):
            if config.merge_copies:
                state.compact(k, config.effective_merge_tol)
            state.update(k)
        trace.append(state.objective())
        now = state.labels()
        moved = n_x if labels is None else int(np.any(now != labels, axis=0).sum())
        changes.append(moved)
        unchanged = unchanged + 1 if moved == 0 else 0
        labels = now
        # |change|, not the signed decrease: with the paper's KL direction the objective can rise.
        if iteration >= max(config.min_iters, 2):
            decrease = trace[-2] - trace[-1]
            if settled:
                done = unchanged >= config.settle_iters and abs(decrease) < config.settle_tol
            else:
                done = abs(decrease) < config.tol
            if done or (config.stop_when_not_decreasing and decrease < config.tol):
                converged = True
                break
    objective = np.asarray(trace)
    levels = []
    member_group = np.arange(n_x)
    for k in range(1, state.n + 1):
        # Originals that died since the last compaction (or without it) are marked dead too.
        group, share, _ = _prune_originals(state.group[k], state.share[k], state.mass[k])
        levels.append(
            HIBLevel(
                active_p_s_given_prev=_formed(state.maps[k]),
                active_p_s=state.mass[k],
                active_p_t_given_s=state.q[k],
                group=group,
                share=share,
                member_group=member_group,
            )
        )
        member_group = group
    return HIBResult(
        levels=tuple(levels),
        objective=objective,
        converged=converged,
        monotone=bool(np.all(np.diff(objective) <= MONOTONE_SLACK)),
        iterations=len(trace),
        p_x=p_x_arr,
        relevance=levels_relevance,
        config=config,
        label_changes=np.asarray(changes, dtype=np.int64),
    )
