"""Fixtures shared across the suite."""

from __future__ import annotations

import pytest

from tests.gun_helpers import Fires


@pytest.fixture
def fires() -> Fires:
    return Fires()
