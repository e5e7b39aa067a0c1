"""Shared pytest fixtures."""

from __future__ import annotations

import itertools
import os

import pytest

_channel_counter = itertools.count()


@pytest.fixture
def can_channel(request) -> str:
    """A python-can ``virtual`` channel name unique to this test."""
    return f"benchctl-test-{os.getpid()}-{next(_channel_counter)}-{request.node.name}"[:120]
