"""Fixtures shared by the test modules (one copy each instead of one per module)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ashita.backends.embedding import make_encoder
from ashita.backends.llm import make_llm
from ashita.backends.llm.offline import OfflineReasoner
from scene_fixtures import kitchen_bathroom, write_scene_by_hand


@pytest.fixture(scope="session")
def encoder():
    """The default text encoder (WordLlama), loaded once for the whole run."""
    return make_encoder()


@pytest.fixture(scope="session")
def llm():
    """The offline LLM (deterministic reasoner over the bundled knowledge)."""
    return make_llm("offline")


@pytest.fixture(scope="session")
def reasoner():
    """The offline reasoner itself, for tests of its questions."""
    return OfflineReasoner()


@pytest.fixture()
def scene_dir(tmp_path: Path) -> Path:
    """The kitchen-and-bathroom scene written by hand to `tmp_path/scene`."""
    prims, _ = kitchen_bathroom()
    write_scene_by_hand(prims, tmp_path / "scene")
    return tmp_path / "scene"
