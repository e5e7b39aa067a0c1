"""The ECU session: verified, restorable calibration writes by name, and DAQ streams.

:class:`EcuSession` connects through :class:`~benchctl.ecu.link.XcpLink` (pyxcp),
unlocks by seed & key, resolves names (A2L or table), reads and writes in physical
units, keeps the original of everything it writes so that :meth:`EcuSession.restore`
can put it back, and starts DAQ streams (:mod:`benchctl.ecu.daq`).

Every write is checked before anything is sent (kind, read-only, the A2L's limits,
the plan's limits, the data type's range) and verified after by reading it back.

Faults: every command follows the XCP error matrix (:mod:`benchctl.ecu.retry`): a
timeout is followed by SYNCH and a repeat (``ecu.retries``), ERR_CMD_BUSY by a wait and
a repeat, and a late answer is never taken for another command's. What the link went
through is counted in :attr:`EcuSession.link_stats` and told, one line per event, to
``on_link_event``. A command that still fails raises :class:`~benchctl.errors.EcuLinkError`
(naming it); :meth:`EcuSession.reconnect` re-establishes the session and says whether
the ECU was reset meanwhile (:class:`~benchctl.ecu.recovery.ReconnectResult`).

Threading: call the session from one thread (the sweep's). pyxcp's listener thread
delivers DAQ; pyxcp keeps its application and error handler process-wide, so there is
one session per process at a time.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import can

from benchctl.ecu.config import EcuConfig
from benchctl.ecu.conversion import EncodedValue, RawValue, ValueCodec
from benchctl.ecu.daq import DaqSink, DaqStream
from benchctl.ecu.daq_setup import start_stream
from benchctl.ecu.link import (
    CalibrationRejectedError,
    EcuInfo,
    EcuLockedError,
    XcpErrorResponse,
    XcpLink,
)
from benchctl.ecu.recovery import RECONNECT_PAUSE_S, ReconnectResult, clock_jumped_back, reverted_calibrations
from benchctl.ecu.retry import LinkEventHook, LinkMonitor, LinkStats
from benchctl.ecu.seedkey import load_seed_key
from benchctl.ecu.symbols import EcuSymbol, Limits, SymbolTable, build_symbol_table
from benchctl.errors import CalibrationError, DaqError, EcuError, EcuReconnectError, LimitError, SafeStateError

__all__ = [
    "CalibrationRejectedError",
    "DaqStream",
    "EcuInfo",
    "EcuLockedError",
    "EcuSession",
    "LinkStats",
    "ReconnectResult",
    "WriteRecord",
    "XcpErrorResponse",
]

_LOG = logging.getLogger(__name__)

@dataclass(frozen=True)
class WriteRecord:
    """One calibration write, as verified.

    Attributes
    ----------
    name : str
    physical : float
        The value the ECU now holds (after rounding to the data type).
    raw_value : int or float
    raw_bytes : bytes
        What was written to ECU memory.
    verified : bool
        The read-back gave the same bytes.
    ecu_time_s : float or None
        ECU clock after the write (GET_DAQ_CLOCK), on the DAQ time axis; None without a clock.
    requested : float
        The physical value asked for.
    restore : bool
        Written by :meth:`EcuSession.restore`.
    """

    name: str
    physical: float
    raw_value: RawValue
    raw_bytes: bytes
    verified: bool
    ecu_time_s: float | None
    requested: float
    restore: bool = False


class EcuSession:
    """An XCP session with one ECU.

    Parameters
    ----------
    config : EcuConfig
    bus : can.BusABC, optional
        A python-can bus to use (a dry run injects a ``virtual`` one); not shut down by
        :meth:`close`. Without it, the session opens (and closes) its own.
    on_write : callable, optional
        Called with every :class:`WriteRecord` (the recorder logs them).
    symbols : SymbolTable, optional
        Already resolved symbols; built from ``config`` (A2L + table) otherwise.
    on_link_event : callable, optional
        Called with one line of text per timeout, repeat, resync and reconnect (the
        sweep records each as an event); also the settable attribute ``on_link_event``.
        An exception it raises is logged and ignored.

    Notes
    -----
    Use as a context manager or call :meth:`open` / :meth:`close`. :meth:`close` does
    not restore calibrations; the sweep, which owns the safe state, calls :meth:`restore`.
    """

    def __init__(self, config: EcuConfig, *, bus: can.BusABC | None = None,
                 on_write: Callable[[WriteRecord], None] | None = None,
                 symbols: SymbolTable | None = None, on_link_event: LinkEventHook | None = None,
                 daq_block_s: float | None = None) -> None:
        self.config = config
        self.daq_block_s = daq_block_s
        self.symbols = symbols if symbols is not None else build_symbol_table(config)
        seed_key = load_seed_key(config.seed_key) if config.seed_key else None
        self._monitor = LinkMonitor(on_link_event)
        self._link = XcpLink(config, bus=bus, seed_key=seed_key, monitor=self._monitor)
        self.on_write = on_write
        self._originals: dict[str, EncodedValue] = {}
        self._written: dict[str, EncodedValue] = {}
        self._stream: DaqStream | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def __enter__(self) -> EcuSession:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """Connected."""
        return self._link.master is not None

    @property
    def on_link_event(self) -> LinkEventHook | None:
        """The hook told about every timeout, repeat, resync and reconnect (settable)."""
        return self._monitor.on_event

    @on_link_event.setter
    def on_link_event(self, hook: LinkEventHook | None) -> None:
        self._monitor.on_event = hook

    @property
    def link_stats(self) -> LinkStats:
        """A copy of the link's counters since the session was created."""
        return replace(self._monitor.stats)

    @property
    def info(self) -> EcuInfo | None:
        """The ECU's properties (after :meth:`open`)."""
        return self._link.info

    def open(self) -> None:
        """Connect (with retries), read the ECU's properties and unlock what is protected.

        Raises
        ------
        EcuTimeoutError
            No answer to CONNECT after ``connect_retries + 1`` attempts of ``timeout_s``.
        EcuLockedError
            CAL/PAG or DAQ is protected and no (working) seed & key is configured.
        EcuError
            The bus cannot be opened, or the ECU is not usable.
        """
        self._link.open()

    def close(self) -> None:
        """Stop DAQ, disconnect and release the bus if the session opened it. Idempotent."""
        stream = self._stream
        if stream is not None:
            try:
                stream.stop()
            except EcuError as exc:
                _LOG.warning("stopping DAQ on close: %s", exc)
        self._link.close()

    # -- values ----------------------------------------------------------------------
    def _codec(self, symbol: EcuSymbol) -> ValueCodec:
        info = self._link.info
        return symbol.codec(info.byte_order if info else "little")

    def read_value(self, name: str) -> EncodedValue:
        """Read one object (calibration or measurement): raw bytes, raw and physical value."""
        symbol = self.symbols.resolve(name)
        return self._codec(symbol).decode(self._link.upload(symbol.address, symbol.extension, symbol.size_bytes))

    def read(self, name: str) -> float:
        """Read one object (calibration or measurement) in physical units."""
        return self.read_value(name).physical

    def identity(self) -> dict[str, str | None]:
        """What identifies the ECU in the results: its GET_ID text (``id``) and the A2L's EPK."""
        info = self._link.info
        return {"id": info.identifier if info else None, "epk": self.symbols.epk}

    def unit(self, name: str) -> str:
        """Physical unit of a symbol ("" when it has none)."""
        return self.symbols.resolve(name).unit

    def limits(self, name: str) -> list[Limits]:
        """Every limit a write of ``name`` must satisfy: the A2L's (or table's) and the plan's."""
        result = self.symbols.resolve(name).limits()
        if name in self.config.limits:
            low, high = self.config.limits[name]
            result.append(Limits(float(low), float(high), "plan"))
        return result

    def check_write(self, name: str, value: float | str) -> EncodedValue:
        """Run every check a write makes before sending; return what would be written.

        Parameters
        ----------
        name : str
        value : float or str
            Physical value, or a verbal text of a ``TAB_VERB`` object.

        Raises
        ------
        SymbolError
            Unknown name, or an unknown verbal text.
        CalibrationError
            Not a calibration object (CHARACTERISTIC), or read-only.
        LimitError
            Outside the A2L's or the plan's limits (requested or rounded value), or not
            representable in the data type.
        """
        symbol = self.symbols.resolve(name)
        if not symbol.is_calibration:
            raise CalibrationError(
                f"{name}: is a {symbol.kind}, not a calibration object (CHARACTERISTIC); not written")
        if symbol.read_only:
            raise CalibrationError(f"{name}: is read-only in the A2L; not written")
        physical = float(symbol.conversion.raw_for_text(value)) if isinstance(value, str) else float(value)
        try:
            encoded = self._codec(symbol).encode(physical)
        except LimitError as exc:
            raise LimitError(f"{name}: {exc}; not written") from exc
        limits = self.limits(name)
        for candidate in (physical, encoded.physical):
            broken = [lim for lim in limits if not lim.contains(candidate)]
            if broken:
                unit = f" {symbol.unit}" if symbol.unit not in ("", "-") else ""
                every = ", ".join(lim.describe() for lim in limits)
                raise LimitError(f"{name}: {candidate:g}{unit} is outside {broken[0].describe()} "
                                 f"(all limits: {every}); not written")
        return encoded

    def write(self, name: str, value: float | str) -> WriteRecord:
        """Write a calibration in physical units, verified by read-back.

        The original value is read and kept before the first write of ``name``.

        Returns
        -------
        WriteRecord
            Also passed to ``on_write`` (with ``verified=False`` before a mismatch raises).

        Raises
        ------
        SymbolError, CalibrationError, LimitError
            From :meth:`check_write`; nothing is sent.
        CalibrationRejectedError
            The ECU refused the write (an XCP error, named).
        CalibrationError
            The read-back differs from what was written.
        """
        encoded = self.check_write(name, value)
        symbol = self.symbols.resolve(name)
        if name not in self._originals:
            self._originals[name] = self.read_value(name)
        requested = encoded.physical if isinstance(value, str) else float(value)
        return self._write_verified(symbol, encoded, requested, restore=False)

    def _write_verified(self, symbol: EcuSymbol, encoded: EncodedValue, requested: float, *,
                        restore: bool) -> WriteRecord:
        self._link.download(symbol.address, symbol.extension, encoded.raw_bytes)
        self._written[symbol.name] = encoded
        back = self._link.upload(symbol.address, symbol.extension, symbol.size_bytes)
        record = WriteRecord(symbol.name, encoded.physical, encoded.raw_value, encoded.raw_bytes,
                             back == encoded.raw_bytes, self.ecu_time_s(), requested, restore)
        if self.on_write is not None:
            self.on_write(record)
        if not record.verified:
            raise CalibrationError(f"{symbol.name}: read-back {back.hex(' ')} differs from the "
                                   f"written {encoded.raw_bytes.hex(' ')}")
        return record

    def originals(self) -> dict[str, float]:
        """Physical value of every object written, as read before its first write."""
        return {name: value.physical for name, value in self._originals.items()}

    def restore(self) -> list[WriteRecord]:
        """Write every original back, in reverse order of first write, each verified.

        Limits are not applied (the originals are what the ECU held). All are tried even
        if some fail.

        Returns
        -------
        list of WriteRecord
            One per object, in the order written.

        Raises
        ------
        SafeStateError
            Listing every object that could not be restored or verified, and why.
        """
        records, failures = [], []
        for name, original in reversed(list(self._originals.items())):
            try:
                records.append(self._restore_one(self.symbols.resolve(name), original))
            except EcuError as exc:
                failures.append(f"{name} (original {original.physical:g}): {exc}")
        if failures:
            raise SafeStateError("could not restore: " + "; ".join(failures))
        return records

    def _restore_one(self, symbol: EcuSymbol, original: EncodedValue) -> WriteRecord:
        try:
            return self._write_verified(symbol, original, original.physical, restore=True)
        except CalibrationRejectedError as exc:
            # e.g. the first write was refused too: the ECU may still hold the original
            if self._link.upload(symbol.address, symbol.extension, symbol.size_bytes) != original.raw_bytes:
                raise
            _LOG.warning("%s: restore write refused (%s), but the ECU holds the original", symbol.name, exc)
            return WriteRecord(symbol.name, original.physical, original.raw_value, original.raw_bytes, True,
                               self.ecu_time_s(), original.physical, True)

    def ecu_time_s(self) -> float | None:
        """ECU time now (GET_DAQ_CLOCK), unwrapped, on the DAQ time axis; None without a clock.

        The 32-bit clock is unwrapped against the latest ECU time seen (clock reads and
        DAQ samples), so it must be observed at least once per wrap period (71.6 min at
        1 us ticks).
        """
        ns = self._link.ecu_time_ns()
        return None if ns is None else ns / 1e9

    # -- link recovery ----------------------------------------------------------------
    def verify_written(self) -> dict[str, float]:
        """The current value (physical) of every calibration written, read from the ECU now.

        Returns
        -------
        dict name -> float
            In the order of first write; empty when nothing was written.

        Raises
        ------
        EcuLinkError
            A read failed after the repeats (the link is down: reconnect).
        EcuError
            The session is not open.
        """
        return {name: self.read(name) for name in self._originals}

    def reconnect(self, timeout_s: float) -> ReconnectResult:
        """Close and reopen the transport, CONNECT, unlock and re-read the ECU's info.

        Tries again (every 0.1 s) until it succeeds or ``timeout_s`` of wall time has
        passed; one attempt may overrun that by ``(connect_retries + 1) * timeout_s``.
        A running DAQ stream is ended (its last block delivered, STOP sent after the
        reconnect); the written calibrations are read back to detect an ECU reset.

        Parameters
        ----------
        timeout_s : float
            Wall time to keep trying, s.

        Returns
        -------
        ReconnectResult
            ``reset_detected`` says whether the ECU rebooted meanwhile (calibrations back at
            boot values or its clock behind): then the originals may hold again, DAQ is
            stopped, and anything measured since the link was lost is not valid.

        Raises
        ------
        EcuReconnectError
            Not reconnected within ``timeout_s`` (the last error chained). The session is
            closed; calling ``reconnect`` again is allowed.
        EcuLockedError
            Reconnected, but unlocking failed (a configuration problem: not retried).
        """
        start = time.monotonic()
        deadline = start + float(timeout_s)
        before_ns = self._link.last_ecu_ns
        daq_stopped = self._end_stream_locally()
        attempts = 0
        while True:
            self._link.close(disconnect=False)
            attempts += 1
            try:
                self._link.open()
                break
            except EcuLockedError:
                raise
            except EcuError as exc:
                if time.monotonic() + RECONNECT_PAUSE_S >= deadline:
                    raise EcuReconnectError(
                        f"reconnect: the ECU did not answer within {timeout_s:g} s ({attempts} attempt(s); "
                        f"last: {exc})", command="CONNECT", attempts=attempts) from exc
                time.sleep(RECONNECT_PAUSE_S)
        try:
            since_s = self._link.since_last_ecu_time_s()
            jumped = clock_jumped_back(before_ns, self._link.raw_clock_ns(), self._link.clock_wrap_ns(), since_s)
            if daq_stopped:
                self._stop_all_daq()
            now = {name: self.read_value(name) for name in self._originals}
        except EcuError as exc:
            raise EcuReconnectError(f"reconnect: the link failed again right after CONNECT: {exc}",
                                    command="CONNECT", attempts=attempts) from exc
        reverted = reverted_calibrations({n: v.raw_bytes for n, v in now.items()},
                                         {n: v.raw_bytes for n, v in self._written.items()},
                                         {n: v.raw_bytes for n, v in self._originals.items()})
        reset = bool(reverted) or jumped
        if reset:
            self._written = dict(now)  # what the ECU holds now
        elapsed_s = time.monotonic() - start
        self._monitor.reconnect(attempts, elapsed_s, reset)
        return ReconnectResult(reset, attempts, elapsed_s, reverted, jumped,
                               {n: v.physical for n, v in now.items()}, daq_stopped)

    def _end_stream_locally(self) -> bool:
        """End a running stream on the host, sending nothing; True if there was one."""
        stream, self._stream = self._stream, None
        if stream is None:
            return False
        try:
            stream.stop(send_stop=False)
        except DaqError as exc:
            _LOG.warning("ending DAQ before a reconnect: %s", exc)
        return True

    def _stop_all_daq(self) -> None:
        try:
            self._link.call("START_STOP_SYNCH stop", lambda m: m.startStopSynch(0x00))
        except XcpErrorResponse as exc:  # no DAQ configured any more (a reset): nothing to stop
            _LOG.info("stopping DAQ after a reconnect: %s", exc)

    # -- DAQ --------------------------------------------------------------------------
    def start_daq(self, signals: Sequence[str], event: int | str, sink: DaqSink, *,
                  flush_interval_s: float = 0.05, block_samples: int | None = None) -> DaqStream:
        """Stream ``signals`` on one XCP event, with ECU timestamps, to ``sink``.

        Parameters
        ----------
        signals : sequence of str
            Names to measure (measurements or calibrations).
        event : int or str
            Event name from the A2L's XCP event list, or a channel number.
        sink : callable
            Called with each :class:`~benchctl.ecu.daq.DaqBlock` on the stream's consumer thread.
        flush_interval_s : float
            Longest time a sample waits on the host before it is handed over.
        block_samples : int, optional
            Hand over as soon as this many samples are waiting; default
            ``DAQ_BLOCK_ECU_S`` of ECU time at the event's rate, so a block never holds
            more than that, however fast the ECU's clock runs (a dry run's simulator
            runs it many times faster than the host's ``flush_interval_s``); the
            session's ``daq_block_s`` replaces ``DAQ_BLOCK_ECU_S`` if given (a dry run's
            0.1 s: its clock waits for the blocks the sweep consumed).

        Returns
        -------
        DaqStream
            Running; stop it with :meth:`DaqStream.stop`.

        Raises
        ------
        SymbolError
            An unknown signal or event name.
        DaqError
            A stream is already running, DAQ or timestamps are unsupported, or setup failed.
        """
        self._link.require_master()
        if self._stream is not None:
            raise DaqError("a DAQ stream is already running; stop it first")
        self._stream = start_stream(self._link, self.config, self.symbols, signals, event, sink,
                                    flush_interval_s=flush_interval_s, block_samples=block_samples,
                                    block_s=self.daq_block_s, on_stopped=self._stream_stopped)
        return self._stream

    def _stream_stopped(self) -> None:
        self._stream = None
