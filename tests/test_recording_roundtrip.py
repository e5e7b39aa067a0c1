"""The raw recording round trip with real DAQ: what the session received is what the
MDF4 file holds, bit for bit, and `benchctl analyze` reads it back by signal name."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
from asammdf import MDF

from benchctl.cli import main
from benchctl.ecu.session import EcuSession
from benchctl.recording.mdf_writer import MdfRecorder, SignalSpec
from sim.bench import SimulatedBench
from sim.config import SimConfig

from ecu_sim_support import AMPLITUDE, ENABLE, LOOP_SIGNALS, PERIOD_CAL, sim_config


def test_daq_to_mdf_bit_for_bit(tmp_path, can_channel):
    config = SimConfig.from_mapping({
        "model": "loop",
        "loop": {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
        "noise": {"hw": 0.02, "ch": 0.02},
    })
    path = tmp_path / "rec.mf4"
    received: list = []
    lock = threading.Lock()
    with SimulatedBench(config, channel=can_channel, speed=20) as bench:
        with EcuSession(sim_config(bench, can_channel)) as session:
            recorder = MdfRecorder(path, [SignalSpec(n, "", "F64") for n in LOOP_SIGNALS])
            writes = []

            def sink(block):
                with lock:
                    received.append(block)
                    recorder.append_samples(block.ecu_time_s, block.values)

            stream = session.start_daq(LOOP_SIGNALS, 0, sink)
            for name, value in ((PERIOD_CAL, 0.5), (AMPLITUDE, 1.0), (ENABLE, 1)):
                record = session.write(name, value)
                with lock:
                    recorder.log_write(record.ecu_time_s, name, record.raw_value, record.physical)
                writes.append(record)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                with lock:
                    n = sum(len(b.ecu_time_s) for b in received)
                if n >= 3000:  # 30 simulated seconds at 10 ms
                    break
                time.sleep(0.05)
            stream.stop()
            session.restore()
            recorder.close()
    assert stream.lost_samples == 0
    t = np.concatenate([b.ecu_time_s for b in received])
    mdf = MDF(path)
    for name in LOOP_SIGNALS:
        sent = np.concatenate([b.values[name] for b in received])
        back = mdf.get(name)
        assert back.samples.dtype == np.float64
        assert back.samples.tobytes() == sent.astype(np.float64).tobytes(), name
        assert back.timestamps.tobytes() == t.tobytes()
    names = [bytes(x).rstrip(b"\0").decode() for x in mdf.get("calibration_name").samples]
    assert names == [PERIOD_CAL, AMPLITUDE, ENABLE]
    assert list(mdf.get("calibration_physical").samples) == [w.physical for w in writes]

    # and analyze reads it back by the thesis's signal names (default mapping for MDF4)
    assert main(["analyze", str(path), "--json", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    assert [round(p["period_s"], 6) for p in doc["points"]] == [0.5]
