"""The safe state: oscillator off, every calibration restored and verified, DAQ stopped.

Called on every exit from a sweep, planned or not. It talks only to the ECU port -- never
to the recording or ``results.json``, whose failure (a full disk) must not stop a restore.
Every step is tried whatever the previous one did, and the steps not yet verified are
tried again, round after round, reconnecting when the port can, until all are verified
or ``timeout_s`` of wall time has passed (the link may be down: there is no ECU time
then). ``on_status`` hears what it waits for, for the display.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from benchctl.errors import BenchError
from benchctl.sweep.ports import DaqStreamPort, EcuPort

log = logging.getLogger(__name__)

RETRY_INTERVAL_S = 0.5
"""Wall time between two rounds of the steps not yet verified."""


@dataclass(frozen=True)
class OscillatorNames:
    """The oscillator's calibrations (``enable`` may be absent)."""

    amplitude: str
    enable: str | None = None


@dataclass
class SafeStateReport:
    """How the safe state ended.

    Attributes
    ----------
    ok : bool
        Every step verified.
    problems : list of str
        The last failure of every step still unverified (empty when ``ok``).
    calibration_final : dict or None
        Every calibration written, read back after the restore (None if nothing was written).
    rounds : int
        Rounds of attempts (1 when everything worked at once).
    reconnects : int
        Reconnections made on the way.
    notes : list of str
        Things the operator should know that are not failures.
    reset_detected : bool
        A reconnection found that the ECU had been reset (calibrations at boot values).
    """

    ok: bool
    problems: list[str]
    calibration_final: dict[str, float] | None
    rounds: int = 1
    reconnects: int = 0
    notes: list[str] = field(default_factory=list)
    reset_detected: bool = False


class SafeState:
    """Reach the safe state through ``port``.

    Parameters
    ----------
    port : EcuPort
    oscillator : OscillatorNames
    written : sequence of str
        Every calibration the sweep may have written (read back at the end).
    timeout_s : float
        Longest wall time to keep trying (``ecu.safe_state_timeout_s``).
    on_status : callable, optional
        Told, in one line, what the safe state waits for.
    clock, sleep : callable
        Wall clock and sleep (tests inject fakes).
    """

    def __init__(self, port: EcuPort, oscillator: OscillatorNames, written: Sequence[str], *,
                 timeout_s: float, on_status: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self._port = port
        self._osc = oscillator
        self._written = list(written)
        self._timeout_s = float(timeout_s)
        self._on_status = on_status
        self._clock = clock
        self._sleep = sleep

    def reach(self, *, wrote_any: bool, stream: DaqStreamPort | None) -> SafeStateReport:
        """Oscillator off, restore, verify, force the oscillator off, stop DAQ."""
        deadline = self._clock() + self._timeout_s
        final: dict[str, float] = {}
        notes: list[str] = []
        # (name, action, the step it needs done first)
        steps: list[tuple[str, Callable[[], None], str | None]] = []
        if wrote_any:
            steps.append(("oscillator off", self._oscillator_off, None))
            steps.append(("restore", self._restore, None))
            steps.append(("read-back", lambda: self._read_back(final), "restore"))
            steps.append(("oscillator left off", lambda: self._force_off(final, notes), "read-back"))
        if stream is not None:
            steps.append(("DAQ stop", stream.stop, None))
        pending = {name: (action, needs) for name, action, needs in steps}
        problems: dict[str, str] = {}
        rounds = reconnects = 0
        reset = False
        while True:
            rounds += 1
            for name, (action, needs) in list(pending.items()):
                if needs in pending:
                    continue  # e.g. no read-back before the restore is verified
                try:
                    action()
                except Exception as exc:  # noqa: BLE001 - the safe state tries everything
                    problems[name] = _describe(name, exc)
                else:
                    problems.pop(name, None)
                    del pending[name]
                    if name == "oscillator left off":  # read back as off: verified either way
                        pending.pop("oscillator off", None)
                        problems.pop("oscillator off", None)
            if not pending or self._clock() >= deadline:
                break
            self._status(f"safe state: waiting for the ECU ({'; '.join(problems.values())})")
            self._sleep(RETRY_INTERVAL_S)
            try:
                result = self._port.reconnect(max(deadline - self._clock(), 0.0))
                reconnects += 1
                if result.reset_detected and not reset:
                    reset = True
                    notes.append("the ECU was reset while the link was down (calibrations back at boot values)")
            except Exception as exc:  # noqa: BLE001 - keep trying until the deadline
                self._status(f"safe state: reconnect failed: {exc}")
        ok = not pending
        for p in problems.values():
            log.error("safe state: %s", p)
        return SafeStateReport(ok, list(problems.values()) if not ok else [],
                               final if wrote_any else None, rounds, reconnects, notes, reset)

    # ------------------------------------------------------------------ steps

    def _oscillator_off(self) -> None:
        self._port.write(self._osc.amplitude, 0.0)
        if self._osc.enable is not None:
            self._port.write(self._osc.enable, 0)

    def _restore(self) -> None:
        self._port.restore()

    def _read_back(self, final: dict[str, float]) -> None:
        failures = []
        for name in self._written:
            try:
                final[name] = self._port.read(name)
            except Exception as exc:  # noqa: BLE001
                failures.append(_describe(name, exc))
        if failures:
            raise BenchError("; ".join(failures))

    def _force_off(self, final: Mapping[str, float], notes: list[str]) -> None:
        """If the ECU booted with the oscillator on, the restore switched it on again."""
        osc = self._osc
        on = final.get(osc.amplitude, 0.0) != 0.0 and (osc.enable is None or bool(final.get(osc.enable)))
        if not on:
            return
        for name in (osc.amplitude, osc.enable):
            if name:
                self._port.write(name, 0)
                value = self._port.read(name)
                if value != 0:
                    raise BenchError(f"{name} reads {value:g} after writing 0")
                if isinstance(final, dict):
                    final[name] = value
        notes.append("the oscillator was on before the sweep; it was left off")
        log.warning("the oscillator was on before the sweep; it was left off")

    def _status(self, text: str) -> None:
        if self._on_status is not None:
            try:
                self._on_status(text)
            except Exception:
                log.exception("safe-state status display failed")


def _describe(what: str, exc: BaseException) -> str:
    if isinstance(exc, BenchError):
        return f"{what}: {exc}"
    return f"{what}: {type(exc).__name__}: {exc}"


__all__ = ["OscillatorNames", "SafeState", "SafeStateReport"]
