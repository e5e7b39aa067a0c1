"""``benchctl restore DIR``: put the ECU back after the host died mid-sweep.

After ``kill -9`` or a power cut, ``results.json`` stays valid with ``"status":
"running"`` and the ECU keeps the last tuning and the oscillator on. The session that
wrote them is gone, and with it the originals it kept, so the restore writes every
value of ``calibration_initial`` explicitly (each write verified by read-back), through
the sweep's own :class:`~benchctl.sweep.safe_state.SafeState`: oscillator off first,
then the calibrations, all read back, the oscillator left off, each step retried until
the timeout. The result goes into ``results.json``: ``restored: {at, ok,
calibration_final, problems, notes}``; when verified, the sweep is finished as
``stopped_early`` with ``stop_kind: "host_died"`` (a ``benchctl resume`` may then
continue it); when not, the status stays ``running`` so that ``run`` keeps refusing
the directory until a restore succeeds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchctl.errors import BenchError, RefusedError
from benchctl.plan.model import Plan
from benchctl.report.results import ResultsFile
from benchctl.sweep.ports import DaqStreamPort, EcuPort, LinkStatsLike, ReconnectLike, WriteRecordLike
from benchctl.sweep.resume import (
    MODE_DRY_RUN,
    check_ecu_state,
    check_plan_unchanged,
    load_plan_copy,
    load_sweep,
    now_utc,
)
from benchctl.sweep.safe_state import OscillatorNames, SafeState
from benchctl.sweep.stops import HOST_DIED

STOP_REASON = "host died; restored by benchctl restore"
"""The stop reason a restored sweep records."""

DEFAULT_TIMEOUT_S = 60.0
"""How long the restore keeps trying when the plan's ECU section does not say."""


class ExplicitRestore:
    """An ECU port whose ``restore`` writes given values (not what this session wrote).

    Parameters
    ----------
    port : EcuPort
        A fresh session (it wrote nothing, so its own restore knows nothing).
    values : mapping
        Name -> value to write back (``calibration_initial``).
    """

    def __init__(self, port: EcuPort, values: Mapping[str, float]) -> None:
        self._port = port
        self._values = dict(values)
        self.on_write: Callable[[Any], None] | None = None

    def read(self, name: str) -> float:
        return self._port.read(name)

    def write(self, name: str, value: float) -> WriteRecordLike:
        return self._port.write(name, value)

    def restore(self) -> Sequence[WriteRecordLike]:
        """Write every value (each verified by the port's read-back); the first failure raises."""
        return [self._port.write(name, value) for name, value in self._values.items()]

    def unit(self, name: str) -> str:
        return self._port.unit(name)

    def identity(self) -> Mapping[str, str | None]:
        return self._port.identity()

    def start_daq(self, signals: Sequence[str], event: int | str,
                  sink: Callable[[Any], None]) -> DaqStreamPort:
        raise BenchError("a restore streams no DAQ")

    @property
    def on_link_event(self) -> Callable[[str], None] | None:
        return self._port.on_link_event

    @on_link_event.setter
    def on_link_event(self, hook: Callable[[str], None] | None) -> None:
        self._port.on_link_event = hook

    @property
    def link_stats(self) -> LinkStatsLike:
        return self._port.link_stats

    def reconnect(self, timeout_s: float) -> ReconnectLike:
        return self._port.reconnect(timeout_s)


@dataclass(frozen=True)
class RestoreOutcome:
    """How a restore ended.

    Attributes
    ----------
    ok : bool
        Every calibration reads back as ``calibration_initial`` and the oscillator is off.
    results_path : Path
    calibration_final : dict or None
        What was read back (None when nothing was connected: a dry run's simulator).
    problems : list of str
    notes : list of str
    """

    ok: bool
    results_path: Path
    calibration_final: dict[str, float] | None
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def restore_ecu(port: EcuPort, plan: Plan, calibration_initial: Mapping[str, float], *,
                timeout_s: float, on_status: Callable[[str], None] | None = None
                ) -> tuple[bool, dict[str, float], list[str], list[str]]:
    """Write ``calibration_initial`` back through ``port``, oscillator off, verify.

    Returns
    -------
    ok, calibration_final, problems, notes
        ``ok`` when the safe state verified every step and a last read of every value
        equals ``calibration_initial`` (the oscillator: off).
    """
    osc = plan.oscillator
    wrapped = ExplicitRestore(port, calibration_initial)
    names = list(dict.fromkeys([*calibration_initial, *(n for n in (osc.amplitude, osc.enable) if n)]))
    safe = SafeState(wrapped, OscillatorNames(osc.amplitude, osc.enable), names,
                     timeout_s=timeout_s, on_status=on_status)
    report = safe.reach(wrote_any=True, stream=None)
    problems = list(report.problems)
    final = dict(report.calibration_final or {})
    if report.ok:
        check = check_ecu_state(port, calibration_initial, plan)
        problems += check.problems
        final.update(check.readings)
    return not problems, final, problems, list(report.notes)


