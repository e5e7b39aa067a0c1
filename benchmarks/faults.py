"""The fault matrix (issue 9): each fault kind x transport -> what the sweep did.

For each transport (the dry run on CAN FD in process; ``benchctl run`` against
``python -m sim --eth udp:`` and ``tcp:`` in a subprocess) it runs the sweep of
tests/sweep_fault_support.py once without a fault and once through each fault kind
(the same faults as tests/test_sweep_faults.py), and prints one row per run:

* status and stop reason (``completed``: the sweep went on);
* safe state verified: calibration_final == calibration_initial, oscillator off;
* samples missing from the recording among those the simulator sent and did not lose
  (CAN FD: one DAQ packet a sample, so recorded vs sent exactly; Ethernet: a sample takes
  ``k`` packets, ``k`` from the no-fault run, and a lost packet loses its sample: the
  recording must hold at least ``(sent + lost) / k - lost`` samples);
* margins against the no-fault run of the same transport (largest |difference| in dB
  / degrees, for the runs that completed);
* time to recover, in simulated ECU seconds: a survived fault, from the fault (the
  simulator's record) to the ECU time of the write it hit, recorded once the write was
  done; a stopped sweep, from the fault to the end of the run (safe state verified and
  the simulator stopped). At 20x one wall second is 20 ECU seconds, and the timeouts
  are wall-clock (0.3 s);
* link counts from results.json (timeouts/repeats/resyncs/reconnects).

Run::

    python benchmarks/faults.py [--transports can,udp,tcp] [--kinds delay_answer,...]

About 4 minutes on 2 cores. Faults over Ethernet at an ECU time (silence, reset) run
the simulator at 2x (see ``ETH_TIMED_SPEED``), the others at 20x.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import math
import os
import platform
import re
import sys
import tempfile
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.sweep_fault_support import FAULTS, FaultRun, eth_fault, run_dry, run_eth

TRANSPORTS = ("can", "udp", "tcp")


def run_one(transport: str, kind: str | None, directory: Path) -> FaultRun:
    if transport == "can":
        return run_dry(directory, FAULTS[kind] if kind else None)
    if kind is None:
        return run_eth(directory, transport, None)
    fault, speed = eth_fault(kind)
    return run_eth(directory, transport, fault, speed)


def missing_samples(run: FaultRun, packets_per_sample: float) -> str:
    if packets_per_sample == 1:
        return str(run.daq_packets_sent - run.samples)
    produced = (run.daq_packets_sent + run.daq_packets_lost) / packets_per_sample
    missing = max(0.0, produced - run.daq_packets_lost - run.samples)
    return f"{missing:.0f}"


def margin_difference(run: FaultRun, reference: FaultRun | None) -> str:
    if reference is None or run.doc["status"] != "completed":
        return "-"
    worst = {"gm_db": 0.0, "pm_deg": 0.0}
    for tuning, ref in zip(run.doc["tunings"], reference.doc["tunings"], strict=False):
        for key in worst:
            a, b = (tuning.get("margins") or {}).get(key), (ref.get("margins") or {}).get(key)
            if a is not None and b is not None:
                worst[key] = max(worst[key], abs(a - b))
            elif (a is None) != (b is None):
                worst[key] = math.inf
    return f"{worst['gm_db']:.2f} dB/{worst['pm_deg']:.1f} deg"


def recovery_s(kind: str | None, run: FaultRun) -> str:
    """ECU seconds from the fault to the sweep going on (the ECU time of the write it hit,
    read from the ECU after that write completed) or, for a stopped sweep, to the end of
    the run (safe state verified, the simulator stopped)."""
    if kind in (None, "jitter"):  # jitter: all along the sweep, nothing to recover from
        return "-"
    t_fault = run.fault_times_s[0] if run.fault_times_s else None
    lost = re.search(r"lost before t = ([\d.]+) s", run.doc.get("stop_reason") or "")
    if kind == "daq_loss" and lost:  # daq_loss keeps no record: the loss the watchdog named
        t_fault = float(lost.group(1))
    if t_fault is None:
        return "-"
    if run.doc["status"] == "completed":
        later = run.write_times_s[run.write_times_s >= t_fault - 0.05]
        return f"{later[0] - t_fault:.2f} (write done)" if len(later) else "-"
    return f"{run.sim_time_end_s - t_fault:.2f} (to the end)"


def link_counts(run: FaultRun) -> str:
    link = run.link
    return "/".join(str(link.get(k, "?")) for k in ("timeouts", "repeats", "resyncs", "reconnects"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transports", default=",".join(TRANSPORTS))
    parser.add_argument("--kinds", default=",".join(FAULTS))
    args = parser.parse_args()
    logging.disable(logging.CRITICAL)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    header = ("transport", "fault", "status (stop reason)", "safe", "missing", "margins vs none",
              "recover ECU s", "link t/r/s/c", "wall s")
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    for transport in args.transports.split(","):
        reference: FaultRun | None = None
        packets_per_sample = 1.0
        for kind in [None, *args.kinds.split(",")]:
            start = time.monotonic()
            with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
                try:
                    with contextlib.redirect_stderr(io.StringIO()):
                        run = run_one(transport, kind, Path(tmp))
                except Exception as exc:  # noqa: BLE001 - a row, not the end of the matrix
                    print(f"{transport} | {kind or 'none'} | ERROR {type(exc).__name__}: {exc}")
                    traceback.print_exc(limit=3)
                    continue
            wall_s = time.monotonic() - start
            if kind is None:
                reference = run
                packets_per_sample = run.daq_packets_sent / run.samples if run.samples else 1.0
            reason = run.doc.get("stop_reason")
            status = run.doc["status"] + (f" ({reason[:160]})" if reason else "")
            safe = "yes" if run.safe_state_verified else ("nothing written" if run.doc.get(
                "calibration_final") is None else "NO")
            print(" | ".join((transport, kind or "none", status, safe, missing_samples(run, packets_per_sample),
                              margin_difference(run, reference), recovery_s(kind, run), link_counts(run),
                              f"{wall_s:.1f}")), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
