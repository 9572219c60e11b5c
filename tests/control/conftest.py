"""Fixtures the controller tests share: the shipped kernel and the paper scenario (both read-only)."""

import pytest

from vk.config import load_scenario
from vk.service.models import load_kernel


@pytest.fixture(scope="session")
def kernel():
    return load_kernel("shipped")


@pytest.fixture(scope="session")
def scenario():
    return load_scenario("paper")
