"""Shared fixtures (a valid PPMC ONNX policy built without torch: tests/policy_fixture.py) and the
test tiers. ``slow`` marks real processes, training and evaluation (``make test-fast`` leaves
them out); ``sim`` marks what needs pybullet, which the runtime-only Python lacks: all of
``tests/sim_vehicle`` and ``tests/trainer``, and elsewhere the tests that start ``ppmc-sim``."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.policy_fixture import write_p_controller_onnx

_SIM_DIRS = ("sim_vehicle", "trainer")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    tests = Path(__file__).parent
    for item in items:
        if item.path.relative_to(tests).parts[0] in _SIM_DIRS:
            item.add_marker(pytest.mark.sim)


@pytest.fixture(scope="session")
def p_controller_onnx(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A proportional waypoint follower as a contract-complete ONNX model (ego-20 layout)."""
    return write_p_controller_onnx(tmp_path_factory.mktemp("policy") / "p_controller.onnx")
