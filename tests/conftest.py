"""Shared fixtures."""

from __future__ import annotations

import copy
from typing import Any

import pytest
import yaml
from helpers import MISSIONS


@pytest.fixture
def diamond_data() -> dict[str, Any]:
    """missions/diamond.yaml as a plain dict (a fresh copy per test)."""
    return copy.deepcopy(yaml.safe_load((MISSIONS / "diamond.yaml").read_text()))
