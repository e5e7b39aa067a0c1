"""benchctl's ECU session over XCP on CAN FD against the simulated bench (classic CAN: the other tests)."""

from __future__ import annotations

import can
import numpy as np
import pytest
from ecu_sim_support import AMPLITUDE, CH, ENABLE, HW, KP, OSC, PERIOD, PERIOD_CAL
from test_ecu_daq_stream import Collector, steps_us

from benchctl.ecu.a2l import load_a2l
from benchctl.ecu.config import CanTransport, EcuConfig
from benchctl.ecu.session import EcuSession
from benchctl.ecu.symbols import build_symbol_table
from sim.bench import SimulatedBench
from sim.xcp.can_transport import CAN_FD, CanFrameFormat

SIGNALS = (HW, CH, OSC, PERIOD, "Scm_EfThrAngl", "nEng")  # the static-waves-2 signal set


class _DaqFrames(can.Listener):
    """Lengths of the DAQ frames (PID < 0xFC) the slave sends."""

    def __init__(self) -> None:
        self.lengths: list[int] = []
        self.fd = set()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x7E1 and msg.data and msg.data[0] < 0xFC:
            self.lengths.append(len(msg.data))
            self.fd.add((msg.is_fd, msg.bitrate_switch))


@pytest.mark.parametrize("frame_format", [CAN_FD, CanFrameFormat.can_fd(max_dlc_required=True, padding_value=0xAA)],
                         ids=["fd", "fd-max-dlc-required"])
def test_session_over_can_fd_writes_verifies_and_streams_one_frame_per_sample(can_channel, tmp_path, frame_format):
    transport = CanTransport("virtual", can_channel, fd=True, data_bitrate=frame_format.data_bitrate,
                             max_dlc_required=frame_format.max_dlc_required, padding_value=frame_format.padding_value)
    with SimulatedBench(channel=can_channel, speed=50.0, frame_format=frame_format) as bench:
        a2l = load_a2l(bench.write_a2l(tmp_path / "sim.a2l"))
        config = EcuConfig(transport=transport, timeout_s=1.0, a2l=tmp_path / "sim.a2l")
        sniffer = can.Bus(interface="virtual", channel=can_channel, receive_own_messages=False)
        frames = _DaqFrames()
        notifier = can.Notifier(sniffer, [frames])
        try:
            with EcuSession(config, symbols=build_symbol_table(config, a2l=a2l)) as ecu:
                assert (ecu.info.max_cto, ecu.info.max_dto) == (64, 64)
                for name, value in ((AMPLITUDE, 1.5), (PERIOD_CAL, 0.5), (ENABLE, 1.0), (KP, 2.1)):
                    assert ecu.write(name, value).verified
                sink = Collector()
                stream = ecu.start_daq(SIGNALS, "10ms", sink)
                sink.wait_for_span(20.0)
                stream.stop()
                ecu.restore()
                assert ecu.read(KP) == pytest.approx(bench.ecu.memory.get(KP))
                lost = stream.lost_samples
        finally:
            notifier.stop()
            sniffer.shutdown()
    assert bench.status().error is None
    times = sink.times_s()
    assert times[-1] - times[0] >= 20.0 and lost == 0
    assert steps_us(times).tolist() == [10_000]  # none lost
    osc = sink.values(OSC)
    assert 1.4 < np.max(osc) <= 1.5  # the oscillator ran at the written amplitude, decoded from FD frames
    expected = frame_format.max_dlc if frame_format.max_dlc_required else 32  # 1 + 4 + 6 x 4 = 29 -> 32
    assert set(frames.lengths) == {expected}
    assert frames.fd == {(True, True)}
