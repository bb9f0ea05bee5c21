"""Scene hierarchy update (docs/method.md, section 4): bottom-up H-IB then top-down pruning, as one stage."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import Enum

import numpy as np

from ashita import checks
from ashita.backends.embedding import TextEncoder
from ashita.data import PrimitiveSet, TaskHierarchy
from ashita.errors import AshitaError, ConfigError
from ashita.hierarchy.bottom_up import (
    BottomUpConfig,
    bottom_up,
    cosine_similarities,
    embedding_relevance,
    similarity_filter,
)
from ashita.hierarchy.context import ContextConfig, context_nodes, ground_in_context
from ashita.hierarchy.entities import EntityIndex
from ashita.hierarchy.spatial import spatial_relevance
from ashita.hierarchy.top_down import SceneHierarchy, assemble, build_nodes, top_down_prune
from ashita.hierarchy.wordbank import WordBank


class GroundingStrategy(str, Enum):
    """How top-down turns the bottom-up clusters into one grounding per entity."""

    PAPER = "paper"
    """The paper's top-down pruning: the most confident node per task, subtask and item."""
    CONTEXT = "context"
    """Extension: each task's items choose their instances jointly, spatially coherent."""


@dataclass(frozen=True)
class SceneUpdateConfig:
    """Settings of the scene hierarchy update."""

    bottom_up: BottomUpConfig = field(default_factory=BottomUpConfig)
    """Filter, softmax temperature and solver."""
    top_down: bool = True
    """Top-down pruning; False is the paper's "without top-down pruning" ablation."""
    grounding: GroundingStrategy = GroundingStrategy.CONTEXT
    """The spatially coherent extension (`hierarchy.context`, the default; docs/context-grounding.md),
    or the paper-faithful top-down choice. `top_down` applies to the paper mode."""
    context: ContextConfig = field(default_factory=ContextConfig)
    """Settings of the extension (context grounding only)."""
    spatial_floor: float = 0.1
    """Weight of the embedding relevance p_e mixed into the spatially-informed relevance of rounds
    after the first (`hierarchy.spatial.spatial_relevance`): (1 - w) p(t|x, groundings) + w p_e.
    0 is the paper's product alone, whose near-zero entries make H-IB oscillate
    (docs/hib-scaling.md#oscillation-of-the-rounds-after-the-first)."""

    def __post_init__(self) -> None:
        checks.finite("spatial_floor", self.spatial_floor, 0.0, 1.0)
        check_grounding_mode(self)


def check_grounding_mode(config: SceneUpdateConfig) -> None:
    """The two grounding modes are exclusive: a setting of the other mode cannot be expressed.

    Paper grounding takes the `top_down` switch and no context settings; context grounding takes
    its `context` settings and has no top-down pruning to switch off (docs/configuration.md).
    """
    if config.grounding is GroundingStrategy.CONTEXT and not config.top_down:
        raise ConfigError(
            "top_down=False (--no-top-down) is an ablation of the paper grounding: context "
            "grounding has no top-down pruning to skip; use --grounding paper --no-top-down "
            "(or --preset no-top-down)"
        )
    if config.grounding is GroundingStrategy.PAPER and config.context != ContextConfig():
        changed = [
            f.name
            for f in fields(ContextConfig)
            if getattr(config.context, f.name) != getattr(ContextConfig(), f.name)
        ]
        raise ConfigError(
            f"context settings ({', '.join('scene.context.' + n for n in changed)}) apply only "
            "to --grounding context, not to the paper grounding"
        )


def scene_hierarchy_update(
    prims: PrimitiveSet,
    hierarchy: TaskHierarchy,
    encoder: TextEncoder,
    config: SceneUpdateConfig | None = None,
    spatial_priors: dict[str, tuple[np.ndarray, float]] | None = None,
    wordbank: WordBank | None = None,
) -> SceneHierarchy:
    """Build the task-driven scene graph of `prims` for `hierarchy` (null task added here).

    `wordbank`: the pipeline's word bank (context grounding labels the scene with it to find rooms;
    without one it builds the default bank)."""
    config = config or SceneUpdateConfig()
    if len(prims) == 0:
        raise AshitaError(f"scene '{prims.name}' has no primitives to ground in")
    index = EntityIndex.build(hierarchy)
    if not any(not null for null in index.is_null_item()):
        raise AshitaError("the task hierarchy has no items to ground")
    item_embeddings = encoder.encode(list(index.item_names))
    if item_embeddings.shape[1] != prims.dim:
        raise AshitaError(
            f"scene features have dimension {prims.dim} but encoder '{encoder.spec}' gives {item_embeddings.shape[1]}"
        )
    sims = cosine_similarities(prims.unit_features(), item_embeddings)
    p_e = embedding_relevance(sims, config.bottom_up.temperature)
    relevance = (
        spatial_relevance(p_e, prims.centers, index, spatial_priors, config.spatial_floor)
        if spatial_priors
        else p_e
    )
    kept = similarity_filter(
        sims,
        ~index.is_null_item(),
        config.bottom_up.similarity_threshold,
        config.bottom_up.filter_normalisation,
    )
    bu = bottom_up(index, relevance, kept, config.bottom_up)
    if config.grounding is GroundingStrategy.CONTEXT:
        choice = ground_in_context(
            index, bu, prims, sims, relevance, config.context, encoder, wordbank
        )
        return assemble(context_nodes(index, bu, choice), index, bu, prims)
    nodes = build_nodes(bu)
    if config.top_down:
        nodes = top_down_prune(nodes, index, bu, prims, relevance)
    return assemble(nodes, index, bu, prims)
