"""Shared fixtures. Paths and the helpers that start real fleets live in `fleet_helpers`
(importable by name: this folder is on sys.path), so that a test module and a fixture read
the same ROOT and the same scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest
from fleet_helpers import PAPER, PAPER_CAN, ROOT

from fleet.scenario.config import ScenarioConfig, load_config


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def paper_config() -> ScenarioConfig:
    """configs/paper.yaml, loaded once (Section V)."""
    return load_config(PAPER)


@pytest.fixture(scope="session")
def paper_can_config() -> ScenarioConfig:
    return load_config(PAPER_CAN)
