"""Whole sweeps through one injected fault: the dry run (CAN, in process) and ``benchctl run``
against ``python -m sim --eth`` in a subprocess (UDP or TCP).

Used by ``tests/test_sweep_faults.py`` and ``benchmarks/faults.py``. Each run returns a
:class:`FaultRun`: the results document, the recording's samples and events, and the
simulator's own account (the faults that fired, DAQ packets sent and lost).
"""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from asammdf import MDF

from benchctl.cli import main
from benchctl.plan import load_plan
from benchctl.report.results import load_results
from benchctl.sweep.wiring import dry_run
from sim import bench as sim_bench
from tests.sim_eth_support import sim_process

HW = "sVcAesHw_X_ThrTar"
AMP, ENA = "cVcAesCo_X_OscrAmp", "cVcAesCo_B_OscrEna"
TIMEOUT_S = 0.3
"""``ecu.timeout_s`` of every fault run: a lost answer costs little wall time."""
SAFE_STATE_TIMEOUT_S = 20.0

SIM: dict[str, Any] = {
    "model": "loop", "loop": {"num": [1.0, 1.5], "den": [0.0024, 0.11, 1.0, 0.0], "delay_s": 0.04},
    "noise": {"hw": 0.02, "ch": 0.02}, "seed": 3, "speed": 20,
}  # fmt: skip

FAULTS: dict[str, dict[str, Any]] = {
    # a write mid-sweep (the second tuning's first period) answered 1 s late / never
    "delay_answer": {"kind": "delay_answer", "nth": 12, "command": "DOWNLOAD", "delay_s": 1.0},
    "drop_answer": {"kind": "drop_answer", "nth": 12, "command": "DOWNLOAD"},
    "busy": {"kind": "busy", "nth": 12, "command": "DOWNLOAD"},
    "jitter": {"kind": "jitter", "max_cycles": 5, "rate": 0.05, "seed": 1},
    # about 3 s of wall time (the master's timeouts are wall-clock): a lockstep dry run's
    # clock runs at real time once its lead (0.3 s) is used up, and a silence consumes no DAQ
    "silence": {"kind": "silence", "at_s": 20.0, "duration_s": 3.0},
    "reset": {"kind": "reset", "at_s": 20.0},
    # seeded: the first packet lost is the 1118th since DAQ started, in the first tuning's points
    "daq_loss": {"kind": "daq_loss", "rate": 0.001, "seed": 21},
}
"""One fault of each kind, at a moment of the sweep where it hurts."""

SURVIVABLE = ("delay_answer", "drop_answer", "busy", "jitter")
"""Faults the sweep must go through to the end, with the margins of the run without."""

TIMED = ("silence", "reset")
"""Faults at an ECU time (``at_s``), not at a command."""

ETH_TIMED_SPEED = 2.0
"""Simulator speed of a timed fault over Ethernet: the simulator runs from its start, and
benchctl's start-up there takes seconds of wall time (varying with the load), so the
sweep must last longer in wall time than that varies for ``at_s`` to fall inside it."""
ETH_TIMED_AT_S = 14.0
ETH_DAQ_LOSS = {"rate": 0.0002, "seed": 15}
"""``daq_loss`` over Ethernet, where a sample takes 5 packets: first loss at packet 5540 (sample ~1108)."""


def eth_fault(kind: str) -> tuple[dict[str, Any], float]:
    """The fault of ``kind`` for ``python -m sim --eth``, and the simulator speed to run it at."""
    fault = dict(FAULTS[kind])
    speed = float(SIM["speed"])
    if kind in TIMED:
        speed = ETH_TIMED_SPEED
        fault["at_s"] = ETH_TIMED_AT_S
        if kind == "silence":
            fault["duration_s"] = 3.0 * speed
    elif kind == "daq_loss":
        fault.update(ETH_DAQ_LOSS)
    return fault, speed


