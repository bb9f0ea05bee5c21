"""The alternating ASHiTA loop (docs/method.md, section 1): scene hierarchy update <-> task update.

    initial hierarchy -> (scene hierarchy update -> spatial update -> refinement) x N

with switches for the paper's ablations. Grounding mode takes a given hierarchy (tasks and subtasks),
fills item-less subtasks from the LLM, and only refines items of the given subtasks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from ashita import checks
from ashita.backends.embedding import TextEncoder
from ashita.backends.llm import LLM
from ashita.data import PrimitiveSet, TaskHierarchy
from ashita.errors import AshitaError, ConfigError
from ashita.hierarchy.absence import AbsenceConfig, Assessment, apply_absence, assess_groundings
from ashita.hierarchy.references import bind_back_references, llm_parses
from ashita.hierarchy.refine import (
    RefineConfig,
    Refinement,
    complete_items,
    initial_hierarchy,
    leave_out_far_subtasks,
    offer_substitutes,
    refine_hierarchy,
    suggest_items,
)
from ashita.hierarchy.scene_update import (
    GroundingStrategy,
    SceneUpdateConfig,
    scene_hierarchy_update,
)
from ashita.hierarchy.spatial import apply_groundings, item_spatial_priors
from ashita.hierarchy.top_down import SceneHierarchy
from ashita.hierarchy.wordbank import WordBank


class Mode(str, Enum):
    """What the loop is given."""

    TASK_ANALYSIS = "task-analysis"
    """Only task texts: the LLM proposes the hierarchy, refinement may add items and subtasks."""
    GROUNDING = "grounding"
    """Tasks and subtasks given: items come from the LLM, only items are refined."""


#: Most alternating rounds accepted (the loop stops at a fixed point long before).
MAX_ITERATIONS = 1000


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of the alternating loop."""

    iterations: int = 3
    """Scene-update / task-update rounds (stops early when nothing changes)."""
    scene: SceneUpdateConfig = field(default_factory=SceneUpdateConfig)
    """Scene hierarchy update settings (filter, temperature, H-IB, top-down switch)."""
    refine: RefineConfig = field(default_factory=RefineConfig)
    """Hierarchy refinement settings (thresholds r_s, r_t, word generator)."""
    spatial_update: bool = True
    """Use groundings as spatial priors in the next round; False is the paper's ablation."""
    refinement: bool = True
    """Refine the hierarchy with the word bank and the LLM; False is the paper's ablation."""
    absence: AbsenceConfig = field(default_factory=AbsenceConfig)
    """Honest absence and calibrated confidence, applied after every grounding (`hierarchy.absence`)."""
    plan_with_scene: bool = True
    """Offer the scene's object names (each primitive's nearest word-bank name) to the LLM when it
    proposes the initial hierarchy (task-analysis mode); False asks from the task text alone."""

    def __post_init__(self) -> None:
        checks.integer("iterations", self.iterations, 1, MAX_ITERATIONS)
        if not self.refinement and self.refine != RefineConfig():
            raise ConfigError(
                "refinement settings (refine.*) have no effect without refinement: "
                "drop them or the --no-refinement switch"
            )

    def to_json(self) -> dict[str, Any]:
        return _jsonable(asdict(self))


@dataclass(frozen=True)
class IterationLog:
    """What one round did."""

    iteration: int
    hierarchy: dict[str, Any]  # grounded hierarchy after the round's scene update (JSON form)
    grounded: tuple[str, ...]
    added_items: tuple[tuple[str, str], ...]
    added_subtasks: tuple[tuple[str, str, tuple[str, ...]], ...]
    hib_iterations: int
    hib_converged: bool
    kept_primitives: int
    removed_subtasks: tuple[tuple[str, str, float], ...] = ()
    """Subtasks refinement left out as grounded far from the rest of their task (id,
    description, metres)."""

    def to_json(self) -> dict[str, Any]:
        return _jsonable(asdict(self))


@dataclass(frozen=True)
class PipelineResult:
    """The grounded hierarchy, its scene graph and the per-iteration log."""

    hierarchy: TaskHierarchy
    scene: SceneHierarchy
    log: tuple[IterationLog, ...]
    config: PipelineConfig
    mode: Mode
    assessment: Assessment | None = None
    """The last round's absence decision and grounding evidence (None when absence is off)."""


Progress = Callable[[int, int, str], None]


def run_pipeline(
    prims: PrimitiveSet,
    hierarchy: TaskHierarchy,
    encoder: TextEncoder,
    llm: LLM,
    config: PipelineConfig | None = None,
    mode: Mode = Mode.TASK_ANALYSIS,
    wordbank: WordBank | None = None,
    progress: Progress | None = None,
) -> PipelineResult:
    """Run the loop from a hierarchy (from `initial_hierarchy` or given, in grounding mode)."""
    config = config or PipelineConfig()
    args = (prims, hierarchy, encoder, llm, config, mode, wordbank, progress)
    if config.scene.context.llm_parse and config.scene.grounding is GroundingStrategy.CONTEXT:
        with llm_parses(hierarchy, llm):  # the given steps' texts, parsed by the LLM
            return _run_pipeline(*args)
    return _run_pipeline(*args)


