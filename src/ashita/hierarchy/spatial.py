"""Spatial update (docs/method.md, section 5): groundings onto the hierarchy, and the spatially-informed p(t|s)."""

from __future__ import annotations

import numpy as np

from ashita.data import Grounding, TaskHierarchy
from ashita.hierarchy.entities import EntityIndex


def apply_groundings(hierarchy: TaskHierarchy, groundings: dict[str, Grounding]) -> TaskHierarchy:
    """The hierarchy with every entity's grounding set from `groundings` (None where absent)."""
    return hierarchy.with_groundings(groundings)


def item_spatial_priors(hierarchy: TaskHierarchy) -> dict[str, tuple[np.ndarray, float]]:
    """Per item id: (centre, radius) of its own grounding, else inherited from its subtask, else task.

    Inheritance is the method's (docs/method.md, section 5) "descendants of a grounded entity inherit its spatial attributes when they
    have none"; it is kept apart from the groundings so an inherited position is never reported as a
    grounding.
    """
    priors: dict[str, tuple[np.ndarray, float]] = {}
    for task in hierarchy.tasks:
        for sub in task.subtasks:
            for item in sub.items:
                source = item.grounding or sub.grounding or task.grounding
                if source is not None:
                    priors[item.id] = (source.center_array, float(source.radius))
    return priors


def spatial_likelihood(centers: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """p_s(s_i | t) over primitives: 1 inside the radius, exp(-(d - r)^2 / r^2) outside, normalised."""
    radius = max(float(radius), 1e-6)
    dist = np.linalg.norm(centers - center[None, :], axis=1)
    # Log space: with a small radius every exp() may underflow, and eta must still normalise.
    log_weight = np.where(dist < radius, 0.0, -((dist - radius) ** 2) / radius**2)
    weight = np.exp(log_weight - log_weight.max())
    return weight / weight.sum()


def spatial_relevance(
    embedding_relevance: np.ndarray,
    centers: np.ndarray,
    index: EntityIndex,
    priors: dict[str, tuple[np.ndarray, float]],
    floor: float = 0.0,
) -> np.ndarray:
    """p(t|s_i) proportional to p_s(t|s_i) p_e(t|s_i) (docs/method.md, section 5), (N, T_1), floored.

    p_s(t|s_i) = p_s(s_i|t) p(t) / p(s_i) with a uniform p(t); p(s_i) cancels in the normalisation
    over t. An ungrounded item has no spatial information: p_s(s_i|t) = 1/N, so it keeps p_e alone
    relative to the other ungrounded items while grounded items are sharpened around their place.

    floor: the result is (1 - floor) * that + floor * p_e, a mixture in which the previous
    groundings are wrong with probability `floor`. Unfloored, a grounded item's relevance is
    exp(-(d - r)^2 / r^2) / ... for every primitive outside its radius, vanishingly small on a large
    map, and the H-IB update on such rows can cycle instead of converging (measurements:
    docs/hib-scaling.md#oscillation-of-the-rounds-after-the-first). With the floor,
    log p(t|x) >= log(floor) + log p_e(t|x), bounded like the first round's.
    """
    n = centers.shape[0]
    likelihood = np.full(embedding_relevance.shape, 1.0 / max(n, 1))
    for column, item_id in enumerate(index.item_ids):
        if item_id in priors:
            center, radius = priors[item_id]
            likelihood[:, column] = spatial_likelihood(centers, center, radius)
    product = likelihood * embedding_relevance
    total = product.sum(axis=1, keepdims=True)
    # A primitive far from every grounded item and with p_e ~ 0 elsewhere keeps its p_e.
    spatial = np.where(total > 0, product / np.maximum(total, 1e-300), embedding_relevance)
    if floor <= 0:
        return spatial
    return (1.0 - floor) * spatial + floor * embedding_relevance
