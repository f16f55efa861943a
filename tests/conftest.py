"""Shared fixtures: a valid PPMC ONNX policy built without torch (see tests/policy_fixture.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.policy_fixture import write_p_controller_onnx


@pytest.fixture(scope="session")
def p_controller_onnx(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A proportional waypoint follower as a contract-complete ONNX model (ego-20 layout)."""
    return write_p_controller_onnx(tmp_path_factory.mktemp("policy") / "p_controller.onnx")
