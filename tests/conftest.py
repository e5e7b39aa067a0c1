"""Shared pytest fixtures."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

_channel_counter = itertools.count()


@pytest.fixture
def can_channel(request) -> str:
    """A python-can ``virtual`` channel name unique to this test."""
    return f"benchctl-test-{os.getpid()}-{next(_channel_counter)}-{request.node.name}"[:120]


@pytest.fixture(scope="session")
def short_sweep_dir(tmp_path_factory) -> Path:
    """A short real dry run (2 tunings x 4 points of the loop model), once per session.

    The report tests read it and must not change it: copy it to edit it.
    """
    from report_support import run_short_sweep

    return run_short_sweep(tmp_path_factory.mktemp("short-sweep"))
