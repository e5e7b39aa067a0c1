"""How fast a free-running dry run may run the simulator: DAQ frames per sample of the transport.

A dry run's simulator runs in **lockstep** by default (``sim.pacing: lockstep``,
:mod:`sim.lockstep`): its clock leads the ECU time the sweep has consumed by at most
:func:`~benchctl.sweep.wiring.lockstep_timing`'s lead (0.09 s for a 10 ms task) and runs
at real time beyond it, so nothing
piles up in the DAQ stream whatever the speed, and a host latency costs at most the lead
plus itself in ECU time, as on a real bench. The plan's ``sim.speed`` (or ``--speed``) is
then only an upper bound and this module does not apply: the speed it reaches is what
the host's CPU allows (one process, one GIL: simulator, pyxcp, sweep).

This module paces the **free-running** clock (``sim.pacing: free_running``): ``speed``
simulated seconds per wall second, whatever the sweep does. The dry run's master (pyxcp)
shares one process, and one GIL, with the simulated ECU and the sweep. What it can
ingest is bounded by DAQ *frames* per wall second (each frame is one python-can message,
one listener wake-up, one decoder call) and by DAQ *samples* per wall second (one
``on_daq_list`` callback, the consumer thread, the estimators and the recorder per
sample). The frames a sample takes depend on the transport: pyxcp packs the signals into
ODTs of at most MAX_DTO - 1 bytes (one PID byte), the first ODT also carrying the 4-byte
timestamp, and never splits a signal across ODTs.

* Classic CAN (MAX_DTO 8): the timestamp leaves 3 bytes in the first ODT, so a 4-byte
  signal never fits there: ``1 + n`` frames for n F32 signals (7 for static-waves-2).
* CAN FD (MAX_DTO 64): 59 bytes after PID and timestamp: up to 14 F32 signals in one
  frame, 1 frame per sample for static-waves-2; then the samples budget bounds the
  speed (40x), not the frames (90x).

:func:`frames_per_sample` mirrors pyxcp's packing (first fit by decreasing size) and
:func:`max_dry_run_speed` turns the two budgets into a speed factor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

DAQ_PID_BYTES = 1
DAQ_TIMESTAMP_BYTES = 4

MAX_FRAMES_PER_S = 9000.0
"""DAQ frames per wall second pyxcp ingests in a dry run's process (classic CAN).

pyxcp takes about 21 us per frame in one process (facts file); with the simulator and
the sweep on the same GIL about 9000 frames/s are sustained without loss
(``benchmarks/sim_speed.py``). On a real bench the bus itself is the limit.
"""

MAX_SAMPLES_PER_S = 4000.0
"""DAQ samples per wall second a dry run asks for, whatever the frames: 40x for a 10 ms
event. The simulator with a pyxcp master over CAN FD costs 13 ms CPU per simulated
second (``benchmarks/sim_speed.py``: 40x sustained, nothing lost), the whole dry run
about 20 ms (sweep, estimators, recorder, watchdogs). Faster, the host's latencies
between two points (file writes and fsyncs, XCP round trips, each waiting for the GIL)
are multiplied by the speed into bench time: static-waves-2 took 987 s of bench time
at 40x, 1106 s at 50x and 1167 s at 60x, in about the same wall time (31-32 s, on a
loaded 2-core machine). Free-running only: the lockstep clock waits for the sweep
instead, and needs no such cap."""

MAX_SPEED = 80.0
"""Never run a free-running simulator faster: each point's settle decisions and
calibration writes take host time the ECU's clock must not outrun by much (a write lands
``speed`` times later in ECU time than in wall time). The lockstep clock bounds that by
its lead instead."""


@dataclass(frozen=True)
class DryRunSpeed:
    """The speed a dry run will run at, and why.

    Attributes
    ----------
    speed : float
        Simulated seconds per wall second.
    capped : bool
        The requested speed was lowered to ``speed``.
    frames_per_sample : int
        DAQ frames one sample of the plan's signals takes on the transport.
    transport : str
        ``"CAN FD"`` or ``"classic CAN"``.
    limit : str
        What bounds the speed: ``"frames"``, ``"samples"`` or ``"maximum"``.
    """

    speed: float
    capped: bool
    frames_per_sample: int
    transport: str
    limit: str


def frames_per_sample(signal_bytes: Sequence[int], max_dto: int, timestamp_bytes: int = DAQ_TIMESTAMP_BYTES) -> int:
    """DAQ frames (ODTs) pyxcp needs for one sample of ``signal_bytes``.

    Parameters
    ----------
    signal_bytes : sequence of int
        Size of each signal in bytes.
    max_dto : int
        MAX_DTO of the session (8 classic CAN, 64 CAN FD).
    timestamp_bytes : int
        Timestamp in the first ODT (0 without).

    Returns
    -------
    int
        ODTs per sample; the first ODT is counted even when only the timestamp fits in it.

    Raises
    ------
    ValueError
        If a signal is larger than one ODT can carry.
    """
    capacity = max_dto - DAQ_PID_BYTES
    if any(size > capacity for size in signal_bytes):
        raise ValueError(f"a signal of {max(signal_bytes)} bytes does not fit in a {max_dto}-byte DTO")
    free = [capacity - timestamp_bytes]  # the first ODT carries the timestamp
    for size in sorted(signal_bytes, reverse=True):
        for i, room in enumerate(free):
            if size <= room:
                free[i] -= size
                break
        else:
            free.append(capacity - size)
    return len(free)


def max_dry_run_speed(signal_bytes: Sequence[int], task_period_s: float, *, fd: bool,
                      requested: float | None = None) -> DryRunSpeed:
    """The highest free-running simulator speed whose DAQ stream the dry run's pyxcp ingests.

    Not used in lockstep (the default pacing), where the clock waits for the sweep.

    Parameters
    ----------
    signal_bytes : sequence of int
        Size of each streamed signal in bytes.
    task_period_s : float
        Period of the DAQ event (the loop task), simulated seconds.
    fd : bool
        CAN FD (MAX_DTO 64) or classic CAN (MAX_DTO 8).
    requested : float, optional
        The speed asked for; None or inf: as fast as allowed.

    Returns
    -------
    DryRunSpeed
    """
    frames = frames_per_sample(signal_bytes, 64 if fd else 8)
    samples_per_sim_s = 1.0 / task_period_s
    bounds = {
        "frames": MAX_FRAMES_PER_S / (frames * samples_per_sim_s),
        "samples": MAX_SAMPLES_PER_S / samples_per_sim_s,
        "maximum": MAX_SPEED,
    }
    limit = min(bounds, key=bounds.__getitem__)
    top = bounds[limit]
    want = top if requested is None else float(requested)
    capped = want > top
    return DryRunSpeed(speed=min(want, top), capped=capped, frames_per_sample=frames,
                       transport="CAN FD" if fd else "classic CAN", limit=limit)
