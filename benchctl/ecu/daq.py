"""DAQ streams: samples from pyxcp's listener thread to one consumer, in blocks.

Data path
---------
pyxcp decodes DAQ frames in C++ and calls ``on_daq_list(list, ts0, ts1, values)`` of
the policy (:func:`benchctl.ecu.link.daq_policy_class`) on its listener thread once per
sample. That callback only appends the ECU timestamp
and the raw values to a preallocated buffer (:class:`SampleBuffer`, double-buffered,
one lock). One consumer thread per stream (:class:`DaqStream`) takes the buffer every
``flush_interval_s`` or when ``block_samples`` have arrived, converts it to physical
values, checks the timestamps for gaps and hands a :class:`DaqBlock` to the sink.
This module itself does not import pyxcp.

Time base
---------
``ts1`` is the ECU timestamp in ns, relative to the list's first sample. pyxcp 0.29
already unwraps it across the timestamp counter's wrap (its ``DaqTimeTracker``);
:class:`TimestampUnwrapper` unwraps again, which is a no-op on unwrapped input and
correct on wrapped input, so both behaviours are handled. The stream anchors ``ts1``
to the ECU clock: the first sample's raw timestamp is taken from its frame and
unwrapped against a GET_DAQ_CLOCK read just before DAQ started, so DAQ samples and
the ECU times of calibration writes (:meth:`EcuSession.ecu_time_s`) share one axis.

Lost samples
------------
The cycle time comes from the A2L, GET_DAQ_EVENT_INFO or the median timestamp step.
Losses are counted, not read off single steps: samples received against the ECU time
elapsed, over a window of samples (:class:`~benchctl.ecu.loss.LossCounter`), so an ECU
task's jitter (a 58 ms step, then samples microseconds apart) is no loss and a real one
is counted once the window has followed it. An ODT overload indication is a loss too
(counted by :class:`~benchctl.ecu.daq_policy.FrameWatch`; the stream's total is the
larger of the two counts, so one sample is not counted twice), and so are samples the
host dropped. On XCP on Ethernet the transport's packet counter gives ``lost_packets``.
Losses are reported per block and totalled on the stream; nothing is interpolated.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from benchctl.ecu.conversion import DATA_TYPE_INFO
from benchctl.ecu.loss import DaqGap, LossCounter
from benchctl.ecu.symbols import EcuSymbol, EventInfo
from benchctl.errors import DaqError

if TYPE_CHECKING:
    from benchctl.ecu.daq_policy import FrameWatch

__all__ = ["DaqBlock", "DaqGap", "DaqSink", "DaqStream", "SampleBuffer", "TimestampUnwrapper",
           "estimate_cycle_ns", "unwrap_forward"]

_LOG = logging.getLogger(__name__)

#: Samples needed before the cycle time is estimated from the timestamps.
MIN_SAMPLES_FOR_CYCLE = 5



@dataclass(frozen=True)
class DaqBlock:
    """Consecutive samples of one DAQ stream.

    Attributes
    ----------
    ecu_time_s : numpy.ndarray
        ECU time of each sample in s (float64, unwrapped, ECU clock axis).
    values : mapping name -> numpy.ndarray
        Physical values (float64), one array per signal, same length as ``ecu_time_s``.
    raw : mapping name -> numpy.ndarray
        Raw values in the signal's own data type.
    lost_samples : int
        Samples found lost while this block was taken (a loss is counted up to
        :data:`~benchctl.ecu.loss.LOSS_WINDOW_SAMPLES` samples after it, so possibly in
        an earlier block): real losses only, never jitter.
    gaps : tuple of DaqGap
        Where they were lost (as far as the timestamps tell).
    lost_packets : int
        Packets missing in the transport's counter since the previous block (XCP on
        Ethernet; a lost command answer counts too).
    overloads : int
        ODT overload indications since the previous block.
    """

    ecu_time_s: np.ndarray
    values: Mapping[str, np.ndarray]
    raw: Mapping[str, np.ndarray]
    lost_samples: int = 0
    gaps: tuple[DaqGap, ...] = ()
    lost_packets: int = 0
    overloads: int = 0

    def __len__(self) -> int:
        return int(self.ecu_time_s.shape[0])


DaqSink = Callable[[DaqBlock], None]


# --- pure functions ---------------------------------------------------------------


def unwrap_forward(raw_ns: int, reference_ns: int, wrap_ns: int | None, slack_ns: int | None = None) -> int:
    """The unwrapped time that a wrapping counter value ``raw_ns`` stands for.

    Chooses the value congruent to ``raw_ns`` modulo ``wrap_ns`` that is at least
    ``reference_ns - slack_ns`` (time only moves forward).

    Parameters
    ----------
    raw_ns : int
        Counter value converted to ns, in ``[0, wrap_ns)``.
    reference_ns : int
        An unwrapped time known to be no later than the one wanted (plus slack).
    wrap_ns : int or None
        Counter period in ns; ``None`` for a counter that does not wrap.
    slack_ns : int, optional
        Tolerated lateness of ``raw_ns`` behind ``reference_ns``; ``wrap_ns // 8`` by default.

    Returns
    -------
    int
        Unwrapped time in ns.
    """
    if not wrap_ns:
        return int(raw_ns)
    slack = wrap_ns // 8 if slack_ns is None else slack_ns
    base = int(reference_ns) - slack
    return base + (int(raw_ns) - base) % int(wrap_ns)


class TimestampUnwrapper:
    """Unwrap a stream of timestamps across counter wraps (a no-op on unwrapped input).

    A backward step of more than half the counter period is a wrap; each adds one
    period to everything after it.

    Parameters
    ----------
    wrap_ns : int or None
        Counter period in ns; ``None`` disables unwrapping.
    """

    def __init__(self, wrap_ns: int | None) -> None:
        self.wrap_ns = int(wrap_ns) if wrap_ns else None
        self.wraps = 0
        self._last_input_ns: int | None = None

    def feed(self, timestamps_ns: np.ndarray) -> np.ndarray:
        """Unwrapped copies of ``timestamps_ns`` (int64 ns), continuing the previous call."""
        ts = np.asarray(timestamps_ns, dtype=np.int64)
        if ts.size == 0:
            return ts.copy()
        if self.wrap_ns is None:
            self._last_input_ns = int(ts[-1])
            return ts.copy()
        previous = ts[0] if self._last_input_ns is None else self._last_input_ns
        steps = np.diff(ts, prepend=np.int64(previous))
        wrapped = np.cumsum(steps < -(self.wrap_ns // 2)) + self.wraps
        self.wraps = int(wrapped[-1])
        self._last_input_ns = int(ts[-1])
        return ts + wrapped.astype(np.int64) * np.int64(self.wrap_ns)


def estimate_cycle_ns(timestamps_ns: np.ndarray) -> int | None:
    """The median positive step of ``timestamps_ns``, or ``None`` with fewer than two steps."""
    steps = np.diff(np.asarray(timestamps_ns, dtype=np.int64))
    steps = steps[steps > 0]
    if steps.size < 2:
        return None
    return int(np.median(steps))


# --- listener-thread side -----------------------------------------------------------


class SampleBuffer:
    """Preallocated, double-buffered sample store filled by pyxcp's listener thread.

    Parameters
    ----------
    signal_count : int
        Values per sample.
    capacity : int
        Samples per buffer; further samples before the next :meth:`take` are dropped
        and counted in :attr:`overruns` (they then show up as timestamp gaps).
    block_samples : int
        Wake the consumer when this many samples are waiting.
    """

    def __init__(self, signal_count: int, capacity: int, block_samples: int) -> None:
        self._lock = threading.Lock()
        self._capacity = int(capacity)
        self._block_samples = max(1, min(int(block_samples), self._capacity))
        self._ts = np.zeros(self._capacity, dtype=np.uint64)
        self._values = np.zeros((self._capacity, signal_count), dtype=np.float64)
        self._spare_ts = np.zeros_like(self._ts)
        self._spare_values = np.zeros_like(self._values)
        self._count = 0
        self.ready = threading.Event()
        self.overruns = 0
        self.received = 0
        self.last_append_monotonic_s: float | None = None

    def append(self, timestamp_ns: int, values: Sequence[float]) -> None:
        """Store one sample (listener thread; keep it cheap)."""
        with self._lock:
            index = self._count
            if index < self._capacity:
                self._ts[index] = timestamp_ns
                self._values[index] = values
                self._count = index + 1
            else:
                self.overruns += 1
            self.received += 1
            self.last_append_monotonic_s = time.monotonic()
        if index + 1 == self._block_samples:
            self.ready.set()

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """Everything stored since the last call, as ``(timestamps_ns, values)`` copies."""
        with self._lock:
            count = self._count
            ts, values = self._ts, self._values
            self._ts, self._values = self._spare_ts, self._spare_values
            self._spare_ts, self._spare_values = ts, values
            self._count = 0
            self.ready.clear()
        return ts[:count].copy(), values[:count].copy()


# --- consumer side -----------------------------------------------------------------


@dataclass
class _StreamClock:
    """How raw ``ts1`` values become ECU-clock times (filled in by the session)."""

    wrap_ns: int | None
    reference_ns: int | None = None  # unwrapped ECU time read just before DAQ started
    anchor_raw_ns: int | None = None  # raw timestamp of the first sample, from its frame
    anchor_ns: int | None = None


class DaqStream:
    """One running DAQ list, delivering :class:`DaqBlock` objects to a sink.

    Created by :meth:`benchctl.ecu.session.EcuSession.start_daq`; stop it with
    :meth:`stop` (idempotent, also from the context manager).

    Parameters
    ----------
    symbols : sequence of EcuSymbol
        The signals, in the order of the buffer's value columns.
    event : EventInfo
        The event the list runs on (its ``cycle_s`` may be None: then it is estimated).
    sink : callable
        Receives each :class:`DaqBlock`, on the consumer thread.
    buffer : SampleBuffer
        Filled by pyxcp's listener thread.
    wrap_ns : int or None
        Period of the DAQ timestamp counter in ns.
    flush_interval_s : float
        Longest wait before waiting samples are handed over.
    stop_daq : callable
        Stops DAQ on the ECU (called once by :meth:`stop`).
    on_time : callable, optional
        Told the ECU time (ns) of the latest sample after each block.
    watch : FrameWatch, optional
        Packet-level counts (lost packets, overloads) of the stream's policy.

    Attributes
    ----------
    signals : tuple of str
    event : EventInfo
    cycle_s : float or None
        The event's cycle time (known or estimated).
    error : Exception or None
        The first exception the sink raised (re-raised by :meth:`stop` as DaqError).
    """

    def __init__(
        self,
        symbols: Sequence[EcuSymbol],
        event: EventInfo,
        sink: DaqSink,
        buffer: SampleBuffer,
        *,
        wrap_ns: int | None,
        flush_interval_s: float,
        stop_daq: Callable[[], None],
        on_time: Callable[[int], None] | None = None,
        watch: FrameWatch | None = None,
    ) -> None:
        self.signals: tuple[str, ...] = tuple(s.name for s in symbols)
        self.event = event
        self.cycle_s: float | None = event.cycle_s
        self._symbols = tuple(symbols)
        self._sink = sink
        self._buffer = buffer
        self._flush_interval_s = float(flush_interval_s)
        self._stop_daq = stop_daq
        self._on_time = on_time
        self.clock = _StreamClock(wrap_ns)
        self._unwrapper = TimestampUnwrapper(wrap_ns)
        self._cycle_ns: int | None = round(event.cycle_s * 1e9) if event.cycle_s else None
        self._previous_ns: int | None = None
        self._watch = watch
        self._loss: LossCounter | None = None
        self._seen_packets = (0, 0)  # (lost packets, overloads) already reported
        self._lost_packets = 0
        self._overloads = 0
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._samples = 0
        self._lost_samples = 0
        self._gaps: list[DaqGap] = []
        self._stats_lock = threading.Lock()
        self._stopping = threading.Event()
        self._stopped = False
        self._stop_lock = threading.Lock()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"benchctl-daq-{event.name}", daemon=True)

    # -- public ----------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """Whether the stream still delivers."""
        return not self._stopped and self._thread.is_alive()

    @property
    def lost_samples(self) -> int:
        """Samples lost so far (all blocks delivered)."""
        with self._stats_lock:
            return self._lost_samples

    @property
    def samples(self) -> int:
        """Samples delivered so far."""
        with self._stats_lock:
            return self._samples

    @property
    def gaps(self) -> list[DaqGap]:
        """Every gap so far, in order (a copy)."""
        with self._stats_lock:
            return list(self._gaps)

    @property
    def lost_packets(self) -> int:
        """Packets missing in the transport's counter so far (XCP on Ethernet)."""
        with self._stats_lock:
            return self._lost_packets

    @property
    def overloads(self) -> int:
        """ODT overload indications so far."""
        with self._stats_lock:
            return self._overloads

    @property
    def host_overruns(self) -> int:
        """Samples dropped on the host because the consumer fell behind."""
        return self._buffer.overruns

    def last_sample_age_s(self) -> float | None:
        """Host seconds since the last sample arrived; ``None`` before the first one."""
        last = self._buffer.last_append_monotonic_s
        return None if last is None else time.monotonic() - last

    def stop(self, *, send_stop: bool = True) -> None:
        """Stop DAQ on the ECU, deliver the last block and join the consumer. Idempotent.

        Parameters
        ----------
        send_stop : bool
            Tell the ECU; ``False`` ends the stream on the host only (the link is down).

        Raises
        ------
        DaqError
            The sink raised (the first such error, chained), or stopping DAQ failed.
        """
        with self._stop_lock:
            if self._stopped:
                return
            self._stopped = True
        try:
            if send_stop:
                self._stop_daq()
        finally:
            self._stopping.set()
            self._buffer.ready.set()
            if self._thread.is_alive() and threading.current_thread() is not self._thread:
                self._thread.join()
        if self.error is not None:
            raise DaqError(f"DAQ sink failed: {self.error}") from self.error

    def __enter__(self) -> DaqStream:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- session side ----------------------------------------------------------------
    def start_consumer(self) -> None:
        """Start the consumer thread (the session does this before DAQ starts)."""
        self._thread.start()

    def anchor(self, raw_first_ns: int) -> None:
        """Record the first sample's raw ECU timestamp (listener thread, once)."""
        if self.clock.anchor_raw_ns is None:
            self.clock.anchor_raw_ns = int(raw_first_ns)

    # -- consumer thread ---------------------------------------------------------------
    def _run(self) -> None:
        while True:
            self._buffer.ready.wait(self._flush_interval_s)
            final = self._stopping.is_set()
            timestamps_ns, values = self._buffer.take()
            try:
                self._process(timestamps_ns, values, final)
            except Exception as exc:  # noqa: BLE001 - the thread's edge: keep the first error for stop()
                if self.error is None:
                    self.error = exc
                    _LOG.error("DAQ stream %s: %s", self.event.name, exc)
            if final:
                return

    def _anchor_ns(self) -> int:
        clock = self.clock
        if clock.anchor_ns is None:
            if clock.anchor_raw_ns is None or clock.reference_ns is None:
                # no anchor: the ECU time read just before DAQ started is the best guess
                clock.anchor_ns = clock.reference_ns or 0
                _LOG.warning("DAQ stream %s: first sample's ECU timestamp not seen; "
                             "time axis anchored at the DAQ start", self.event.name)
            else:
                clock.anchor_ns = unwrap_forward(clock.anchor_raw_ns, clock.reference_ns, clock.wrap_ns)
        return clock.anchor_ns

    def _process(self, timestamps_ns: np.ndarray, values: np.ndarray, final: bool) -> None:
        if timestamps_ns.size:
            self._pending.append((timestamps_ns, values))
        if not self._pending:
            return
        count = sum(p[0].size for p in self._pending)
        if self._cycle_ns is None and count < MIN_SAMPLES_FOR_CYCLE and not final:
            return  # wait for enough samples to know the cycle time
        ts_parts, value_parts = zip(*self._pending)
        self._pending = []
        raw_ts = np.concatenate(ts_parts).astype(np.int64)
        matrix = np.concatenate(value_parts)
        times_ns = self._unwrapper.feed(raw_ts) + np.int64(self._anchor_ns())
        if self._cycle_ns is None:
            self._cycle_ns = estimate_cycle_ns(times_ns)
            if self._cycle_ns is not None:
                self.cycle_s = self._cycle_ns / 1e9
        if self._loss is None and self._cycle_ns:
            self._loss = LossCounter(self._cycle_ns)
        gaps = self._loss.feed(times_ns, final) if self._loss is not None else []
        self._previous_ns = int(times_ns[-1])
        packets, overloads = self._watch.snapshot() if self._watch is not None else (0, 0)
        new_packets, new_overloads = packets - self._seen_packets[0], overloads - self._seen_packets[1]
        self._seen_packets = (packets, overloads)
        counted = self._loss.lost_samples if self._loss is not None else 0
        with self._stats_lock:
            total = max(counted, overloads)  # an overload and its missing timestamp are one loss
            block = self._block(times_ns, matrix, gaps, total - self._lost_samples, new_packets, new_overloads)
            self._samples += len(block)
            self._lost_samples = total
            self._lost_packets = packets
            self._overloads = overloads
            self._gaps.extend(gaps)
        if self._on_time is not None:
            self._on_time(self._previous_ns)
        self._sink(block)

    def _block(self, times_ns: np.ndarray, matrix: np.ndarray, gaps: list[DaqGap], lost_samples: int,
               lost_packets: int, overloads: int) -> DaqBlock:
        raw: dict[str, np.ndarray] = {}
        physical: dict[str, np.ndarray] = {}
        for column, symbol in enumerate(self._symbols):
            values = matrix[:, column]
            info = DATA_TYPE_INFO[symbol.dtype]
            raw[symbol.name] = values.astype(info.numpy_dtype)
            if info.is_float and symbol.conversion.kind == "IDENTICAL":
                physical[symbol.name] = values
            else:
                physical[symbol.name] = np.asarray(symbol.conversion.to_physical(values), dtype=np.float64)
        return DaqBlock(
            ecu_time_s=times_ns.astype(np.float64) / 1e9,
            values=MappingProxyType(physical),
            raw=MappingProxyType(raw),
            lost_samples=lost_samples,
            gaps=tuple(gaps),
            lost_packets=lost_packets,
            overloads=overloads,
        )