def _run_pipeline(
    prims: PrimitiveSet,
    hierarchy: TaskHierarchy,
    encoder: TextEncoder,
    llm: LLM,
    config: PipelineConfig,
    mode: Mode,
    wordbank: WordBank | None,
    progress: Progress | None,
) -> PipelineResult:
    if config.iterations < 1:
        raise AshitaError(f"iterations must be at least 1, got {config.iterations}")
    if mode is Mode.GROUNDING:
        hierarchy = complete_items(hierarchy, llm)
        if config.scene.grounding is GroundingStrategy.CONTEXT and config.scene.context.coreference:
            # "pick it up": the step's item is its antecedent's (hierarchy.references)
            hierarchy = bind_back_references(hierarchy)
    refine_config = config.refine
    if mode is Mode.GROUNDING:
        refine_config = replace(refine_config, new_subtasks=False, far_subtask_distance=0.0)
    scene_config = config.scene
    context = scene_config.context
    if (
        mode is Mode.TASK_ANALYSIS
        and scene_config.grounding is GroundingStrategy.CONTEXT
        and (context.relations or context.coreference)
        and not context.text_in_analysis
    ):
        # The LLM wrote these steps: their phrases describe the action, not which instance.
        plain = replace(context, relations=False, coreference=False)
        scene_config = replace(scene_config, context=plain)
    assessing = config.absence.enabled or config.absence.calibrate
    if (config.refinement or assessing) and wordbank is None:
        wordbank = WordBank.build(encoder)
    current = hierarchy.ungrounded()
    priors: dict[str, tuple[np.ndarray, float]] | None = None
    log: list[IterationLog] = []
    previous_key = None
    scene = None
    assessment = None
    grounded = current

    def ground(hierarchy: TaskHierarchy) -> tuple[SceneHierarchy, TaskHierarchy]:
        nonlocal assessment
        scene = scene_hierarchy_update(prims, hierarchy, encoder, scene_config, priors, wordbank)
        if not assessing:
            return scene, apply_groundings(hierarchy, scene.groundings)
        assert wordbank is not None  # built above whenever absence is assessed
        assessment = assess_groundings(
            scene,
            hierarchy,
            prims,
            encoder,
            wordbank,
            config.absence,
            strategy=config.scene.grounding.value,
        )
        scene = assessment.scene
        return scene, apply_absence(
            apply_groundings(hierarchy, scene.groundings), assessment.absent
        )

    for iteration in range(1, config.iterations + 1):
        if progress:
            progress(iteration, config.iterations, "scene hierarchy update")
        scene, grounded = ground(current)
        if config.spatial_update:
            priors = item_spatial_priors(grounded)
        refinement: Refinement | None = None
        if config.refinement:
            if progress:
                progress(iteration, config.iterations, "hierarchy refinement")
            assert wordbank is not None  # built above whenever refinement is on
            suggestions = suggest_items(
                scene.pruned_by_subtask, prims, wordbank, current, refine_config
            )
            refinement = refine_hierarchy(current, suggestions, llm, refine_config)
            refinement = leave_out_far_subtasks(refinement, grounded, refine_config)
            if assessment is not None and assessment.absent:
                refinement = offer_substitutes(
                    refinement, assessment.absent, prims, encoder, wordbank, llm, refine_config
                )
        log.append(_log_entry(iteration, grounded, scene, refinement))
        key = _grounding_key(scene)
        changed = refinement is not None and refinement.changed
        if changed and refinement is not None:
            current = refinement.hierarchy
        elif key == previous_key:
            break  # neither the hierarchy nor the groundings changed: a fixed point
        previous_key = key
    else:
        if log and (log[-1].added_items or log[-1].added_subtasks or log[-1].removed_subtasks):
            # The last refinement changed the hierarchy: ground it so output and scene graph agree.
            if progress:
                progress(config.iterations, config.iterations, "grounding what refinement added")
            scene, grounded = ground(current)
            log.append(_log_entry(config.iterations + 1, grounded, scene, None))
    assert scene is not None
    return PipelineResult(
        hierarchy=grounded,
        scene=scene,
        log=tuple(log),
        config=config,
        mode=mode,
        assessment=assessment,
    )


def _log_entry(
    iteration: int, grounded: TaskHierarchy, scene: SceneHierarchy, refinement: Refinement | None
) -> IterationLog:
    return IterationLog(
        iteration=iteration,
        hierarchy=grounded.to_json(grounded=True),
        grounded=tuple(sorted(scene.groundings)),
        added_items=refinement.added_items if refinement else (),
        added_subtasks=refinement.added_subtasks if refinement else (),
        hib_iterations=scene.bottom_up.iterations,
        hib_converged=scene.bottom_up.converged,
        kept_primitives=int(scene.bottom_up.kept_rows.shape[0]),
        removed_subtasks=refinement.removed_subtasks if refinement else (),
    )


def _grounding_key(scene: SceneHierarchy) -> tuple:
    return tuple(sorted((entity, g.primitives) for entity, g in scene.groundings.items()))


def _jsonable(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


__all__ = [
    "IterationLog",
    "Mode",
    "PipelineConfig",
    "PipelineResult",
    "initial_hierarchy",
    "run_pipeline",
]
