"""Turn SIGTERM (and SIGINT) into an exception in the sweep's thread.

A sweep must reach the safe state on Ctrl-C and on SIGTERM alike; Python raises
``KeyboardInterrupt`` for SIGINT only, so SIGTERM is mapped to :class:`Interrupted`
while a sweep runs, and the previous handlers are put back afterwards.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class Interrupted(KeyboardInterrupt):
    """The operator or the system asked the sweep to stop (SIGINT or SIGTERM)."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@contextmanager
def interrupts_raise() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted`.

    Only installs handlers when called from the main thread (signal handlers can only
    be set there); elsewhere it is a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum: int, _frame) -> None:
        raise Interrupted(signal.Signals(signum).name)

    previous = {s: signal.signal(s, _raise) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextmanager
def interrupts_deferred() -> Iterator[list[str]]:
    """Within the block, SIGINT/SIGTERM are noted, not raised (for the safe state itself).

    Yields a list that receives the names of signals that arrived; the caller decides.
    """
    arrived: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield arrived
        return

    def _note(signum: int, _frame) -> None:
        arrived.append(signal.Signals(signum).name)

    previous = {s: signal.signal(s, _note) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield arrived
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
