"""The XCP link: pyxcp's Master, wrapped, with every pyxcp/python-can error translated.

:class:`XcpLink` connects (with retries), reads the ECU's properties, unlocks by seed
& key, moves bytes (SHORT_UPLOAD/UPLOAD, SET_MTA + DOWNLOAD), reads the ECU clock
(GET_DAQ_CLOCK, unwrapped) and provides the pyxcp DAQ policy that feeds a
:class:`~benchctl.ecu.daq.SampleBuffer`. It knows nothing of names or physical values;
:class:`benchctl.ecu.session.EcuSession` builds on it. With :mod:`benchctl.ecu.pyxcp_config`
it is the only code that imports pyxcp.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import can

from benchctl.ecu import pyxcp_config
from benchctl.ecu.config import CanTransport, EcuConfig
from benchctl.ecu.conversion import ByteOrder
from benchctl.ecu.daq import unwrap_forward
from benchctl.ecu.retry import BUSY_WAIT_S, LinkMonitor, Repeat, ResponseGuard, recovery_for
from benchctl.ecu.seedkey import SeedKeyError, SeedKeyFunction
from benchctl.ecu.xcp_errors import XCP_ERROR_TEXTS, translate_errors, xcp_types
from benchctl.errors import (
    CalibrationRejectedError,
    DaqError,
    EcuBusyError,
    EcuError,
    EcuLinkError,
    EcuLinkTimeoutError,
    EcuLockedError,
    EcuResponseError,
    EcuTimeoutError,
    StaleAnswerError,
    XcpErrorResponse,
)

__all__ = ["XCP_ERROR_TEXTS", "CalibrationRejectedError", "EcuInfo", "EcuLockedError", "StaleAnswerError",
           "XcpErrorResponse", "XcpLink", "translate_errors", "xcp_types"]

T = TypeVar("T")

_LOG = logging.getLogger(__name__)

#: Resources benchctl needs unlocked.
NEEDED_RESOURCES = ("calpag", "daq")
_ALL_RESOURCES = ("calpag", "daq", "stim", "pgm", "dbg")
_RESOURCE_NAMES = {"calpag": "CAL/PAG", "daq": "DAQ", "stim": "STIM", "pgm": "PGM", "dbg": "DBG"}

#: GET_DAQ_CLOCK (legacy format) carries a 32-bit tick counter.
CLOCK_BITS = 32


class _NoTimeoutRestart(threading.Event):
    """Stands in for pyxcp's ``timer_restart_event``: setting it has no effect.

    pyxcp restarts a pending command's timeout on every DAQ frame (and on
    EV_CMD_PENDING), so with DAQ running a lost response would block the command
    thread forever, and with it the way back to the safe state. benchctl wants every
    command answered within ``timeout_s``.
    """

    def set(self) -> None:
        return None


@dataclass(frozen=True)
class EcuInfo:
    """What CONNECT and the info commands said about the ECU.

    Attributes
    ----------
    byte_order : {"little", "big"}
    max_cto, max_dto : int
        Largest command / data packet in bytes.
    supports_daq, supports_calpag : bool
    protected : tuple of str
        Resources still protected by seed & key (``calpag``, ``daq``, ...).
    clock_tick_ns : float or None
        One DAQ timestamp / clock tick in ns; None without DAQ.
    identifier : str or None
        The ECU's ASCII identification (GET_ID type 0); None when it gives none.
    """

    byte_order: ByteOrder
    max_cto: int
    max_dto: int
    supports_daq: bool
    supports_calpag: bool
    protected: tuple[str, ...]
    clock_tick_ns: float | None
    identifier: str | None = None


class XcpLink:
    """One pyxcp Master and what it needs (application, bus).

    Parameters
    ----------
    config : EcuConfig
    bus : can.BusABC, optional
        Used as is and not shut down; otherwise a bus is opened from ``config.transport``.
    seed_key : callable, optional
        ``key = f(resource, seed)``.
    monitor : LinkMonitor, optional
        Counts timeouts, repeats and resyncs (and tells its hook).

    Notes
    -----
    Every command goes through :meth:`call`, which applies the XCP error matrix
    (:mod:`benchctl.ecu.retry`): a timeout is followed by SYNCH and a repeat, ERR_CMD_BUSY
    by a wait and a repeat. Commands that belong together are repeated as a unit
    (SET_MTA + DOWNLOAD, SET_MTA + UPLOAD, the whole DAQ setup), so every repeat is safe.
    """

    def __init__(self, config: EcuConfig, *, bus: can.BusABC | None = None,
                 seed_key: SeedKeyFunction | None = None, monitor: LinkMonitor | None = None) -> None:
        self.config = config
        self.timeout_s = float(config.timeout_s)
        self.retries = int(config.retries)
        self.monitor = monitor if monitor is not None else LinkMonitor()
        self._guard: ResponseGuard | None = None
        self._in_step = True
        self._given_bus = bus
        self._own_bus: can.BusABC | None = None
        self._seed_key = seed_key
        self._app: Any = None
        self.master: Any = None
        self.info: EcuInfo | None = None
        self._clock_lock = threading.Lock()
        self._last_ecu_ns: int | None = None
        self._last_ecu_monotonic_s: float | None = None
        self._clock_supported = True

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        """Connect (with retries), read the ECU's properties and unlock what is protected."""
        if self.master is not None:
            return
        try:
            self._connect()
            self._read_info()
            self._unlock()
        except BaseException:
            self.close()
            raise

    def close(self, *, disconnect: bool = True) -> None:
        """Disconnect and release everything. Idempotent; never raises for the ECU's sake.

        Parameters
        ----------
        disconnect : bool
            Send DISCONNECT first (once, not repeated); a reconnect skips it.
        """
        master, self.master = self.master, None
        self._guard = None
        self._in_step = True
        if master is not None:
            if disconnect:
                try:
                    with translate_errors("DISCONNECT", self.timeout_s):
                        master.disconnect()
                except EcuError as exc:
                    _LOG.warning("%s", exc)
            master.close()
            listener = getattr(master.transport, "listener", None)
            if listener is not None and listener.is_alive() and listener is not threading.current_thread():
                listener.join(timeout=1.0)  # it must not read the next Master's frames
        if self._app is not None:
            pyxcp_config.release_pyxcp_application(self._app)
            self._app = None
        bus, self._own_bus = self._own_bus, None
        if bus is not None:
            bus.shutdown()

    def require_master(self) -> Any:
        """The pyxcp Master, with stale responses dropped; :class:`EcuError` when not connected.

        Commands are strictly sequential, so any response still queued before a new
        operation answers an earlier command that timed out; taken for the next one's
        answer it would desynchronise the session (seen under load). It is dropped.
        """
        if self.master is None:
            raise EcuError("the ECU session is not open")
        if self._guard is not None:
            dropped = self._guard.drain()
            if dropped:
                _LOG.warning("dropped %d late XCP answer(s)", dropped)
        return self.master

    # -- error matrix ------------------------------------------------------------------
    def call(self, command: str, action: Callable[[Any], T],
             rejected: type[XcpErrorResponse] = XcpErrorResponse) -> T:
        """Run ``action(master)`` (one command or a unit of them) under the XCP error matrix.

        Parameters
        ----------
        command : str
            Named in messages and link events (``SHORT_UPLOAD``, ``SET_MTA+DOWNLOAD``).
        action : callable
            Sends the command(s); must be safe to repeat as a whole.
        rejected : type
            Raised for an XCP error packet that is not repeated.

        Returns
        -------
        Whatever ``action`` returns.

        Raises
        ------
        EcuLinkTimeoutError
            Still no answer after ``retries`` repeats (each after a SYNCH), or SYNCH unanswered.
        EcuLinkError
            Still answers that cannot be this command's after the repeats.
        EcuBusyError
            ERR_CMD_BUSY for longer than ``(retries + 1) * timeout_s``.
        XcpErrorResponse (``rejected``)
            Any other XCP error (ERR_ACCESS_DENIED, ...), not repeated.
        EcuError
            The session is not open, or the transport failed.
        """
        failures = 0
        sends = 0
        why = ""
        busy_deadline: float | None = None
        last: EcuError | None = None
        while True:
            master = self.require_master()
            if not self._in_step:
                try:
                    self._resync(master)
                except EcuTimeoutError as exc:
                    failures, last = failures + 1, exc
                    if failures > self.retries:
                        raise self._gave_up(command, sends, last) from exc
                    continue
            if sends:
                self.monitor.repeat(command, sends + 1, why)
            sends += 1
            try:
                with translate_errors(command, self.timeout_s, rejected):
                    return action(master)
            except EcuTimeoutError as exc:
                self.monitor.timeout(command, self.timeout_s)
                self._in_step, condition, last = False, "timeout", exc
            except XcpErrorResponse as exc:
                condition, last = exc.error_name, exc
                if recovery_for(condition).repeat is Repeat.NEVER:
                    raise
            except EcuResponseError as exc:  # malformed or of the wrong length: a late answer
                _LOG.info("%s", exc)
                self._in_step, condition, last = False, "stale answer", exc
            if recovery_for(condition).repeat is Repeat.WHILE_BUSY:
                now = time.monotonic()
                busy_deadline = busy_deadline or now + (self.retries + 1) * self.timeout_s
                if now > busy_deadline:
                    raise EcuBusyError(f"{command}: the ECU stayed busy (ERR_CMD_BUSY) for "
                                       f"{(self.retries + 1) * self.timeout_s:g} s", command=command,
                                       attempts=sends) from last
                time.sleep(BUSY_WAIT_S)
            else:
                failures += 1
                if failures > self.retries:
                    raise self._gave_up(command, sends, last) from last
            why = condition

    def _gave_up(self, command: str, sends: int, last: EcuError) -> EcuLinkError:
        tries = f"{sends} attempt(s), SYNCH between them"
        if isinstance(last, EcuTimeoutError):
            return EcuLinkTimeoutError(f"{command}: no answer from the ECU within {self.timeout_s:g} s ({tries})",
                                       command=command, attempts=sends)
        return EcuLinkError(f"{command}: no valid answer from the ECU ({tries}; last: {last})",
                            command=command, attempts=sends)

    def _resync(self, master: Any) -> None:
        """SYNCH until answered ERR_CMD_SYNCH; every answer queued before it is dropped."""
        assert self._guard is not None
        before = self._guard.dropped
        self._guard.drain()
        try:
            with translate_errors("SYNCH", self.timeout_s):
                master.synch()
        except EcuTimeoutError:
            self.monitor.timeout("SYNCH", self.timeout_s)
            raise
        self._in_step = True
        self.monitor.resync(self._guard.dropped - before)

    def _open_bus(self) -> can.BusABC | None:
        transport = self.config.transport
        if self._given_bus is not None or not isinstance(transport, CanTransport):
            return self._given_bus
        options: dict[str, Any] = {"bitrate": transport.bitrate, "fd": transport.fd}
        if transport.fd and transport.data_bitrate:
            options["data_bitrate"] = transport.data_bitrate
        try:
            self._own_bus = can.Bus(interface=transport.interface, channel=transport.channel, **options)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise EcuError(f"cannot open CAN interface {transport.interface!r} channel "
                           f"{transport.channel!r}: {exc}") from exc
        return self._own_bus

    def _connect(self) -> None:
        settings = pyxcp_config.build_pyxcp_settings(self.config, self._seed_key)
        bus = self._open_bus()
        self._app = pyxcp_config.create_pyxcp_application(settings)
        master_module = pyxcp_config.import_preserving_hooks("pyxcp.master")
        self.master = master_module.Master(settings.transport_name, config=self._app,
                                           transport_layer_interface=bus)
        self.master.transport.timer_restart_event = _NoTimeoutRestart()  # strict command timeout
        self._guard = ResponseGuard(self.master.transport)
        self._in_step = True
        with translate_errors("transport connect", self.timeout_s):
            self.master.transport.connect()
        attempts = self.config.connect_retries + 1
        for attempt in range(1, attempts + 1):
            try:
                with translate_errors("CONNECT", self.timeout_s):
                    self.master.connect()
                return
            except EcuTimeoutError as exc:
                _LOG.info("CONNECT attempt %d/%d: %s", attempt, attempts, exc)
                if attempt == attempts:
                    raise EcuTimeoutError(
                        f"CONNECT: no answer from the ECU after {attempts} attempt(s) of "
                        f"{self.timeout_s:g} s ({self.describe()})") from exc

    def describe(self) -> str:
        """The link in words, for messages."""
        t = self.config.transport
        if isinstance(t, CanTransport):
            return (f"CAN {t.interface} {t.channel!r}, master id 0x{t.can_id_master:X}, "
                    f"slave id 0x{t.can_id_slave:X}")
        return f"XCP on {t.protocol.upper()} {t.host}:{t.port}"

    def _protection(self) -> tuple[str, ...]:
        status = self.call("GET_STATUS", lambda m: m.getStatus().resourceProtectionStatus)
        self.master._setProtectionStatus(status)  # what cond_unlock consults
        return tuple(r for r in _ALL_RESOURCES if getattr(status, r))

    def _read_info(self) -> None:
        master = self.master
        props = master.slaveProperties
        if props.bytesPerElement != 1:
            raise EcuError(f"address granularity {props.addressGranularity} is not supported (BYTE only)")
        if props.optionalCommMode:
            self.call("GET_COMM_MODE_INFO", lambda m: m.getCommModeInfo())
        protected = self._protection()
        tick_ns = None
        if props.supportsDaq:
            resolution = self.call("GET_DAQ_RESOLUTION_INFO", lambda m: m.getDaqResolutionInfo())
            unit_ns = xcp_types().DAQ_TIMESTAMP_UNIT_TO_NS[str(resolution.timestampMode.unit)]
            tick_ns = float(unit_ns) * int(resolution.timestampTicks) or None
        order: ByteOrder = "little" if str(props.byteOrder) == "INTEL" else "big"
        self.info = EcuInfo(order, int(props.maxCto), int(props.maxDto), bool(props.supportsDaq),
                            bool(props.supportsCalpag), protected, tick_ns, self._identifier())

    def _identifier(self) -> str | None:
        """GET_ID type 0 (ASCII text); optional in XCP, so an ECU without it gives None."""
        try:
            text = self.call("GET_ID", lambda m: m.identifier(0))
        except EcuError as exc:
            _LOG.info("GET_ID: %s", exc)
            return None
        return str(text).strip("\0 ") or None if text is not None else None

    def _unlock(self) -> None:
        assert self.info is not None
        locked = [r for r in NEEDED_RESOURCES if r in self.info.protected]
        if not locked:
            return
        names = ", ".join(_RESOURCE_NAMES[r] for r in locked)
        if self._seed_key is None:
            raise EcuLockedError(f"the ECU protects {names} by seed & key and the plan has no ecu.seed_key")
        try:
            self.call("GET_SEED+UNLOCK", lambda m: m.cond_unlock(" ".join(locked)))
        except (XcpErrorResponse, SeedKeyError) as exc:
            raise EcuLockedError(f"unlocking {names} failed: {exc}") from exc
        protected = self._protection()
        still = [_RESOURCE_NAMES[r] for r in locked if r in protected]
        if still:
            raise EcuLockedError(f"{', '.join(still)} still locked after UNLOCK")
        self.info = replace(self.info, protected=protected)

    # -- memory ------------------------------------------------------------------------
    def upload(self, address: int, extension: int, length: int) -> bytes:
        """Read ``length`` bytes (SHORT_UPLOAD when it fits one response, else SET_MTA + UPLOAD).

        An answer of the wrong length is a late answer to another command: the session
        is resynchronised and the read repeated.
        """
        chunk = self.info.max_cto - 1 if self.info else 7

        def short(master: Any) -> bytes:
            return self._expect(bytes(master.shortUpload(length, address, extension)), length, address)

        def block(master: Any) -> bytes:
            master.setMta(address, extension)
            parts = []
            for start in range(0, length, chunk):
                size = min(chunk, length - start)
                parts.append(self._expect(bytes(master.upload(size))[:size], size, address + start))
            return b"".join(parts)

        if length <= chunk:
            return self.call("SHORT_UPLOAD", short)
        return self.call("SET_MTA+UPLOAD", block)

    @staticmethod
    def _expect(data: bytes, length: int, address: int) -> bytes:
        if len(data) != length:
            raise StaleAnswerError(f"upload of {length} bytes at 0x{address:X} returned {len(data)}")
        return data

    def download(self, address: int, extension: int, data: bytes) -> None:
        """Write ``data`` with SET_MTA + DOWNLOAD (``max_cto - 2`` bytes per DOWNLOAD), as a unit.

        Repeating the unit writes the same bytes to the same address again: safe.

        Raises
        ------
        CalibrationRejectedError
            The ECU answered an XCP error.
        EcuLinkError
            No answer (or no valid one) after the repeats.
        """
        chunk = self.info.max_cto - 2 if self.info else 6

        def write(master: Any) -> None:
            master.setMta(address, extension)
            for start in range(0, len(data), chunk):
                master.download(data[start:start + chunk])

        self.call("SET_MTA+DOWNLOAD", write, CalibrationRejectedError)

    # -- clock -------------------------------------------------------------------------
    def observe_ecu_ns(self, unwrapped_ns: int) -> None:
        """Note an ECU time seen elsewhere (DAQ), the reference for unwrapping the clock."""
        with self._clock_lock:
            if self._last_ecu_ns is None or unwrapped_ns > self._last_ecu_ns:
                self._last_ecu_ns = int(unwrapped_ns)
                self._last_ecu_monotonic_s = time.monotonic()

    def clock_wrap_ns(self) -> int | None:
        """Period of the 32-bit ECU clock in ns."""
        tick_ns = self.info.clock_tick_ns if self.info else None
        return round(2**CLOCK_BITS * tick_ns) if tick_ns else None

    @property
    def last_ecu_ns(self) -> int | None:
        """The latest (unwrapped) ECU time seen, from clock reads and DAQ; None before any."""
        with self._clock_lock:
            return self._last_ecu_ns

    def since_last_ecu_time_s(self) -> float:
        """Host seconds since :attr:`last_ecu_ns` was seen (0 before any)."""
        with self._clock_lock:
            seen = self._last_ecu_monotonic_s
        return 0.0 if seen is None else time.monotonic() - seen

    def raw_clock_ns(self) -> int | None:
        """GET_DAQ_CLOCK in ns as the ECU counts it (not unwrapped); None without a clock."""
        tick_ns = self.info.clock_tick_ns if self.info else None
        if tick_ns is None or not self._clock_supported:
            return None
        try:
            ticks = self.call("GET_DAQ_CLOCK", lambda m: m.getDaqClock().timestamp)
        except XcpErrorResponse as exc:
            _LOG.info("no ECU clock: %s", exc)
            self._clock_supported = False
            return None
        return round(ticks * tick_ns)

    def ecu_time_ns(self) -> int | None:
        """GET_DAQ_CLOCK, unwrapped against the latest ECU time seen; None without a clock."""
        raw_ns = self.raw_clock_ns()
        if raw_ns is None:
            return None
        with self._clock_lock:
            reference = self._last_ecu_ns
        unwrapped = raw_ns if reference is None else unwrap_forward(raw_ns, reference, self.clock_wrap_ns())
        self.observe_ecu_ns(unwrapped)
        return unwrapped

    def event_cycle_s(self, channel: int) -> float | None:
        """Cycle time of an event channel from GET_DAQ_EVENT_INFO; None if unknown."""
        try:
            info = self.call("GET_DAQ_EVENT_INFO", lambda m: m.getDaqEventInfo(channel))
        except (XcpErrorResponse, EcuTimeoutError) as exc:
            _LOG.info("event %d: %s", channel, exc)
            return None
        exponent = xcp_types().EVENT_CHANNEL_TIME_UNIT_TO_EXP.get(str(info.eventChannelTimeUnit))
        cycle = int(info.eventChannelTimeCycle)
        return cycle * 10.0**exponent if (exponent is not None and cycle > 0) else None

    # -- DAQ ---------------------------------------------------------------------------
    def swap_policy(self, policy: Any) -> Any:
        """Install a DAQ policy on the running transport; returns the previous one.

        pyxcp binds its policy when the Master is created; benchctl connects first and
        starts DAQ later, so the policy is exchanged under pyxcp's policy lock.
        """
        transport = self.require_master().transport
        with transport.policy_lock:
            previous, transport.policy = transport.policy, policy
        policy.xcp_master = self.master
        return previous

    def program_daq(self, policy: Any, command: Callable[[], None], what: str) -> None:
        """Run a pyxcp DAQ policy step (setup/start/stop) as a unit, errors translated to DaqError.

        Each step is safe to repeat as a whole (the setup begins with FREE_DAQ).
        """

        def step(master: Any) -> None:
            try:
                command()
            except (RuntimeError, TypeError, ValueError) as exc:  # pyxcp's own DAQ setup errors
                raise DaqError(f"{what}: {exc}") from exc

        try:
            self.call(what, step)
        except (EcuLinkError, DaqError):
            raise
        except EcuError as exc:
            raise DaqError(f"{what}: {exc}") from exc