def plan_dict(ecu: dict[str, Any], sim: dict[str, Any] | None = None) -> dict[str, Any]:
    """A short sweep of the loop model: two tunings, two periods, no refinement."""
    plan: dict[str, Any] = {
        "name": "faults",
        "ecu": {"timeout_s": TIMEOUT_S, "safe_state_timeout_s": SAFE_STATE_TIMEOUT_S, **ecu},
        "signals": {"hw": HW, "ch": "sVcAesCh_X_ThrPosnTar", "osc": "sVcAesCo_Z_Oscr",
                    "period": "rVcAesCo_t_OscrPerd", "event": "10ms"},
        "oscillator": {"period": "cVcAesCo_t_OscrPerd", "amplitude": AMP, "enable": ENA},
        "tunings": [{"name": "K=1", "calibration": {"loop_gain": 1.0}},
                    {"name": "K=2", "calibration": {"loop_gain": 2.0}}],
        "frequencies": {"periods_s": [0.45, 0.33, 0.25, 0.2], "amplitude": 1.0, "refine": False,
                        "settle": {"min_periods": 4, "max_periods": 20, "ci_gain_db": 0.5, "ci_phase_deg": 3.0}},
        "stop": {"min_gain_margin_db": None, "min_phase_margin_deg": None},
    }  # fmt: skip
    if sim is not None:
        plan["sim"] = sim
    return plan


@dataclass
class FaultRun:
    """What one sweep through a fault left behind.

    Attributes
    ----------
    exit_status : int
        ``benchctl`` exit status (the dry run: 0 completed, 3 stopped, 1 failed).
    doc : dict
        ``results.json``.
    samples : int
        Samples of ``hw`` in the recording.
    sample_times_s : ndarray
        Their ECU timestamps.
    events : list of (float, str)
        The recording's events (ECU time, text).
    fault_records : list of str
        The simulator's account of each fault that fired (``kind (faults[i]) at T s: ...``).
    fault_times_s : list of float
        Simulated ECU time (since power-on) of each.
    daq_packets_sent, daq_packets_lost : int
        The simulator's DAQ counters.
    write_times_s : ndarray
        ECU time of each calibration write the recording holds (the ECU's clock after it).
    sim_time_end_s : float
        Simulated ECU time (since power-on) when the run was over and the simulator stopped.
    output : str
        What benchctl printed.
    """

    exit_status: int
    doc: dict[str, Any]
    samples: int
    sample_times_s: np.ndarray
    events: list[tuple[float, str]]
    fault_records: list[str] = field(default_factory=list)
    fault_times_s: list[float] = field(default_factory=list)
    daq_packets_sent: int = 0
    daq_packets_lost: int = 0
    write_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sim_time_end_s: float = 0.0
    output: str = ""

    @property
    def link(self) -> dict[str, int]:
        return dict(self.doc.get("link") or {})

    @property
    def safe_state_verified(self) -> bool:
        """calibration_final == calibration_initial and the oscillator off."""
        final, initial = self.doc.get("calibration_final"), self.doc.get("calibration_initial")
        if not final:
            return False
        return bool(final == initial and final.get(AMP) == 0.0 and final.get(ENA) == 0.0)

    def margins(self) -> list[dict[str, Any] | None]:
        return [t.get("margins") for t in self.doc["tunings"]]


def read_recording(out: Path) -> tuple[np.ndarray, list[tuple[float, str]], np.ndarray]:
    """The ``hw`` timestamps, the events and the calibration writes' ECU times of ``out/recording.mf4``."""
    mdf = MDF(out / "recording.mf4")
    try:
        times = np.asarray(mdf.get(HW).timestamps, dtype=float)
        events = mdf.get("event_text")
        texts = [bytes(t).rstrip(b"\0").decode() for t in events.samples]
        writes = np.asarray(mdf.get("calibration_name").timestamps, dtype=float)
        return times, list(zip((float(t) for t in events.timestamps), texts, strict=True)), writes
    finally:
        mdf.close()


