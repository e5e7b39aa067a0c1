"""Run the simulated ECU and its XCP slave in a thread: a bench for dry runs and tests.

The slave speaks XCP on CAN (a python-can bus) or on any other
:class:`~sim.xcp.transport.SlaveTransport` given (XCP on Ethernet:
:class:`~sim.xcp.eth_transport.EthSlaveTransport`). The ``faults:`` of the
configuration are applied between the slave and the transport
(:mod:`sim.fault_injector`), whatever the transport.

One runner thread owns the ECU. Each base tick (1 ms simulated) it

1. drains the command frames waiting on the bus and answers them (so a calibration
   write lands between two ticks, i.e. at a task boundary),
2. calls ``ecu.step()``,
3. samples the DAQ lists bound to the event channels that fired and sends their frames.

Simulated time is paced by :mod:`sim.lockstep`. Free-running (the default), against the
wall clock with ``speed`` (simulated seconds per wall second): the runner computes how
many ticks are due since the start and runs them in a burst, so it catches up when late
instead of drifting; ``speed=float("inf")`` (or 0) runs as fast as the CPU allows. In
lockstep (``lockstep=LockstepGate(...)``, what a dry run uses) the clock runs at most
``lead_s`` ahead of the DAQ the master consumed, as fast as ``speed`` allows, and at real
time beyond. Between bursts the runner waits on the bus (at least 1 ms, so at high speed
the ticks of one wall millisecond run together), and a command that arrives meanwhile
is answered at once.

Example
-------
>>> with SimulatedBench(channel="demo", speed=20.0) as bench:   # doctest: +SKIP
...     bench.write_a2l("demo.a2l")
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import can

from sim.a2l import write_a2l
from sim.config import SimConfig
from sim.ecu import FAST_CHANNEL, SimulatedEcu
from sim.fault_injector import FaultInjector, FaultRecord, Outgoing
from sim.faults import Reset
from sim.lockstep import FreeRunningPacer, LockstepGate, LockstepPacer, Pacer
from sim.xcp.can_transport import CLASSIC_CAN, CanFrameFormat, CanIds, CanSlaveTransport
from sim.xcp.eth_transport import EthSlaveTransport
from sim.xcp.options import SlaveOptions
from sim.xcp.slave import XcpSlave
from sim.xcp.transport import SlaveTransport

if TYPE_CHECKING:
    from sim.truth import Truth

_LOG = logging.getLogger(__name__)

MAX_WAIT_S = 0.005  # longest idle wait on the bus between ticks (keeps stop() responsive)
MIN_WAIT_S = 0.001  # shortest idle wait: at high speed, ticks run in bursts of >= 1 ms wall (saves CPU)
MAX_BURST_TICKS = 1000  # ticks run before the pacing is re-evaluated
SERVE_EVERY_TICK_BELOW_SPEED = 10.0  # faster: drain commands once per loop task (see _tick)


@dataclass(frozen=True)
class BenchStatus:
    """A snapshot of the runner.

    Attributes
    ----------
    running : bool
        The runner thread is alive.
    sim_time_s : float
        Simulated time since power-on.
    ticks : int
        Base ticks run since ``start()``.
    lag_s : float
        How far simulated time is behind its wall-clock target, in simulated seconds
        (0 when on time or when running as fast as possible).
    frames_received, frames_sent, send_errors : int
        CAN frame counters of the slave.
    daq_running : bool
        A DAQ list is running.
    error : str or None
        Why the runner stopped, if it died.
    faults : tuple of FaultRecord
        The configured faults that fired, in order.
    daq_packets_lost : int
        DAQ packets lost by ``daq_loss`` or a silence.
    daq_packets_sent : int
        DAQ packets handed to the transport since ``start()`` (the lost ones not included).
    """

    running: bool
    sim_time_s: float
    ticks: int
    lag_s: float
    frames_received: int
    frames_sent: int
    send_errors: int
    daq_running: bool
    error: str | None
    faults: tuple[FaultRecord, ...] = ()
    daq_packets_lost: int = 0
    daq_packets_sent: int = 0


class SimulatedBench:
    """The simulated ECU with its XCP-on-CAN slave, run by one thread.

    Parameters
    ----------
    config : SimConfig or None
        Simulator configuration; None for :meth:`SimConfig.default`.
    channel : str
        python-can channel (for ``virtual``: any name; buses on the same name share traffic).
    interface : str
        python-can interface used when ``bus`` is None.
    bus : can.BusABC or None
        A bus to use instead of creating one (not shut down by :meth:`stop`).
    speed : float
        Simulated seconds per wall second; ``inf`` or 0 for as fast as possible.
    can_id_master, can_id_slave : int
        CAN ids of master -> slave and slave -> master frames.
    extended_id : bool
        29-bit CAN ids.
    seed_key_required : bool or None
        Lock CAL/PAG and DAQ until unlocked by seed & key; None takes ``config.seed_key``.
    clock_offset_us : int
        Test hook: offset added to the ECU clock in DAQ timestamps and GET_DAQ_CLOCK
        (e.g. ``2**32 - 5_000_000`` to see the 4-byte timestamp wrap after 5 s).
    transport : SlaveTransport or None
        Serve XCP on this transport (e.g. an :class:`EthSlaveTransport`) instead of
        CAN; ``channel``, ``interface``, ``bus`` and the CAN ids are then unused. Not
        closed by :meth:`stop`.
    frame_format : CanFrameFormat
        Classic CAN (default: MAX_CTO = MAX_DTO = 8) or CAN FD
        (``CanFrameFormat.can_fd()``: MAX_CTO = MAX_DTO = ``max_dlc``, 64 by default,
        frames padded to the discrete FD lengths, bit-rate switch).
    lockstep : LockstepGate or None
        Pace the clock in lockstep with the DAQ the master consumed
        (:class:`~sim.lockstep.LockstepPacer`): at most ``lockstep.lead_s`` ahead of it
        as fast as allowed (``speed`` is then an upper bound, ``inf`` for none), beyond
        that at real time. None: free-running at ``speed``.

    Raises
    ------
    ValueError
        If ``speed`` is negative or NaN, or a CAN id is out of range.
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        channel: str = "",
        interface: str = "virtual",
        bus: can.BusABC | None = None,
        speed: float = 20.0,
        can_id_master: int = 0x7E0,
        can_id_slave: int = 0x7E1,
        extended_id: bool = False,
        seed_key_required: bool | None = None,
        clock_offset_us: int = 0,
        transport: SlaveTransport | None = None,
        frame_format: CanFrameFormat = CLASSIC_CAN,
        lockstep: LockstepGate | None = None,
    ) -> None:
        if math.isnan(speed) or speed < 0:
            raise ValueError(f"speed must be > 0 (or 0/inf for as fast as possible), not {speed}")
        self.config = config or SimConfig.default()
        self.channel = channel
        self.interface = interface
        self.speed = math.inf if speed == 0 else float(speed)
        self.lockstep = lockstep
        self.ids = CanIds(master=can_id_master, slave=can_id_slave, extended=extended_id)
        self.ecu = SimulatedEcu(self.config)
        locked = self.config.seed_key if seed_key_required is None else seed_key_required
        self.frame_format = frame_format
        packet_bytes = frame_format.max_dlc
        self.slave = XcpSlave(
            self.ecu,
            SlaveOptions(seed_key_required=bool(locked), rng_seed=self.config.seed, clock_offset_us=clock_offset_us),
            max_cto=packet_bytes, max_dto=packet_bytes,
        )
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self._given_transport = transport
        self._transport: SlaveTransport | None = None
        self.faults = FaultInjector(
            self.config.faults,
            event_period_ticks={e.channel: max(1, round(e.period_s / self.ecu.base_tick_s)) for e in self.ecu.events},
            tick_us=round(self.ecu.base_tick_s * 1e6),
        )
        memory = self.ecu.memory
        self._boot_calibration = [
            (s.address, memory.read(s.address, s.size)) for s in memory.symbols if s.kind == "calibration"
        ]
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._pause_event = threading.Event()
        self._lock = threading.Lock()  # held by the runner while it touches the ECU
        self._truth_lock = threading.Lock()
        self._shadow_ecu: SimulatedEcu | None = None  # computes truth() off the runner thread
        self._ticks = 0
        self._daq_packets_sent = 0
        self._ticks_per_task = self.config.ticks_per_task
        self._serve_every_tick = self.speed < SERVE_EVERY_TICK_BELOW_SPEED
        self._lag_s = 0.0
        self._error: str | None = None

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        """Open the bus (unless given) and start the runner thread.

        Raises
        ------
        RuntimeError
            If already started.
        can.CanError
            If the bus cannot be opened.
        """
        if self._thread is not None:
            raise RuntimeError("SimulatedBench already started")
        if self._given_transport is not None:
            self._transport = self._given_transport
        else:
            bus = self._given_bus
            if bus is None:
                bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False,
                              fd=self.frame_format.fd)
            self._bus = bus
            self._transport = CanSlaveTransport(bus, self.ids, frame_format=self.frame_format)
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name=f"sim-bench-{self.channel or 'eth'}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the runner, join it and shut down the bus it created. Idempotent."""
        self._stop_event.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()
        if self._bus is not None and self._given_bus is None:
            self._bus.shutdown()
        self._bus = None

    def pause(self) -> None:
        """Hold the simulated clock: no ticks (commands are still answered) until :meth:`resume`."""
        self._pause_event.set()
        with self._lock:  # returns once the runner is between two ticks
            pass

    def resume(self) -> None:
        """Let the clock run again, paced from now (no burst to catch up the pause)."""
        self._pause_event.clear()

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The clock held for the ``with`` block (e.g. while a truth is computed)."""
        self.pause()
        try:
            yield
        finally:
            self.resume()

    def __enter__(self) -> SimulatedBench:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- queries ----------------------------------------------------------------------
    def write_a2l(self, path: str | Path) -> Path:
        """Write the A2L describing this ECU (memory map, events, CAN ids, CAN FD).

        Returns
        -------
        pathlib.Path
            The file written.
        """
        transport = self._given_transport
        if isinstance(transport, EthSlaveTransport):
            return write_a2l(self.ecu, path, eth=transport.endpoint,
                             max_cto=self.slave.max_cto, max_dto=self.slave.max_dto)
        return write_a2l(self.ecu, path, can_ids=self.ids, frame_format=self.frame_format,
                         max_cto=self.slave.max_cto, max_dto=self.slave.max_dto)

    def truth(self) -> Truth:
        """Exact frequency response and margins for the current calibration (thread-safe).

        The calibration is copied under the runner's lock (between two ticks); the
        computation then runs on a private copy of the ECU in the caller's thread, so
        it does not stall the simulated clock.
        """
        with self._lock:
            calibration = self.ecu.calibration_values()
        with self._truth_lock:
            if self._shadow_ecu is None:
                self._shadow_ecu = SimulatedEcu(self.config)
            for name, value in calibration.items():
                self._shadow_ecu.memory.set(name, value)
            return self._shadow_ecu.truth()

    def calibration(self) -> dict[str, float]:
        """The calibration values the ECU's tasks use now, by name (thread-safe)."""
        with self._lock:
            return self.ecu.calibration_values()

    def truth_df(self, amplitude: float, omegas: Sequence[float]) -> Truth:
        """Describing-function truth of the current calibration at oscillator ``amplitude``.

        The noise-free nonlinear plant driven at each of ``omegas`` (and at the -180 deg
        and 0 dB crossings between them) until periodic, its fundamental response taken:
        see :func:`sim.describing_function.describing_function_truth`. Thread-safe; runs
        in the caller's thread (``sim.truth_service.TruthService`` runs it ahead).
        """
        from sim.describing_function import describing_function_truth

        calibration = self.calibration()
        return describing_function_truth(self.config, calibration, amplitude, omegas, linear=self.truth())

    def status(self) -> BenchStatus:
        """A snapshot of the runner's state (thread-safe)."""
        with self._lock:
            counters = self._transport.counters if self._transport else None
            return BenchStatus(
                running=self._thread is not None and self._thread.is_alive(),
                sim_time_s=self.ecu.time_s,
                ticks=self._ticks,
                lag_s=self._lag_s,
                frames_received=counters.received if counters else 0,
                frames_sent=counters.sent if counters else 0,
                send_errors=counters.send_errors if counters else 0,
                daq_running=self.slave.daq_running,
                error=self._error,
                faults=tuple(self.faults.records),
                daq_packets_lost=self.faults.daq_packets_lost,
                daq_packets_sent=self._daq_packets_sent,
            )

    # -- the runner -------------------------------------------------------------------
    def _serve(self, transport: SlaveTransport, timeout_s: float = 0.0) -> None:
        """Answer every command waiting (waiting up to ``timeout_s`` for the first)."""
        faults = self.faults
        if faults.active:
            with self._lock:
                due = faults.due_answers(self.ecu.time_s)
            self._send(transport, due)
        request = transport.receive(timeout_s)
        while request is not None:
            with self._lock:
                if faults.active:
                    outgoing = faults.command(
                        request, self.slave.handle, connected=self.slave.connected, now_s=self.ecu.time_s
                    )
                else:
                    outgoing = Outgoing(send=self.slave.handle(request))
            self._send(transport, outgoing)
            request = transport.receive(0.0)

    @staticmethod
    def _send(transport: SlaveTransport, outgoing: Outgoing) -> None:
        if outgoing.lost:
            lose = getattr(transport, "lose", None)
            if lose is not None:
                lose(outgoing.lost)
        if outgoing.send:
            transport.send_all(outgoing.send)

    def _tick(self, transport: SlaveTransport) -> None:
        # Calibrations are read by the loop task only, so draining the commands before each
        # loop task is the same as before each tick for them; at high speed it saves a bus
        # poll per tick (a fifth of the runner's time). Commands are also answered between
        # bursts, at least every millisecond of wall time.
        if self._serve_every_tick or (self.ecu.tick + 1) % self._ticks_per_task == 0:
            self._serve(transport)
        faults = self.faults
        with self._lock:
            if self._pause_event.is_set():  # checked under the lock: no tick once pause() returned
                return
            fired = self.ecu.step()
            if not faults.active:
                frames = Outgoing(send=self.slave.sample(fired) if fired and self.slave.daq_running else [])
            else:
                faults.silent(self.ecu.time_s)  # records a silence beginning or ending on time
                reset = faults.reset_due(self.ecu.time_s)
                if reset is not None:
                    self._reset_ecu(transport, reset)
                frames = faults.sample(
                    fired, self._sample_channel, tick=self.ecu.tick,
                    timestamp_us=self.ecu.timestamp_us + self.slave.clock_offset_us, now_s=self.ecu.time_s,
                    daq_running=self.slave.connected and self.slave.daq_running,
                )  # fmt: skip
            self._ticks += 1
            self._daq_packets_sent += len(frames.send)
        self._send(transport, frames)

    def _burst(self, transport: SlaveTransport, count: int) -> None:
        """Run up to ``count`` ticks; fewer if stopped or paused meanwhile.

        Without faults and at a speed that serves commands once per loop task, the ticks
        run inline (what :meth:`_tick` does for that case, without its per-tick checks),
        and the 1 ms ticks up to the next loop task run in one call
        (:meth:`SimulatedEcu.step_fast`) while no DAQ list runs on the 1 ms event:
        nothing is sampled or served between them, so nothing observable changes.
        """
        stop, pause = self._stop_event, self._pause_event
        if self.faults.active or self._serve_every_tick:
            for _ in range(count):
                self._tick(transport)
                if stop.is_set() or pause.is_set():
                    return
            return
        ecu, slave, lock, daq = self.ecu, self.slave, self._lock, self.slave.daq
        ticks_per_task = self._ticks_per_task
        left = count
        while left > 0:
            batch = min(ecu.fast_ticks_to_loop(), left)
            if batch > 1 and not daq.samples_channel(FAST_CHANNEL):
                with lock:
                    if pause.is_set():  # checked under the lock: no tick once pause() returned
                        return
                    ecu.step_fast(batch)
                    self._ticks += batch
                left -= batch
                if stop.is_set() or pause.is_set():
                    return
                continue
            left -= 1
            if (ecu.tick + 1) % ticks_per_task == 0:
                self._serve(transport)
            with lock:
                if pause.is_set():  # checked under the lock: no tick once pause() returned
                    return
                fired = ecu.step()
                self._ticks += 1
                frames = slave.sample(fired) if daq.running else None
                if frames:
                    self._daq_packets_sent += len(frames)
            if frames:
                transport.send_all(frames)
            if stop.is_set() or pause.is_set():
                return

    def _sample_channel(self, channel: int, timestamp_us: int) -> list[bytes]:
        """One event channel's DAQ packets now, stamped ``timestamp_us`` (the fault injector's sampler)."""
        if not self.slave.connected or not self.slave.daq_running:
            return []
        return self.slave.daq.sample(channel, timestamp_us)

    def _reset_ecu(self, transport: SlaveTransport, reset: Reset) -> None:
        """An ECU reboot (under the lock): calibrations at boot values, the session ended."""
        for address, data in self._boot_calibration:
            self.ecu.memory.write(address, data)
        self.slave.reset(restart_clock=reset.restart_clock)
        transport_reset = getattr(transport, "reset", None)
        if transport_reset is not None:
            transport_reset()

    def _pacer(self) -> Pacer:
        tick_s = self.ecu.base_tick_s
        if self.lockstep is not None:
            return LockstepPacer(self.lockstep, self.speed, tick_s)
        return FreeRunningPacer(self.speed, tick_s)

    def _run(self) -> None:
        transport = self._transport
        assert transport is not None
        fast = math.isinf(self.speed) and self.lockstep is None
        pacer = self._pacer()
        pacer.restart(time.perf_counter(), self._ticks)
        ecu, slave = self.ecu, self.slave
        tick_s = ecu.base_tick_s
        try:
            while not self._stop_event.is_set():
                if self._pause_event.is_set():
                    self._serve(transport, MIN_WAIT_S)
                    pacer.restart(time.perf_counter(), self._ticks)  # pace from the resume
                    continue
                if fast:
                    due = MAX_BURST_TICKS
                else:
                    now_s = time.perf_counter()
                    due = pacer.due(now_s, self._ticks, ecu.timestamp_us + slave.clock_offset_us)
                    self._lag_s = max(0, due - 1) * tick_s
                    if due <= 0:
                        wait_s = min(MAX_WAIT_S, max(MIN_WAIT_S, pacer.wait_s(now_s, self._ticks)))
                        self._serve(transport, wait_s)
                        continue
                self._burst(transport, min(due, MAX_BURST_TICKS))
        except Exception as exc:  # noqa: BLE001 - the thread's edge: record, log, stop serving
            self._error = f"{type(exc).__name__}: {exc}"
            _LOG.exception("simulated bench on %r stopped", self.channel)
