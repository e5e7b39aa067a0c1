"""What a survived fault costs: a lost answer, ERR_CMD_BUSY; and how fast losses are counted.

Against the in-process simulator on a python-can ``virtual`` bus, for several command
timeouts, it measures side by side (median wall time of one SHORT_UPLOAD read):

- a normal read;
- a read whose answer is lost (timeout, SYNCH, repeat): its cost over a normal read,
  against the issue's target "at most the timeout plus 1 s";
- a read answered ERR_CMD_BUSY once (wait, repeat).

Then the loss counter's throughput on one million jittered 10 ms timestamps.

Run: ``python benchmarks/link_recovery.py`` (about 20 s).
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import can
import numpy as np

from benchctl.ecu.config import CanTransport, EcuConfig, SymbolDef
from benchctl.ecu.loss import LossCounter
from benchctl.ecu.session import EcuSession
from sim.bench import SimulatedBench

AMPLITUDE = "cVcAesCo_X_OscrAmp"
SHORT_UPLOAD = 0xF4


class FaultyBus(can.BusABC):
    """Virtual bus that drops or replaces the next ``count`` answers to SHORT_UPLOAD."""

    def __init__(self, channel: str) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.last_command: int | None = None
        self.count = 0
        self.mode = "drop"
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.last_command = msg.data[0] if msg.data else None
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        message = self._inner.recv(timeout)
        if (message is not None and self.count and self.last_command == SHORT_UPLOAD
                and message.data and message.data[0] == 0xFF):
            self.count -= 1
            if self.mode == "drop":
                return None, False
            message = can.Message(arbitration_id=message.arbitration_id, data=b"\xfe\x10", is_extended_id=False)
        return message, False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


def timed_read(ecu: EcuSession) -> float:
    started = time.perf_counter()
    ecu.read(AMPLITUDE)
    return time.perf_counter() - started


def measure(timeout_s: float, repeats: int) -> tuple[float, float, float]:
    channel = f"bench-link-{os.getpid()}-{timeout_s}"
    with SimulatedBench(channel=channel, speed=20.0) as bench:
        symbols = tuple(SymbolDef(s.name, s.address, s.dtype, s.kind) for s in bench.ecu.memory.symbols)
        config = EcuConfig(transport=CanTransport(interface="virtual", channel=channel), timeout_s=timeout_s,
                           symbols=symbols)
        bus = FaultyBus(channel)
        try:
            with EcuSession(config, bus=bus) as ecu:
                normal = statistics.median(timed_read(ecu) for _ in range(50))
                lost = []
                for _ in range(repeats):
                    bus.mode, bus.count = "drop", 1
                    lost.append(timed_read(ecu))
                busy = []
                for _ in range(repeats):
                    bus.mode, bus.count = "busy", 1
                    busy.append(timed_read(ecu))
                stats = ecu.link_stats
        finally:
            bus.shutdown()
    assert stats.timeouts == repeats and stats.repeats == 2 * repeats, stats
    return normal, statistics.median(lost), statistics.median(busy)


def loss_counter_rate() -> float:
    rng = np.random.default_rng(1)
    times = (np.arange(1_000_000) * 10_000_000 + rng.uniform(0, 3e6, 1_000_000)).astype(np.int64)
    counter = LossCounter(10_000_000)
    started = time.perf_counter()
    for start in range(0, times.size, 256):
        counter.feed(times[start:start + 256])
    elapsed = time.perf_counter() - started
    assert counter.lost_samples == 0
    return times.size / elapsed


def main() -> None:
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"{'timeout':>8} {'normal read':>12} {'lost answer':>12} {'cost':>8} {'target':>8} {'ERR_CMD_BUSY':>13}")
    for timeout_s, repeats in ((0.2, 5), (0.5, 3), (1.0, 3)):
        normal, lost, busy = measure(timeout_s, repeats)
        print(f"{timeout_s:>7.1f}s {normal * 1e3:>10.2f}ms {lost * 1e3:>10.1f}ms {(lost - normal):>7.3f}s "
              f"{timeout_s + 1:>7.1f}s {busy * 1e3:>11.1f}ms")
    print(f"loss counter: {loss_counter_rate() / 1e6:.2f} M samples/s (blocks of 256, 3 ms jitter)")


if __name__ == "__main__":
    main()
