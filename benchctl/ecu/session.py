"""The ECU session: verified, restorable calibration writes by name, and DAQ streams.

:class:`EcuSession` connects through :class:`~benchctl.ecu.link.XcpLink` (pyxcp),
unlocks by seed & key, resolves names (A2L or table), reads and writes in physical
units, keeps the original of everything it writes so that :meth:`EcuSession.restore`
can put it back, and starts DAQ streams (:mod:`benchctl.ecu.daq`).

Every write is checked before anything is sent (kind, read-only, the A2L's limits,
the plan's limits, the data type's range) and verified after by reading it back.

Threading: call the session from one thread (the sweep's). pyxcp's listener thread
delivers DAQ; pyxcp keeps its application and error handler process-wide, so there is
one session per process at a time.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import can

from benchctl.ecu import pyxcp_config
from benchctl.ecu.config import EcuConfig
from benchctl.ecu.conversion import EncodedValue, RawValue, ValueCodec
from benchctl.ecu.daq import DaqSink, DaqStream, SampleBuffer
from benchctl.ecu.link import (
    CalibrationRejectedError,
    EcuInfo,
    EcuLockedError,
    XcpErrorResponse,
    XcpLink,
    daq_policy_class,
    first_frame_reader,
)
from benchctl.ecu.seedkey import load_seed_key
from benchctl.ecu.symbols import EcuSymbol, EventInfo, Limits, SymbolTable, build_symbol_table
from benchctl.errors import CalibrationError, DaqError, EcuError, LimitError, SafeStateError

__all__ = [
    "CalibrationRejectedError",
    "DaqStream",
    "EcuInfo",
    "EcuLockedError",
    "EcuSession",
    "WriteRecord",
    "XcpErrorResponse",
]

_LOG = logging.getLogger(__name__)

#: Host-side DAQ buffer: this many seconds of samples at the event's rate (at least).
DAQ_BUFFER_S = 2.0

#: ... and at least this many samples (a dry run at 40x fills 2 s of ECU time in 50 ms
#: of wall time; this holds 4 s of wall time of 10 ms samples there).
DAQ_BUFFER_MIN_SAMPLES = 16384

#: A DAQ block holds at most this much ECU time by default: the sweep sees a sample
#: within it, and at a dry run's speed within a few ms of wall time.
DAQ_BLOCK_ECU_S = 0.5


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

    Notes
    -----
    Use as a context manager or call :meth:`open` / :meth:`close`. :meth:`close` does
    not restore calibrations; the sweep, which owns the safe state, calls :meth:`restore`.
    """

    def __init__(self, config: EcuConfig, *, bus: can.BusABC | None = None,
                 on_write: Callable[[WriteRecord], None] | None = None,
                 symbols: SymbolTable | None = None) -> None:
        self.config = config
        self.symbols = symbols if symbols is not None else build_symbol_table(config)
        seed_key = load_seed_key(config.seed_key) if config.seed_key else None
        self._link = XcpLink(config, bus=bus, seed_key=seed_key)
        self._on_write = on_write
        self._originals: dict[str, EncodedValue] = {}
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
        back = self._link.upload(symbol.address, symbol.extension, symbol.size_bytes)
        record = WriteRecord(symbol.name, encoded.physical, encoded.raw_value, encoded.raw_bytes,
                             back == encoded.raw_bytes, self.ecu_time_s(), requested, restore)
        if self._on_write is not None:
            self._on_write(record)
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
            runs it many times faster than the host's ``flush_interval_s``).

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
        link = self._link
        link.require_master()
        if self._stream is not None:
            raise DaqError("a DAQ stream is already running; stop it first")
        if not link.info.supports_daq:
            raise DaqError("the ECU does not support DAQ")
        symbols = self._daq_symbols(signals)
        info = self.symbols.event(event)
        if info.cycle_s is None:
            info = replace(info, cycle_s=link.event_cycle_s(info.channel))
        daq_stim = pyxcp_config.import_preserving_hooks("pyxcp.daq_stim")
        daq_list = daq_stim.DaqList("benchctl", info.channel, False, True,
                                    [(s.name, s.address, s.extension, s.dtype) for s in symbols])
        rate_hz = 1.0 / info.cycle_s if info.cycle_s else 1000.0
        if block_samples is None:
            block_samples = max(1, round(DAQ_BLOCK_ECU_S * rate_hz))
        capacity = max(DAQ_BUFFER_MIN_SAMPLES, 8 * block_samples, int(DAQ_BUFFER_S * rate_hz))
        buffer = SampleBuffer(len(symbols), capacity, block_samples)
        policy = daq_policy_class(daq_stim.DaqOnlinePolicy)([daq_list], buffer)
        previous = link.swap_policy(policy)
        try:
            link.program_daq(policy, policy.setup, "DAQ setup")
            if not policy.supports_timestampes:
                raise DaqError("the ECU's DAQ has no timestamps; benchctl needs ECU time")
            stream = self._make_stream(policy, daq_list, symbols, info, sink, buffer, previous, flush_interval_s)
            stream.clock.reference_ns = link.ecu_time_ns()
            stream.start_consumer()
            self._stream = stream
            link.program_daq(policy, policy.start, "START_STOP_SYNCH start")
        except BaseException:
            if self._stream is None:
                link.swap_policy(previous)
            else:
                try:
                    self._stream.stop()
                except EcuError as exc:
                    _LOG.warning("stopping DAQ after a failed start: %s", exc)
            raise
        return stream

    def _daq_symbols(self, signals: Sequence[str]) -> list[EcuSymbol]:
        if not signals:
            raise DaqError("no signals to measure")
        if len(set(signals)) != len(signals):
            raise DaqError(f"signals listed twice: {sorted(n for n in set(signals) if list(signals).count(n) > 1)}")
        symbols = [self.symbols.resolve(name) for name in signals]
        order = self._link.info.byte_order
        for symbol in symbols:
            if symbol.byte_order not in (None, order):
                raise DaqError(f"{symbol.name}: byte order {symbol.byte_order} differs from the ECU's "
                               f"({order}); DAQ decodes in the ECU's")
        return symbols

    def _make_stream(self, policy: Any, daq_list: Any, symbols: list[EcuSymbol], info: EventInfo, sink: DaqSink,
                     buffer: SampleBuffer, previous: Any, flush_interval_s: float) -> DaqStream:
        by_name = {s.name: s for s in symbols}
        columns = [by_name[header[0]] for header in daq_list.headers]  # pyxcp's value order
        wrap_ns = round(2 ** (8 * policy.ts_size) * policy.ts_scale_factor) if policy.ts_size else None

        def stop_daq() -> None:
            try:
                if self._link.master is not None:
                    self._link.program_daq(policy, policy.stop, "START_STOP_SYNCH stop")
            finally:
                if self._link.master is not None:
                    self._link.swap_policy(previous)
                self._stream = None

        stream = DaqStream(columns, info, sink, buffer, wrap_ns=wrap_ns, flush_interval_s=flush_interval_s,
                           stop_daq=stop_daq, on_time=self._link.observe_ecu_ns)
        policy.first_frame = first_frame_reader(policy, stream, self._link.info.byte_order)
        return stream
