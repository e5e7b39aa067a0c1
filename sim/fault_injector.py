"""Apply the configured faults (:mod:`sim.faults`) between the XCP slave and its transport.

The runner (:class:`sim.bench.SimulatedBench`) calls, under its lock:

* :meth:`FaultInjector.command` for every command packet, with the slave's handler:
  silence ignores it, ``busy`` answers ERR_CMD_BUSY without executing it, ``drop_answer``
  loses the answer, ``delay_answer`` holds it back;
* :meth:`FaultInjector.reset_due` once per tick (an ECU reboot, done by the runner);
* :meth:`FaultInjector.sample` for the DAQ of the event channels that fired (jitter,
  DAQ loss, silence);
* :meth:`FaultInjector.due_answers` for held answers whose time has come.

Each returns an :class:`Outgoing`: packets to send and packets lost on the way (the
transport still counts them, so on Ethernet the CTR shows the gap). Every fault that
fires is appended to :attr:`FaultInjector.records`.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from sim.faults import Busy, DaqLoss, DelayAnswer, DropAnswer, FaultSpec, Jitter, Reset, Silence
from sim.xcp.constants import PID_ERR, Command, ErrorCode

_CONNECT = int(Command.CONNECT)
_BUSY_ANSWER = bytes((PID_ERR, int(ErrorCode.ERR_CMD_BUSY)))


@dataclass(frozen=True)
class FaultRecord:
    """A fault that fired.

    Attributes
    ----------
    kind : str
        The fault's kind (``"delay_answer"``, ...).
    index : int
        Its position in the ``faults:`` list.
    sim_time_s : float
        Simulated ECU time since power-on when it fired.
    detail : str
        What happened, in one line.
    """

    kind: str
    index: int
    sim_time_s: float
    detail: str

    def __str__(self) -> str:
        return f"{self.kind} (faults[{self.index}]) at {self.sim_time_s:.3f} s: {self.detail}"


@dataclass
class Outgoing:
    """Packets to send now and packets lost on the way (in send order each)."""

    send: list[bytes] = field(default_factory=list)
    lost: list[bytes] = field(default_factory=list)

    def extend(self, other: Outgoing) -> None:
        self.send.extend(other.send)
        self.lost.extend(other.lost)


@dataclass
class _Held:
    """A delayed answer."""

    due_wall_s: float
    packets: list[bytes]


@dataclass
class _JitterState:
    """One event channel's late samples waiting for the catch-up."""

    release_tick: int | None = None
    release_us: int = 0
    burst: int = 0
    held: list[bytes] = field(default_factory=list)


