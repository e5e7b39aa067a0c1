"""Cost of the raw MDF4 recording (benchctl.recording.mdf_writer).

Three measurements:

1. sustained throughput: 4 F32 signals appended as fast as possible in blocks of
   10 / 100 / 1000 samples, with the default 0.5 s flush interval (real fsyncs);
2. overhead at bench rates, paced in real time: 10 ms DAQ at simulator speed 20
   (2000 samples/s, a block of 20 every 10 ms) and 1 ms DAQ at speed 1 (1000 samples/s,
   a block of 10 every 10 ms), plus 10 calibration writes/s: CPU fraction of one core
   used by the recorder, and the longest append (the one that flushed);
3. for comparison, what one flush would cost if done with asammdf ``MDF.append`` +
   ``MDF.save`` (the whole file rewritten every time), at growing file sizes.

Run: ``python benchmarks/recording_overhead.py [--seconds 5]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchctl.recording.mdf_writer import MdfRecorder, SignalSpec

SPECS = [SignalSpec(f"s{k}", "V", "F32") for k in range(4)]


def _block(start: int, n: int, dt_s: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    index = np.arange(start, start + n)
    values = {f"s{k}": np.sin(0.01 * index + k).astype(np.float32) for k in range(4)}
    return index * dt_s, values


def throughput(directory: Path, block: int, seconds: float, max_samples: int = 4_000_000) -> None:
    """Append as fast as possible for ``seconds`` (at most ``max_samples``); print samples/s."""
    blocks = [_block(i * block, block, 0.001) for i in range(64)]
    path = directory / f"throughput_{block}.mf4"
    rec = MdfRecorder(path, SPECS, overwrite=True)
    n = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - wall0 < seconds and n < max_samples:
        t, values = blocks[(n // block) % 64]
        rec.append_samples(t + (n // (64 * block)) * 64 * block * 0.001, values)
        n += block
    rec.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    size_mb = path.stat().st_size / 1e6
    print(
        f"  block {block:5d}: {n / wall:12,.0f} samples/s wall, "
        f"{n / cpu:12,.0f} samples/s CPU  ({n:,} samples, {size_mb:.1f} MB)"
    )


def paced(directory: Path, label: str, rate_hz: float, seconds: float) -> None:
    """Real-time paced recording at ``rate_hz``; print CPU fraction and worst append."""
    period_s = 0.010
    block = round(rate_hz * period_s)
    path = directory / f"paced_{block}.mf4"
    rec = MdfRecorder(path, SPECS, overwrite=True)
    ticks = round(seconds / period_s)
    worst_s = 0.0
    busy_cpu = 0.0
    start = time.perf_counter()
    cpu0 = time.process_time()
    for tick in range(ticks):
        t, values = _block(tick * block, block, 1.0 / rate_hz)
        c0, w0 = time.process_time(), time.perf_counter()
        rec.append_samples(t, values)
        if tick % 10 == 0:
            rec.log_write(float(t[-1]), "Kp", tick, tick * 0.01)
        worst_s = max(worst_s, time.perf_counter() - w0)
        busy_cpu += time.process_time() - c0
        next_s = start + (tick + 1) * period_s
        time.sleep(max(0.0, next_s - time.perf_counter()))
    rec.close()
    wall = time.perf_counter() - start
    total_cpu = time.process_time() - cpu0
    print(
        f"  {label}: {rate_hz:.0f} samples/s, block {block}: recorder CPU "
        f"{busy_cpu / wall:.2%} of a core ({busy_cpu / wall * 1e3:.1f} ms per second), "
        f"whole loop {total_cpu / wall:.2%}; worst append {worst_s * 1e3:.1f} ms"
    )


def asammdf_rewrite(directory: Path, sizes: list[int]) -> None:
    """Time one ``MDF.append`` + ``save`` of a whole file of ``n`` samples of 4 F32."""
    from asammdf import MDF, Signal

    for n in sizes:
        t, values = _block(0, n, 0.0005)
        mdf = MDF(version="4.10")
        mdf.append([Signal(v, t, name=k) for k, v in values.items()])
        w0 = time.perf_counter()
        mdf.save(directory / "asammdf.mf4", overwrite=True)
        elapsed = time.perf_counter() - w0
        mdf.close()
        minutes = n / 2000 / 60
        print(f"  {n:9,d} samples (~{minutes:5.1f} min at 2000/s): "
              f"one save {elapsed * 1e3:8.1f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="duration of each run, s")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="benchctl-rec-") as tmp:
        directory = Path(tmp)
        print("1. sustained throughput, 4 x F32, flush every 0.5 s:")
        for block in (10, 100, 1000):
            throughput(directory, block, args.seconds)
        print("2. overhead at bench rates (real-time paced, 10 cal writes/s):")
        paced(directory, "10 ms DAQ x speed 20", 2000.0, args.seconds)
        paced(directory, "1 ms DAQ x speed 1 ", 1000.0, args.seconds)
        print("3. asammdf MDF.append + save, the whole file per flush (what we avoid):")
        asammdf_rewrite(directory, [12_000, 120_000, 1_200_000])


if __name__ == "__main__":
    main()
