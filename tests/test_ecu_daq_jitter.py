"""Loss detection through the simulator: ECU-task jitter in the DAQ timestamps is no loss, drops are.

The timestamps are rewritten between the simulator and pyxcp (the first ODT of each
sample carries the 4-byte timestamp in us): every 100th sample starts a 58 ms step
followed by four samples 30 us apart (the task catching up), and every 100th from the
50th a 17 ms step followed by a 3 ms one. Nothing is removed unless a test drops it.
"""

from __future__ import annotations

import struct

import can
import numpy as np
import pytest
from ecu_sim_support import LOOP_SIGNALS, FilterBus, sim_config
from test_ecu_daq_stream import Collector

from benchctl.ecu.daq_policy import FrameWatch
from benchctl.ecu.session import EcuSession
from sim.bench import SimulatedBench

CYCLE_US = 10_000
SPAN_S = 12.0


def jitter_us(sample: int) -> int:
    """How late sample ``sample`` is stamped, us (a pattern with nothing lost)."""
    phase = sample % 100
    if 1 <= phase <= 5:  # 58 ms step, then four samples 30 us apart
        return 48_000 - (phase - 1) * (CYCLE_US - 30)
    if phase == 51:  # 17 ms step, then 3 ms
        return 7_000
    return 0


class Rewriter:
    def __init__(self, drop: set[int]) -> None:
        self.sample = -1
        self.drop = drop
        self.dropping = False

    def __call__(self, message: can.Message) -> can.Message | None:
        pid = message.data[0] if message.data else 0xFF
        if pid >= 0xFC:
            return message
        if pid == 0:  # first ODT: a new sample, with its timestamp
            self.sample += 1
            self.dropping = self.sample in self.drop
            if not self.dropping:
                (stamp,) = struct.unpack_from("<I", message.data, 1)
                data = bytearray(message.data)
                struct.pack_into("<I", data, 1, (stamp + jitter_us(self.sample)) % 2**32)
                message = can.Message(arbitration_id=message.arbitration_id, data=bytes(data),
                                      is_extended_id=message.is_extended_id)
        return None if self.dropping else message


def run(can_channel, drop: set[int]):
    rewriter = Rewriter(drop)
    with SimulatedBench(channel=can_channel, speed=40.0) as bench:
        bus = FilterBus(can_channel, on_recv=rewriter)
        try:
            with EcuSession(sim_config(bench, can_channel), bus=bus) as ecu:
                sink = Collector()
                stream = ecu.start_daq(LOOP_SIGNALS, 0, sink)
                sink.wait_for_span(SPAN_S)
                stream.stop()
        finally:
            bus.shutdown()
    return stream, sink


def test_bursty_jitter_of_up_to_5_cycles_with_nothing_missing_is_no_loss(can_channel):
    stream, sink = run(can_channel, drop=set())
    steps_ms = np.diff(sink.times_s()) * 1e3
    assert steps_ms.max() == pytest.approx(58.0, abs=0.01) and steps_ms.min() == pytest.approx(0.03, abs=0.001)
    assert np.sum(np.isclose(steps_ms, 17.0, atol=0.01)) >= 10
    assert (stream.lost_samples, stream.gaps) == (0, [])
    assert sum(b.lost_samples for b in sink.blocks) == 0


def test_real_drops_inside_the_jitter_are_counted_exactly(can_channel):
    stream, sink = run(can_channel, drop={250, 251, 302, 703})  # 302: inside a catch-up burst
    assert stream.lost_samples == 4 == sum(b.lost_samples for b in sink.blocks)
    assert sorted(g.lost_samples for g in stream.gaps) == [1, 1, 2]


def test_the_packet_counter_and_overload_indications_are_counted():
    watch = FrameWatch()
    # 65532, 65533 and 1 missing across the wrap; 2 repeated; 0 arriving late is no loss
    for counter in (65530, 65531, 65534, 65535, 0, 2, 2, 3, 0, 4):
        watch.counter(counter)
    watch.overload()
    assert watch.snapshot() == (3, 1)
