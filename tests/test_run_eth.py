"""``benchctl run`` against ``python -m sim --eth`` in another process, through the A2L it wrote."""

from __future__ import annotations

import struct

import pytest
import yaml

from benchctl.cli import main
from benchctl.report.results import load_results
from sim.config import SimConfig
from sim.ecu import SimulatedEcu
from tests.sim_eth_support import CONNECT, RawXcpEth, short_upload, sim_process

SIM = {"model": "loop", "loop": {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
       "noise": {"hw": 0.02, "ch": 0.02}, "speed": 20}  # fmt: skip
LOOP_GAIN = SimulatedEcu(SimConfig.from_mapping(SIM)).memory.symbol("loop_gain")


def plan_text(protocol: str, port: int, a2l: str) -> str:
    plan = {
        "name": f"eth-{protocol}",
        "ecu": {"transport": {"type": "eth", "protocol": protocol, "host": "127.0.0.1", "port": port},
                "timeout_s": 1.0, "a2l": a2l},
        "signals": {"hw": "sVcAesHw_X_ThrTar", "ch": "sVcAesCh_X_ThrPosnTar", "osc": "sVcAesCo_Z_Oscr",
                    "period": "rVcAesCo_t_OscrPerd", "event": "10ms"},
        "oscillator": {"period": "cVcAesCo_t_OscrPerd", "amplitude": "cVcAesCo_X_OscrAmp",
                       "enable": "cVcAesCo_B_OscrEna"},
        "tunings": [{"name": "K=1", "calibration": {"loop_gain": 1.0}},
                    {"name": "K=2", "calibration": {"loop_gain": 2.0}}],
        "frequencies": {"periods_s": [0.5, 0.25], "amplitude": 1.0,
                        "settle": {"min_periods": 4, "max_periods": 20, "ci_gain_db": 0.5, "ci_phase_deg": 3.0}},
        "stop": {"min_gain_margin_db": 1.0, "min_phase_margin_deg": 20},
    }  # fmt: skip
    return yaml.safe_dump(plan, sort_keys=False)


@pytest.mark.parametrize("protocol", ["udp", "tcp"])
def test_run_over_ethernet_completes_and_restores(tmp_path, protocol: str, capsys) -> None:
    a2l = tmp_path / "sim.a2l"
    with sim_process(tmp_path, protocol, config=SIM, args=("--a2l", str(a2l))) as sim:
        plan = tmp_path / "plan.yaml"
        plan.write_text(plan_text(protocol, sim.port, a2l.name), encoding="utf-8")
        status = main(["run", str(plan), "--out", str(tmp_path / "out"), "--plain"])
        output = capsys.readouterr().out
        client = RawXcpEth(protocol, sim.port)  # the ECU as the next master finds it
        try:
            client.command(CONNECT)
            gain_after = client.command(short_upload(LOOP_GAIN.address, 4))
        finally:
            client.close()
    assert status == 0, output
    doc = load_results(tmp_path / "out" / "results.json")
    assert doc["status"] == "completed"
    assert doc["calibration_final"] == doc["calibration_initial"]
    assert doc["calibration_final"]["cVcAesCo_X_OscrAmp"] == 0.0
    assert [len(t["points"]) for t in doc["tunings"]] == [2, 2]
    assert all(p["settled"] for t in doc["tunings"] for p in t["points"])
    assert struct.unpack("<f", gain_after.data[1:])[0] == doc["calibration_initial"]["loop_gain"]
    assert "ECU restored and verified" in output
