"""Starting a DAQ stream: the pyxcp DAQ list, its policy, and the :class:`DaqStream`.

Used by :meth:`benchctl.ecu.session.EcuSession.start_daq`; the DAQ setup and start are
each one unit under the XCP error matrix (:meth:`XcpLink.program_daq`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from benchctl.ecu import pyxcp_config
from benchctl.ecu.config import EcuConfig, EthTransport
from benchctl.ecu.daq import DaqSink, DaqStream, SampleBuffer
from benchctl.ecu.daq_policy import FrameWatch, daq_policy_class, first_frame_reader, watch_overload_events
from benchctl.ecu.link import XcpLink
from benchctl.ecu.symbols import EcuSymbol, EventInfo, SymbolTable
from benchctl.errors import DaqError, EcuError

_LOG = logging.getLogger(__name__)

#: Host-side DAQ buffer: this many seconds of samples at the event's rate (at least).
DAQ_BUFFER_S = 2.0

#: ... and at least this many samples (a dry run at 40x fills 2 s of ECU time in 50 ms
#: of wall time; this holds 4 s of wall time of 10 ms samples there).
DAQ_BUFFER_MIN_SAMPLES = 16384

#: A DAQ block holds at most this much ECU time by default: the sweep sees a sample
#: within it, and at a dry run's speed within a few ms of wall time.
DAQ_BLOCK_ECU_S = 0.5


def start_stream(link: XcpLink, config: EcuConfig, table: SymbolTable, signals: Sequence[str],
                 event: int | str, sink: DaqSink, *, flush_interval_s: float, block_samples: int | None,
                 on_stopped: Callable[[], None], block_s: float | None = None) -> DaqStream:
    """Set up and start one DAQ list with timestamps; see :meth:`EcuSession.start_daq`.

    ``block_s`` (default :data:`DAQ_BLOCK_ECU_S`) sets ``block_samples`` when that is None.
    ``on_stopped`` is called once the stream has been stopped (on the ECU and the host).
    """
    info_ecu = link.info
    if info_ecu is None:
        raise EcuError("the ECU session is not open")
    if not info_ecu.supports_daq:
        raise DaqError("the ECU does not support DAQ")
    symbols = _daq_symbols(table, signals, info_ecu.byte_order)
    info = table.event(event)
    if info.cycle_s is None:
        info = replace(info, cycle_s=link.event_cycle_s(info.channel))
    daq_stim = pyxcp_config.import_preserving_hooks("pyxcp.daq_stim")
    daq_list = daq_stim.DaqList("benchctl", info.channel, False, True,
                                [(s.name, s.address, s.extension, s.dtype) for s in symbols])
    rate_hz = 1.0 / info.cycle_s if info.cycle_s else 1000.0
    if block_samples is None:
        block_samples = max(1, round((DAQ_BLOCK_ECU_S if block_s is None else block_s) * rate_hz))
    capacity = max(DAQ_BUFFER_MIN_SAMPLES, 8 * block_samples, int(DAQ_BUFFER_S * rate_hz))
    buffer = SampleBuffer(len(symbols), capacity, block_samples)
    watch = FrameWatch()
    policy = daq_policy_class(daq_stim.DaqOnlinePolicy)(
        [daq_list], buffer, watch, isinstance(config.transport, EthTransport))
    previous = link.swap_policy(policy)
    unwatch = watch_overload_events(link.require_master().transport, watch)
    stream: DaqStream | None = None
    try:
        link.program_daq(policy, policy.setup, "DAQ setup")
        policy.read_properties()
        if not policy.supports_timestampes:
            raise DaqError("the ECU's DAQ has no timestamps; benchctl needs ECU time")
        stream = _make_stream(link, policy, daq_list, symbols, info, sink, buffer, previous, flush_interval_s,
                              watch, _both(unwatch, on_stopped))
        stream.clock.reference_ns = link.ecu_time_ns()
        stream.start_consumer()
        link.program_daq(policy, policy.start, "START_STOP_SYNCH start")
    except BaseException:
        if stream is None:
            unwatch()
            link.swap_policy(previous)
        else:
            try:
                stream.stop()
            except EcuError as exc:
                _LOG.warning("stopping DAQ after a failed start: %s", exc)
        raise
    return stream


def _both(first: Callable[[], None], second: Callable[[], None]) -> Callable[[], None]:
    def call() -> None:
        try:
            first()
        finally:
            second()

    return call


def _daq_symbols(table: SymbolTable, signals: Sequence[str], order: str) -> list[EcuSymbol]:
    if not signals:
        raise DaqError("no signals to measure")
    if len(set(signals)) != len(signals):
        raise DaqError(f"signals listed twice: {sorted(n for n in set(signals) if list(signals).count(n) > 1)}")
    symbols = [table.resolve(name) for name in signals]
    for symbol in symbols:
        if symbol.byte_order not in (None, order):
            raise DaqError(f"{symbol.name}: byte order {symbol.byte_order} differs from the ECU's "
                           f"({order}); DAQ decodes in the ECU's")
    return symbols


def _make_stream(link: XcpLink, policy: Any, daq_list: Any, symbols: list[EcuSymbol], info: EventInfo,
                 sink: DaqSink, buffer: SampleBuffer, previous: Any, flush_interval_s: float, watch: FrameWatch,
                 on_stopped: Callable[[], None]) -> DaqStream:
    by_name = {s.name: s for s in symbols}
    columns = [by_name[header[0]] for header in daq_list.headers]  # pyxcp's value order
    wrap_ns = round(2 ** (8 * policy.ts_size) * policy.ts_scale_factor) if policy.ts_size else None

    def stop_daq() -> None:
        try:
            if link.master is not None:
                link.program_daq(policy, policy.stop, "START_STOP_SYNCH stop")
        finally:
            if link.master is not None:
                link.swap_policy(previous)
            on_stopped()

    stream = DaqStream(columns, info, sink, buffer, wrap_ns=wrap_ns, flush_interval_s=flush_interval_s,
                       stop_daq=stop_daq, on_time=link.observe_ecu_ns, watch=watch)
    assert link.info is not None
    policy.first_frame = first_frame_reader(policy, stream, link.info.byte_order)
    return stream