class _Captured:
    bench: Any = None
    status: Any = None


@contextlib.contextmanager
def captured_bench() -> Iterator[_Captured]:
    """Keep the dry run's :class:`~sim.bench.SimulatedBench` and its last status."""
    captured = _Captured()
    original = sim_bench.SimulatedBench

    class Capturing(original):  # type: ignore[misc,valid-type]
        def __exit__(self, *exc: object) -> None:
            try:
                super().__exit__(*exc)
            finally:
                captured.bench = self
                captured.status = self.status()

    sim_bench.SimulatedBench = Capturing  # type: ignore[misc]
    try:
        yield captured
    finally:
        sim_bench.SimulatedBench = original  # type: ignore[misc]


def run_dry(tmp_path: Path, fault: dict[str, Any] | None) -> FaultRun:
    """The sweep as a dry run (XCP on CAN FD, in process) with ``fault`` in ``sim.faults``."""
    sim = dict(SIM, faults=[fault] if fault else [])
    # a dry run takes its link settings (not its transport: the simulator's bus) from ecu:
    ecu = {"transport": {"type": "can", "interface": "virtual", "channel": "unused"}, "a2l": "sim"}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan_dict(ecu, sim), sort_keys=False), encoding="utf-8")
    out = tmp_path / "out"
    with captured_bench() as captured:
        outcome = dry_run(load_plan(path), out)
    status = captured.status
    times, events, writes = read_recording(out)
    return FaultRun(
        exit_status=outcome.exit_status, doc=load_results(out / "results.json"), samples=len(times),
        sample_times_s=times, events=events, fault_records=[str(r) for r in status.faults],
        fault_times_s=[r.sim_time_s for r in status.faults], daq_packets_sent=status.daq_packets_sent,
        daq_packets_lost=status.daq_packets_lost, write_times_s=writes, sim_time_end_s=status.sim_time_s,
    )  # fmt: skip


_FAULT_LINE = re.compile(r"^sim: fault: (.* at ([\d.]+) s: .*)$")
_STOPPED = re.compile(r"^sim: stopped after ([\d.]+) s simulated, (\d+) DAQ packets sent(?:, (\d+) DAQ packets lost)?")


def run_eth(tmp_path: Path, protocol: str, fault: dict[str, Any] | None, speed: float | None = None) -> FaultRun:
    """``benchctl run`` against ``python -m sim --eth PROTO:127.0.0.1:0`` with ``fault`` configured."""
    a2l = tmp_path / "sim.a2l"
    config = dict(SIM, faults=[fault] if fault else [])
    if speed is not None:
        config["speed"] = speed
    out = tmp_path / "out"
    stdout = io.StringIO()
    with sim_process(tmp_path, protocol, config=config, args=("--a2l", str(a2l))) as sim:
        ecu = {"transport": {"type": "eth", "protocol": protocol, "host": "127.0.0.1", "port": sim.port},
               "a2l": a2l.name}
        path = tmp_path / "plan.yaml"
        path.write_text(yaml.safe_dump(plan_dict(ecu), sort_keys=False), encoding="utf-8")
        with contextlib.redirect_stdout(stdout):
            exit_status = main(["run", str(path), "--out", str(out), "--plain"])
        lines = sim.stop()
    records = [m for m in map(_FAULT_LINE.match, lines) if m]
    stopped = next(m for m in map(_STOPPED.match, lines) if m)
    times, events, writes = read_recording(out)
    return FaultRun(
        exit_status=exit_status, doc=load_results(out / "results.json"), samples=len(times), sample_times_s=times,
        events=events, fault_records=[m.group(1) for m in records], fault_times_s=[float(m.group(2)) for m in records],
        daq_packets_sent=int(stopped.group(2)), daq_packets_lost=int(stopped.group(3) or 0),
        write_times_s=writes, sim_time_end_s=float(stopped.group(1)), output=stdout.getvalue(),
    )  # fmt: skip