def restore_directory(out_dir: str | Path, *, plan_path: str | Path | None = None,
                      timeout_s: float | None = None,
                      connect: Callable[[Plan], Any] | None = None,
                      on_status: Callable[[str], None] | None = None) -> RestoreOutcome:
    """Restore the ECU of the sweep in ``out_dir`` whose host died, and record it.

    Parameters
    ----------
    out_dir : path-like
    plan_path : path-like, optional
        Instead of ``DIR/plan.yaml`` (its fingerprint must match).
    timeout_s : float, optional
        How long to keep trying; default the plan's ``ecu.safe_state_timeout_s`` or 60 s.
    connect : callable, optional
        ``plan -> context manager yielding an EcuPort``; default an
        :class:`~benchctl.ecu.session.EcuSession` on the plan's ``ecu:`` section.
    on_status : callable, optional
        Told what the restore waits for.

    Raises
    ------
    RefusedError
        No sweep in ``out_dir``; the sweep is not ``running`` (it ended, and its own
        safe state ran); the plan changed since. Nothing is touched.
    EcuError
        The ECU could not be connected at all (nothing recorded; try again).
    """
    out, document = load_sweep(out_dir)
    if document["status"] != "running":
        raise RefusedError(f"{out}: nothing to restore: the sweep ended ({document['status']}) and "
                           "its own safe state ran")
    plan = load_plan_copy(out, document, plan_path)
    check_plan_unchanged(out, document, plan)
    initial = document.get("calibration_initial")
    results = ResultsFile(out / "results.json")
    if not initial:
        return _record(results, document, True, None, [], ["nothing was written: no calibration_initial"])
    if document.get("mode") == MODE_DRY_RUN:  # the simulated ECU died with the host
        return _record(results, document, True, None, [],
                       ["a dry run: the simulated ECU died with the host; nothing to write"])
    if plan.dry_run_only:
        raise RefusedError(f"{out}: the plan has no ECU to connect to ({plan.source})")
    if timeout_s is None:
        timeout_s = float(getattr(plan.ecu, "safe_state_timeout_s", None) or DEFAULT_TIMEOUT_S)
    with (connect or _session)(plan) as port:
        ok, final, problems, notes = restore_ecu(port, plan, initial, timeout_s=timeout_s,
                                                 on_status=on_status)
    return _record(results, document, ok, final, problems, notes)


def _session(plan: Plan) -> Any:
    from benchctl.ecu.session import EcuSession

    assert plan.ecu is not None
    return EcuSession(plan.ecu)


def _record(results: ResultsFile, document: dict[str, Any], ok: bool, final: dict[str, float] | None,
            problems: list[str], notes: list[str]) -> RestoreOutcome:
    """``restored`` in results.json; finished as stopped_early/host_died when ``ok``."""
    results.reopen(document)  # it is running already: nothing else changes
    results.set_field("restored", {"at": now_utc(), "ok": ok, "calibration_final": final,
                                   "problems": problems, "notes": notes})
    if ok:
        results.set_field("stop_kind", HOST_DIED)
        results.finish("stopped_early", STOP_REASON, document.get("bench_time_s"),
                       final if final is not None else document.get("calibration_final"))
    return RestoreOutcome(ok, results.path, final, problems, notes)


__all__ = ["ExplicitRestore", "RestoreOutcome", "STOP_REASON", "restore_directory", "restore_ecu"]
