"""Why a sweep stopped, in one machine-readable word (``results.json``'s ``stop_kind``).

``benchctl resume`` continues a sweep that a watchdog, a fault, a signal or an output
failure stopped, never one a threshold or an instability stopped (the tuning is unsafe:
measuring more of it is what the stop forbids). The engine classifies its stop with :func:`stop_kind`
and records the word at the finish; a completed sweep records ``null``.
"""

from __future__ import annotations

from benchctl.errors import BenchError, SweepStopped
from benchctl.sweep.signals import Interrupted

THRESHOLD = "threshold"
"""A margin fell below (or is predicted below) the plan's ``stop:`` threshold."""
INSTABILITY = "instability"
"""The loop's response grew (the growth watchdog, the instability detector): the tuning is unstable."""
WATCHDOG = "watchdog"
"""A watcher tripped: a limit, growth, DAQ stalled or lost samples, an ECU time gap."""
SIGNAL = "signal"
"""SIGINT (Ctrl-C) or SIGTERM."""
FAULT = "fault"
"""An ECU or link error (a BenchError)."""
OUTPUT = "output"
"""The recording or results.json could no longer be written."""
INTERNAL = "internal"
"""A bug in benchctl (``error.log`` holds the traceback)."""
HOST_DIED = "host_died"
"""The host process died mid-sweep; recorded by ``benchctl restore``."""

STOP_KINDS = (THRESHOLD, INSTABILITY, WATCHDOG, SIGNAL, FAULT, OUTPUT, INTERNAL, HOST_DIED)
RESUMABLE_STOP_KINDS = (WATCHDOG, SIGNAL, FAULT, OUTPUT, INTERNAL, HOST_DIED)
"""Every stop but a threshold's or an instability's can be resumed (the ECU's state is verified first):
those say the tuning is unsafe, and measuring more of it is what they forbid."""


class ThresholdStop(SweepStopped):
    """A margin threshold stopped the sweep (exit status 3, not resumable)."""

    stop_kind = THRESHOLD


class InstabilityStop(SweepStopped):
    """The loop went unstable (exit status 3, not resumable)."""

    stop_kind = INSTABILITY


def stop_kind(exc: BaseException) -> str:
    """The ``stop_kind`` word of the exception that ended a sweep.

    Parameters
    ----------
    exc : BaseException
        What the sweep's ``run`` caught. A class attribute ``stop_kind`` wins (e.g.
        :class:`ThresholdStop`, the engine's ``OutputFailed``).

    Returns
    -------
    str
        One of :data:`STOP_KINDS`.
    """
    kind = getattr(type(exc), "stop_kind", None)
    if isinstance(kind, str):
        return kind
    if isinstance(exc, SweepStopped):
        return WATCHDOG
    if isinstance(exc, (Interrupted, KeyboardInterrupt)):
        return SIGNAL
    if isinstance(exc, BenchError):
        return FAULT
    return INTERNAL


__all__ = ["RESUMABLE_STOP_KINDS", "STOP_KINDS", "InstabilityStop", "ThresholdStop", "stop_kind"]
