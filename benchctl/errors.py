"""The one exception hierarchy of benchctl.

Every error benchctl raises on purpose derives from :class:`BenchError`. Each class
also carries the process exit status the CLI uses for it, so that only the CLI maps
errors to exit codes and every layer can stay free of ``sys.exit``.

Layers translate foreign exceptions (pyxcp, python-can, asammdf, yaml) at their
boundary with ``raise SomeBenchError(...) from exc``.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2
EXIT_STOPPED_EARLY = 3


def where(file: str | None = None, line: int | None = None, key: str | None = None) -> str:
    """Format a location prefix ``file:line: key:`` from whatever parts are known.

    Parameters
    ----------
    file : str, optional
        Path of the file the problem is in.
    line : int, optional
        1-based line number in ``file``.
    key : str, optional
        Dotted key path (``frequencies.periods_s[2]``) or signal name.

    Returns
    -------
    str
        The prefix, empty when nothing is known.
    """
    parts = []
    if file:
        parts.append(f"{file}:{line}" if line is not None else str(file))
    if key:
        parts.append(str(key))
    return ": ".join(parts) + ": " if parts else ""


class BenchError(Exception):
    """Base of every benchctl error. ``exit_status`` is what the CLI exits with."""

    exit_status: int = EXIT_FAILURE


class InputError(BenchError, ValueError):
    """Bad user input: a plan, a recording, a command-line argument (exit status 2).

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    file, line, key : optional
        Where it is wrong; rendered as a ``file:line: key:`` prefix.
    """

    exit_status = EXIT_BAD_INPUT

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        key: str | None = None,
    ) -> None:
        self.message = message
        self.file = file
        self.line = line
        self.key = key
        super().__init__(where(file, line, key) + message)


class PlanError(InputError):
    """The test plan is invalid."""


class RecordingError(InputError):
    """A recording (CSV, MDF4) cannot be read or analysed."""


class SimConfigError(InputError):
    """The simulator's configuration is invalid."""


class EstimationError(BenchError):
    """The numerics cannot produce an answer from the data given."""


class EcuError(BenchError):
    """Talking to the ECU failed."""


class EcuTimeoutError(EcuError, TimeoutError):
    """The ECU did not answer in time."""


class EcuResponseError(EcuError):
    """The ECU answered with an XCP error packet, or with something malformed."""


class XcpErrorResponse(EcuResponseError):
    """The ECU answered a command with an XCP error packet.

    Attributes
    ----------
    command : str
        The XCP command (``SET_MTA+DOWNLOAD``).
    error_name : str
        The XCP error (``ERR_ACCESS_LOCKED``).
    """

    def __init__(self, message: str, *, command: str, error_name: str) -> None:
        super().__init__(message)
        self.command = command
        self.error_name = error_name


class StaleAnswerError(EcuResponseError):
    """An answer that cannot be the waiting command's (wrong length): a late one."""


class EcuLockedError(EcuError):
    """The ECU's resources are protected and cannot be unlocked with the plan's seed & key."""


class EcuLinkError(EcuError):
    """A command failed after every repeat the XCP error matrix allows (one line, names it).

    The link may be back later: :meth:`EcuSession.reconnect` is the way on.

    Attributes
    ----------
    command : str
        The command (or unit of commands, ``SET_MTA+DOWNLOAD``) that failed.
    attempts : int
        How often it was sent.
    """

    def __init__(self, message: str, *, command: str = "", attempts: int = 0) -> None:
        super().__init__(message)
        self.command = command
        self.attempts = attempts


class EcuLinkTimeoutError(EcuLinkError, EcuTimeoutError):
    """The last attempts of a command (or of the SYNCH before it) got no answer."""


class EcuBusyError(EcuLinkError, EcuResponseError):
    """The ECU kept answering ERR_CMD_BUSY for longer than the retries allow."""


class EcuReconnectError(EcuLinkError):
    """:meth:`EcuSession.reconnect` could not re-establish the session within its time."""


class SymbolError(EcuError, KeyError):
    """A name cannot be resolved (not in the A2L / symbol table, wrong kind)."""

    exit_status = EXIT_BAD_INPUT

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class CalibrationError(EcuError):
    """A calibration write was refused, or its read-back did not match."""


class CalibrationRejectedError(CalibrationError, XcpErrorResponse):
    """The ECU rejected a calibration write (SET_MTA/DOWNLOAD) with an XCP error."""


class LimitError(CalibrationError, ValueError):
    """A calibration value lies outside the A2L's or the plan's limits."""


class DaqError(EcuError):
    """DAQ could not be set up, or the stream broke (lost samples, stalled)."""


class RecordingWriteError(BenchError):
    """The raw recording cannot be written."""


class SafeStateError(BenchError):
    """The safe state could not be reached or verified: the bench needs a human."""


class SweepStopped(BenchError):
    """The sweep stopped early on a threshold or a watchdog (exit status 3)."""

    exit_status = EXIT_STOPPED_EARLY


class ReportError(InputError):
    """A results directory cannot be reported (missing or damaged), or sweeps cannot be compared."""


class RefusedError(InputError):
    """benchctl will not do this to a results directory, and changed nothing in it (exit 2).

    ``benchctl resume`` of a sweep that cannot be resumed, ``benchctl restore`` of one that
    needs no restore, a run beside a sweep whose host died and was never restored.
    """
