"""How a sweep ended: its outcome, and the error that stops a sweep whose outputs failed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from benchctl.errors import BenchError


class OutputFailed(BenchError):
    """The recording or results.json can no longer be written: measuring on would lose data."""

    stop_kind = "output"


@dataclass(frozen=True)
class SweepOutcome:
    """How a sweep ended.

    Attributes
    ----------
    status : str
        ``completed``, ``stopped_early`` or ``failed``.
    stop_reason : str or None
    exit_status : int
        0 completed, 3 stopped early by a threshold or watchdog, 1 failure/interrupted.
    results_path, bode_path, recording_path : Path or None
    safe_state_ok : bool
        The safe state was reached and verified.
    output_problems : tuple of str
        Outputs that failed (e.g. results.json on a full disk); the CLI says so.
    """

    status: str
    stop_reason: str | None
    exit_status: int
    results_path: Path
    bode_path: Path | None
    recording_path: Path | None
    safe_state_ok: bool
    output_problems: tuple[str, ...] = ()


__all__ = ["OutputFailed", "SweepOutcome"]
