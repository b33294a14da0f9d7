"""Shared test fixtures: the small real fixture sequence and the optional full real GT."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

FIXTURES = Path(__file__).parent / "fixtures"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def fixture_gt_dir() -> Path:
    """A GT folder holding the real (unchanged) UAVDT files of sequence M0208."""
    return FIXTURES / "M0208"


@pytest.fixture
def shared_gt_dir() -> Path:
    """The real UAVDT GT of all 50 sequences, from $UAVDT_SHARED_GT (which .ci/run sets)."""
    value = os.environ.get("UAVDT_SHARED_GT")
    if not value:
        pytest.skip("UAVDT_SHARED_GT is not set (the real UAVDT ground truth)")
    path = Path(value)
    if not path.is_dir():
        pytest.fail(f"UAVDT_SHARED_GT={value} is not a folder")
    return path
