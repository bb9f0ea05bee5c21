"""Bottom-up construction (docs/method.md, section 4): funnel the primitives through the task hierarchy with H-IB.

Stage functions are pure: arrays and hierarchies in, new values out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ashita import checks
from ashita.errors import AshitaError
from ashita.hierarchy.entities import EntityIndex
from ashita.ib.hib import HIBConfig, chain_relevance, solve_hib


class FilterNormalisation(str, Enum):
    """Over what the min-max normalisation of the similarity filter runs."""

    PER_ITEM = "per-item"
    """Each item's similarities are min-max normalised over the scene's primitives (default): every
    item keeps its best-matching primitives whatever the scale of its similarities."""
    SCENE = "scene"
    """One min and max over all primitive-item similarities of the scene."""


class Solver(str, Enum):
    """How the primitives are compressed into items, subtasks and tasks."""

    HIB = "hib"
    """The Hierarchical Information Bottleneck (the paper's method)."""
    RECURSIVE_IB = "recursive-ib"
    """Plain IB level by level, each level's clusters the next level's input (paper ablation)."""


@dataclass(frozen=True)
class BottomUpConfig:
    """Settings of bottom-up construction."""

    similarity_threshold: float | None = 0.8
    """Keep primitives whose min-max normalised similarity to some (non-null) item exceeds this.
    None keeps all."""
    filter_normalisation: FilterNormalisation = FilterNormalisation.PER_ITEM
    """Per item (default) or over the whole scene. With noisy features a scene-wide min-max lets a
    few exact matches set the scale and drops every other item's true objects
    (docs/benchmark-notes.md)."""
    temperature: float = 0.1
    """Softmax temperature turning cosine similarities into p(item | primitive)."""
    solver: Solver = Solver.HIB
    """H-IB, or the recursive-IB ablation."""
    hib: HIBConfig = field(default_factory=lambda: HIBConfig(beta=10.0))
    """Solver settings (beta = 10 in the pipeline)."""

    def __post_init__(self) -> None:
        checks.optional(checks.finite, "similarity_threshold", self.similarity_threshold, 0.0, 1.0)
        checks.positive("temperature", self.temperature, 1e6)
        # similarity / temperature must stay far from overflow in the softmax
        checks.finite("temperature", self.temperature, 1e-6)


def cosine_similarities(unit_features: np.ndarray, item_embeddings: np.ndarray) -> np.ndarray:
    """(N, T) cosine similarities of unit primitive features and unit item text embeddings."""
    return unit_features @ np.asarray(item_embeddings, dtype=np.float64).T


def embedding_relevance(similarities: np.ndarray, temperature: float) -> np.ndarray:
    """p_e(item | primitive): softmax over items of similarity / temperature, (N, T)."""
    logits = similarities / temperature
    logits = logits - logits.max(axis=1, keepdims=True)
    probs = np.exp(logits)
    return probs / probs.sum(axis=1, keepdims=True)


def similarity_filter(
    similarities: np.ndarray,
    relevant: np.ndarray,
    threshold: float | None,
    normalisation: FilterNormalisation = FilterNormalisation.PER_ITEM,
) -> np.ndarray:
    """Boolean (N,) mask of primitives kept as H-IB input.

    Similarities to the relevant (non-null) items are min-max normalised within the scene, per item
    or over all of them, so the threshold does not depend on the encoder's similarity scale.
    """
    n = similarities.shape[0]
    if threshold is None or n == 0 or not relevant.any():
        return np.ones(n, dtype=bool)
    sims = similarities[:, relevant]
    axis = 0 if normalisation is FilterNormalisation.PER_ITEM else None
    low = sims.min(axis=axis, keepdims=True)
    span = sims.max(axis=axis, keepdims=True) - low
    normalised = np.where(span > 1e-12, (sims - low) / np.maximum(span, 1e-12), 1.0)
    return normalised.max(axis=1) > threshold


@dataclass(frozen=True)
class LevelView:
    """One cluster level over active clusters (common to H-IB and recursive IB).

    p_s_given_prev: (A_{k-1}, A_k); p_s: (A_k,); p_t_given_s: (A_k, T_k).
    """

    p_s_given_prev: np.ndarray
    p_s: np.ndarray
    p_t_given_s: np.ndarray

    @property
    def assignment(self) -> np.ndarray:
        return np.argmax(self.p_s_given_prev, axis=1)


@dataclass(frozen=True)
class BottomUp:
    """Result of bottom-up construction on the kept primitives."""

    kept_rows: np.ndarray  # rows of the scene's PrimitiveSet that entered the H-IB
    p_t_given_x: tuple[np.ndarray, ...]  # p(t_k | x) for the kept primitives, k = 1..3
    p_x: np.ndarray
    levels: tuple[LevelView, ...]
    iterations: int
    converged: bool
    objective: np.ndarray
    label_changes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Per H-IB iteration, primitives whose cluster changed at some level (empty: recursive IB)."""


def bottom_up(
    index: EntityIndex, relevance: np.ndarray, kept: np.ndarray, config: BottomUpConfig
) -> BottomUp:
    """Solve H-IB (or recursive IB) on the kept primitives.

    relevance: p(item | primitive) for all N primitives, (N, T_1), items in `index` order.
    """
    rows = np.flatnonzero(kept)
    if rows.size == 0:
        raise AshitaError(
            "no primitive passed the similarity filter (lower --similarity-threshold)"
        )
    rel = relevance[rows]
    rel = rel / rel.sum(axis=1, keepdims=True)
    chain = index.chain()
    p_x = np.full(rows.size, 1.0 / rows.size)
    if config.solver is Solver.HIB:
        result = solve_hib(rel, chain, p_x=p_x, config=config.hib)
        levels = tuple(
            LevelView(lv.active_p_s_given_prev, lv.active_p_s, lv.active_p_t_given_s)
            for lv in result.levels
        )
        return BottomUp(
            rows,
            result.relevance,
            p_x,
            levels,
            result.iterations,
            result.converged,
            result.objective,
            result.label_changes,
        )
    return _recursive_ib(rows, rel, chain, p_x, config.hib)


def _recursive_ib(
    rows: np.ndarray, rel: np.ndarray, chain: list[np.ndarray], p_x: np.ndarray, config: HIBConfig
) -> BottomUp:
    """Plain IB per level; level k's input is level k-1's clusters with their masses and p(t_k|s)."""
    per_level = chain_relevance(rel, chain)
    levels: list[LevelView] = []
    members_p = p_x
    x_given_member: np.ndarray | None = (
        None  # p(x | member) of the current level; None: members are x
    )
    iterations, converged, objective = 0, True, []
    for rel_k in per_level:
        member_rel = rel_k if x_given_member is None else x_given_member @ rel_k
        member_rel = member_rel / member_rel.sum(axis=1, keepdims=True)
        alive = members_p > 0
        result = solve_hib(
            member_rel[alive], (), p_x=members_p[alive] / members_p[alive].sum(), config=config
        )
        level = result.levels[0]
        maps = np.zeros((members_p.shape[0], level.n_active))
        maps[alive] = level.active_p_s_given_prev
        levels.append(LevelView(maps, level.active_p_s, level.active_p_t_given_s))
        # p(member | s_k) = p(s_k | member) p(member) / p(s_k), then p(x | s_k) through the members.
        member_given_cluster = (
            maps * members_p[:, None] / np.maximum(level.active_p_s, 1e-300)[None, :]
        ).T
        x_given_member = (
            member_given_cluster
            if x_given_member is None
            else member_given_cluster @ x_given_member
        )
        members_p = level.active_p_s
        iterations += result.iterations
        converged = converged and result.converged
        objective.extend(result.objective.tolist())
    return BottomUp(
        rows, per_level, p_x, tuple(levels), iterations, converged, np.asarray(objective)
    )
