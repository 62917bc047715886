"""Real autopilot SITL in the loop: which binaries, and how a test flies them.

The binaries come from the environment, as for a user: ``GCS_FORMATION_ARDUPILOT_SITL``
(an ``arducopter`` SITL build; its ``copter.parm`` next to it or in its ArduPilot tree) and
``GCS_FORMATION_PX4_SITL`` (``bin/px4`` of a ``px4_sitl`` build with SIH). Without them
every test here is skipped, saying which variable to set. ``.ci/run`` sets both when the
test machine has the binaries.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_formation.errors import FormationError
from gcs_formation.simulators import ardupilot_sitl, px4_sitl
from gcs_formation.simulators.base import find_binary


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Everything under tests/real_sitl is marked real_sitl (and network, slow)."""
    here = Path(__file__).parent
    for item in items:
        if here in Path(item.fspath).parents:
            for mark in ("real_sitl", "network", "slow"):
                item.add_marker(mark)


def _binary(env: str, what: str) -> Path:
    try:
        return find_binary(None, env, what, "")
    except FormationError as exc:
        pytest.skip(f"no {what} binary: set {env} ({exc})")


@pytest.fixture(scope="session")
def arducopter() -> Path:
    """The ArduCopter SITL binary (skips the test without one)."""
    path = _binary(ardupilot_sitl.BINARY_ENV, "ArduCopter SITL")
    try:
        ardupilot_sitl.find_defaults(path)
    except FormationError as exc:
        pytest.skip(str(exc))
    return path


@pytest.fixture(scope="session")
def px4() -> Path:
    """The PX4 SITL binary (skips the test without one)."""
    return _binary(px4_sitl.BINARY_ENV, "PX4 SITL")