class FaultInjector:
    """The faults of one simulator run.

    Parameters
    ----------
    specs : sequence of FaultSpec
        The ``faults:`` entries.
    event_period_ticks : mapping of int to int
        Period of each event channel in base ticks (jitter's cycle).
    tick_us : int
        Length of one base tick in microseconds.
    wall_clock : callable () -> float
        Wall-clock seconds (``delay_answer``); monotonic.
    """

    def __init__(
        self,
        specs: Sequence[FaultSpec],
        *,
        event_period_ticks: Mapping[int, int],
        tick_us: int = 1000,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.specs = tuple(specs)
        self.records: list[FaultRecord] = []
        self.daq_packets_lost = 0
        self._clock = wall_clock
        self._tick_us = tick_us
        self._periods = dict(event_period_ticks)
        self._counts = [0] * len(self.specs)
        self._done = [False] * len(self.specs)
        self._held: list[_Held] = []
        self._silent_until_s: list[float] = []  # reset boot times
        self._in_silence = [False] * len(self.specs)
        self._rngs = {i: random.Random(s.seed) for i, s in enumerate(self.specs) if isinstance(s, (DaqLoss, Jitter))}
        self._jitter: dict[tuple[int, int], _JitterState] = {}

    @property
    def active(self) -> bool:
        """True when any fault is configured."""
        return bool(self.specs)

    def _record(self, index: int, now_s: float, detail: str) -> None:
        self.records.append(FaultRecord(self.specs[index].kind, index, now_s, detail))

    # -- silence ---------------------------------------------------------------------
    def silent(self, now_s: float) -> bool:
        """No packet either way at ECU time ``now_s`` (a silence, or a reboot in progress)."""
        quiet = any(now_s < until for until in self._silent_until_s)
        for index, spec in enumerate(self.specs):
            if not isinstance(spec, Silence):
                continue
            inside = spec.at_s <= now_s < spec.at_s + spec.duration_s
            if inside != self._in_silence[index]:
                self._in_silence[index] = inside
                self._record(index, now_s, f"silence {'begins' if inside else 'ends'} ({spec.duration_s:g} s)")
            quiet = quiet or inside
        return quiet

    # -- commands and answers --------------------------------------------------------
    def _firing(self, kinds: type | tuple[type, ...], code: int) -> int | None:
        """Count this packet for every pending fault of ``kinds`` that it matches; the first that fires."""
        fired: int | None = None
        for index, spec in enumerate(self.specs):
            if not isinstance(spec, kinds) or self._done[index]:
                continue
            assert isinstance(spec, (DelayAnswer, DropAnswer, Busy))
            if spec.command is not None and Command[spec.command] != code:
                continue
            self._counts[index] += 1
            if self._counts[index] == spec.nth and fired is None:
                self._done[index] = True
                fired = index
        return fired

    def command(
        self, request: bytes, handle: Callable[[bytes], list[bytes]], *, connected: bool, now_s: float
    ) -> Outgoing:
        """Handle one command packet through the faults.

        Parameters
        ----------
        request : bytes
            The command packet.
        handle : callable
            The slave's handler (``XcpSlave.handle``).
        connected : bool
            The slave is in a session (before CONNECT it answers nothing).
        now_s : float
            ECU time.
        """
        if self.silent(now_s):
            return Outgoing()
        code = request[0] if request else -1
        known = Command._value2member_map_.get(code)
        name = known.name if known is not None else f"0x{code:02X}"
        if connected or code == _CONNECT:
            busy = self._firing(Busy, code)
            if busy is not None:
                self._record(busy, now_s, f"{name} #{self._counts[busy]} answered ERR_CMD_BUSY, not executed")
                return Outgoing(send=[_BUSY_ANSWER])
        replies = handle(request)
        if not replies:
            return Outgoing()
        fired = self._firing((DropAnswer, DelayAnswer), code)
        if fired is None:
            return Outgoing(send=replies)
        spec = self.specs[fired]
        if isinstance(spec, DelayAnswer):
            self._held.append(_Held(self._clock() + spec.delay_s, replies))
            self._record(fired, now_s, f"answer to {name} #{self._counts[fired]} held back {spec.delay_s:g} s")
            return Outgoing()
        self._record(fired, now_s, f"answer to {name} #{self._counts[fired]} dropped")
        return Outgoing(lost=replies)

    def due_answers(self, now_s: float) -> Outgoing:
        """Held answers whose delay is over (lost if the link is silent then)."""
        if not self._held:
            return Outgoing()
        wall_s = self._clock()
        due = [held for held in self._held if held.due_wall_s <= wall_s]
        if not due:
            return Outgoing()
        self._held = [held for held in self._held if held.due_wall_s > wall_s]
        packets = [packet for held in due for packet in held.packets]
        return Outgoing(lost=packets) if self.silent(now_s) else Outgoing(send=packets)

    # -- reset -----------------------------------------------------------------------
    def reset_due(self, now_s: float) -> Reset | None:
        """The reset that fires at ECU time ``now_s``, if any (recorded; its boot silence starts)."""
        for index, spec in enumerate(self.specs):
            if isinstance(spec, Reset) and not self._done[index] and now_s >= spec.at_s:
                self._done[index] = True
                self._held.clear()
                self._jitter.clear()
                self._silent_until_s.append(now_s + spec.boot_s)
                clock = "clock restarts from 0" if spec.restart_clock else "clock keeps running"
                self._record(index, now_s, f"ECU reset: calibrations at boot values, DAQ freed, disconnected, {clock}")
                return spec
        return None

    # -- DAQ -------------------------------------------------------------------------
    def sample(
        self,
        fired: Sequence[int],
        sampler: Callable[[int, int], list[bytes]],
        *,
        tick: int,
        timestamp_us: int,
        now_s: float,
        daq_running: bool = True,
    ) -> Outgoing:
        """DAQ packets of the channels that fired at ``tick``, through jitter, loss and silence.

        Parameters
        ----------
        fired : sequence of int
            Event channels that fired.
        sampler : callable (channel, timestamp_us) -> packets
            Samples one channel's running DAQ lists now, stamped ``timestamp_us``.
        tick : int
            The ECU's base tick.
        timestamp_us : int
            The XCP clock now.
        now_s : float
            ECU time.
        daq_running : bool
            Whether the DAQ still runs: late samples held when it has stopped are
            discarded, as an ECU clears its DAQ transmit queue on STOP (sent after it, a
            master that stopped listening never saw them: 3 of 2495 in one jitter dry run).
        """
        if not daq_running:
            for state in self._jitter.values():
                state.held, state.release_tick = [], None
        out: list[bytes] = []
        jitters = [(i, s) for i, s in enumerate(self.specs) if isinstance(s, Jitter)]
        for channel in fired:
            jitter = next(((i, s) for i, s in jitters if s.event is None or s.event == channel), None)
            if jitter is None:
                out.extend(sampler(channel, timestamp_us))
            else:
                out.extend(self._jittered(jitter[0], jitter[1], channel, sampler, tick, timestamp_us, now_s))
        if self._jitter:
            out.extend(self._release_jitter(tick))
        outgoing = Outgoing()
        if not out:
            return outgoing
        if self.silent(now_s):
            outgoing.lost = out
            return outgoing
        for index, spec in enumerate(self.specs):
            if isinstance(spec, DaqLoss) and spec.rate > 0.0:
                rng = self._rngs[index]
                kept: list[bytes] = []
                for packet in out:
                    (outgoing.lost if rng.random() < spec.rate else kept).append(packet)
                out = kept
        self.daq_packets_lost += len(outgoing.lost)
        outgoing.send = out
        return outgoing

    def _jittered(
        self,
        index: int,
        spec: Jitter,
        channel: int,
        sampler: Callable[[int, int], list[bytes]],
        tick: int,
        timestamp_us: int,
        now_s: float,
    ) -> list[bytes]:
        state = self._jitter.setdefault((index, channel), _JitterState())
        if state.release_tick is not None and tick <= state.release_tick:
            stamp = state.release_us + state.burst * spec.catch_up_us
            state.burst += 1
            state.held.extend(sampler(channel, stamp))
        elif self._rngs[index].random() < spec.rate:
            period_ticks = self._periods.get(channel, 1)
            delay_ticks = self._rngs[index].randint(1, spec.max_cycles * period_ticks)
            state.release_tick = tick + delay_ticks
            state.release_us = timestamp_us + delay_ticks * self._tick_us
            state.burst = 1
            state.held = sampler(channel, state.release_us)
            self._record(index, now_s, f"event {channel}: sample {delay_ticks * self._tick_us} us late, then catch-up")
        else:
            return sampler(channel, timestamp_us)
        return []

    def _release_jitter(self, tick: int) -> list[bytes]:
        """Late samples whose release tick has come, in the order they were taken."""
        out: list[bytes] = []
        for state in self._jitter.values():
            if state.release_tick is not None and tick >= state.release_tick:
                out.extend(state.held)
                state.held, state.release_tick = [], None
        return out
