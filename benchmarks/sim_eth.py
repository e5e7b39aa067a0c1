"""Sustained DAQ rate of ``python -m sim --eth`` over UDP and TCP on 127.0.0.1.

For each protocol and speed factor, one trial starts the simulator in its own process,
connects a bare XCP-on-Ethernet master (tests/sim_eth_support.py), starts one DAQ list
on the 1 ms event (timestamp + a 16-bit counter: one 7-byte packet per sample) and
one on the 10 ms event, and counts for ``--seconds`` of wall time:

* DAQ packets received per wall second, and simulated seconds per wall second reached
  (from the DAQ timestamps: the ECU's clock);
* packets lost: gaps in the slave's CTR (the UDP socket buffer overflowing, say);
* datagrams (UDP) or reads (TCP) per packet: how well packets are packed.

Speed 0 runs the simulator as fast as it can. Run::

    python benchmarks/sim_eth.py [--seconds 3] [--speeds 20,100,0]
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.ecu import SimulatedEcu
from tests.sim_eth_support import CONNECT, RawXcpEth, counter_samples, sim_process

MEMORY = SimulatedEcu().memory


@dataclass(frozen=True)
class Trial:
    protocol: str
    speed: float
    packets_per_s: float
    sim_s_per_wall_s: float
    lost: int
    packets_per_read: float


def _two_lists(client: RawXcpEth) -> None:
    """1 ms list (counter) and 10 ms list (counter), set up by hand like start_counter_daq."""
    fast, loop = MEMORY.symbol("OsTsk_ctr_1ms").address, MEMORY.symbol("OsTsk_ctr_LoopTask").address
    steps = [bytes((0xD6,)), struct.pack("<BBH", 0xD5, 0, 2)]
    steps += [struct.pack("<BBHB", 0xD4, 0, n, 1) for n in (0, 1)]
    steps += [struct.pack("<BBHBB", 0xD3, 0, n, 0, 1) for n in (0, 1)]
    for number, (address, event) in enumerate(((fast, 1), (loop, 0))):
        steps += [struct.pack("<BBHBB", 0xE2, 0, number, 0, 0), struct.pack("<BBBBI", 0xE1, 0xFF, 2, 0, address),
                  struct.pack("<BBHHBB", 0xE0, 0x10, number, event, 1, 0), struct.pack("<BBH", 0xDE, 1, number)]  # fmt: skip
    for step in steps:
        assert client.command(step).data[0] == 0xFF, step.hex(" ")


def trial(protocol: str, speed: float, seconds: float, directory: Path) -> Trial:
    with sim_process(directory, protocol, args=("--speed", f"{speed:g}")) as sim:
        client = RawXcpEth(protocol, sim.port)
        try:
            client.command(CONNECT)
            _two_lists(client)
            first = len(client.packets)
            started = time.monotonic()
            client.collect(seconds)
            elapsed = time.monotonic() - started
            client.command(bytes((0xDD, 0)))  # stop DAQ
        finally:
            client.close()
    packets = client.packets[first:]
    daq = [p for p in packets if not p.is_answer]
    stamps = [ts for ts, _ in counter_samples(daq)]
    ctrs = [p.ctr for p in client.packets]
    lost = sum((b - a - 1) & 0xFFFF for a, b in zip(ctrs, ctrs[1:]))
    reads = len({p.datagram for p in packets}) or 1
    sim_span_s = (max(stamps) - min(stamps)) / 1e6 if stamps else 0.0
    return Trial(protocol, speed, len(daq) / elapsed, sim_span_s / elapsed, lost, len(packets) / reads)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--speeds", default="20,100,0")
    args = parser.parse_args()
    speeds = [float(s) for s in args.speeds.split(",")]
    print(f"{'proto':5} {'speed':>6} {'DAQ packets/s':>14} {'sim s/wall s':>13} {'lost (CTR)':>11} {'packets/read':>13}")
    with tempfile.TemporaryDirectory() as directory:
        for protocol in ("udp", "tcp"):
            for speed in speeds:
                t = trial(protocol, speed, args.seconds, Path(directory))
                label = "max" if speed == 0 else f"{speed:g}"
                print(f"{t.protocol:5} {label:>6} {t.packets_per_s:14.0f} {t.sim_s_per_wall_s:13.1f} {t.lost:11d}"
                      f" {t.packets_per_read:13.2f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
