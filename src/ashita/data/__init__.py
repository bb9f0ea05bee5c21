"""Data model: task hierarchy, primitives, task-driven scene graph and their file formats."""

from ashita.data.hierarchy import (
    NULL_ITEM_NAMES,
    NULL_SUBTASK_ID,
    NULL_TASK_ID,
    Absence,
    Grounding,
    Item,
    Subtask,
    Task,
    TaskHierarchy,
    is_null_entity_id,
    load_hierarchy,
    save_hierarchy,
)
from ashita.data.primitives import PrimitiveSet, load_scene, save_scene
from ashita.data.scene_graph import Layer, SceneGraph, SceneNode, load_scene_graph, save_scene_graph

__all__ = [
    "Absence",
    "NULL_ITEM_NAMES",
    "NULL_SUBTASK_ID",
    "NULL_TASK_ID",
    "Grounding",
    "Item",
    "Layer",
    "PrimitiveSet",
    "SceneGraph",
    "SceneNode",
    "Subtask",
    "Task",
    "TaskHierarchy",
    "is_null_entity_id",
    "load_hierarchy",
    "load_scene",
    "load_scene_graph",
    "save_hierarchy",
    "save_scene",
    "save_scene_graph",
]
