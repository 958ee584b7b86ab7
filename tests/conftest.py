"""Shared test set-up: the repository root on sys.path so ``examples`` imports as a package; shared system fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="module")
def pend():
    """The lecture's pendulum (pendulum_lqr)."""
    from pcbf_verify.systems import get_system

    return get_system("pendulum_lqr")


@pytest.fixture(scope="module")
def dint():
    """The double integrator."""
    from pcbf_verify.systems import get_system

    return get_system("double_integrator")
