"""A fake ECU port for the sweep's state machine: a closed loop in closed form, in milliseconds.

The loop is L(s) = P * exp(-s * delay) / (s * (1 + s * tau)); the fake streams the steady
state of Hw = osc / (1 + L) and Ch = -L * Hw at the oscillator's current period and
amplitude, with seeded noise, 10 samples of 10 ms per block, as fast as the sweep takes
them. Faults are attributes a test sets: refuse the period, fail the restore n times,
raise on a write, start with the oscillator on.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchctl.errors import CalibrationError, EcuTimeoutError, SafeStateError

HW, CH, PER_NOW, OSC = "Hw", "Ch", "PerNow", "Osc"
PERIOD, AMP, ENA, GAIN = "Per", "Amp", "Ena", "P"


@dataclass(frozen=True)
class Record:
    name: str
    physical: float
    raw_value: float
    ecu_time_s: float | None
    restore: bool = False


@dataclass(frozen=True)
class LinkCounts:
    timeouts: int = 0
    repeats: int = 0
    resyncs: int = 0
    reconnects: int = 0

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Reconnected:
    reset_detected: bool


@dataclass(frozen=True)
class Block:
    ecu_time_s: np.ndarray
    values: dict[str, np.ndarray]
    lost_samples: int = 0


@dataclass
class FakeEcu:
    """The fake's calibration memory and its faults."""

    values: dict[str, float] = field(default_factory=lambda: {PERIOD: 1.0, AMP: 0.0, ENA: 0.0, GAIN: 0.5})
    delay_s: float = 0.05
    tau_s: float = 0.1
    noise: float = 0.002
    ignore_period: bool = False
    restore_failures: int = 0
    write_fails_after: int | None = None
    on_write: Callable[[Any], None] | None = None
    extra: dict[str, Callable[[np.ndarray, FakeEcu], np.ndarray]] = field(default_factory=dict)
    writes: list[tuple[str, float]] = field(default_factory=list)
    restores: int = 0
    stamp_lag_s: float = 0.0  # a write's ECU time stamp this much after it landed (a slow read-back)
    period_zero_when_off: bool = False  # the period signal shows 0 with the oscillator off (as the simulator's)
    landed: list[tuple[str, float, float]] = field(default_factory=list)  # (name, value, ECU time it landed)

    def __post_init__(self) -> None:
        self._originals: dict[str, float] = {}
        self._lock = threading.Lock()
        self._t_s = 0.0
        self._running_period_s = self.values[PERIOD]
        self._rng = np.random.default_rng(7)
        self._stop = threading.Event()

    on_link_event: Callable[[str], None] | None = None
    reconnects: int = 0

    @property
    def link_stats(self) -> LinkCounts:
        return LinkCounts(reconnects=self.reconnects)

    def reconnect(self, timeout_s: float) -> Reconnected:
        self.reconnects += 1
        return Reconnected(False)

    # -- the port ------------------------------------------------------------------
    def read(self, name: str) -> float:
        with self._lock:
            return float(self.values[name])

    def unit(self, name: str) -> str:
        return ""

    def identity(self) -> dict[str, str | None]:
        return {"id": "fake ECU", "epk": None}

    def write(self, name: str, value: float, *, restore: bool = False) -> Record:
        if self.write_fails_after is not None and len(self.writes) >= self.write_fails_after and not restore:
            raise EcuTimeoutError(f"no answer writing {name}")
        with self._lock:
            self._originals.setdefault(name, self.values[name])
            self.values[name] = float(value)
            self.writes.append((name, float(value)))
            t = self._t_s
            self.landed.append((name, float(value), t))
        record = Record(name, float(value), float(value), t + self.stamp_lag_s, restore)
        if self.on_write is not None:
            self.on_write(record)
        return record

    def restore(self) -> list[Record]:
        self.restores += 1
        if self.restore_failures > 0:
            self.restore_failures -= 1
            raise SafeStateError("could not restore: P: no answer")
        records = [self.write(n, v, restore=True) for n, v in reversed(list(self._originals.items()))]
        for r in records:
            if self.values[r.name] != r.physical:
                raise CalibrationError(f"{r.name}: read-back differs")
        return records

    def start_daq(self, signals: Sequence[str], event: int | str, sink: Callable[[Any], None]) -> FakeStream:
        stream = FakeStream(self, sink)
        stream.start()
        return stream

    # -- the loop ------------------------------------------------------------------
    def period_writes(self) -> int:
        """How often the oscillator period was written so far."""
        return sum(1 for name, _ in self.writes if name == PERIOD)

    def loop(self, omega: float) -> complex:
        s = 1j * omega
        return complex(self.values[GAIN] * np.exp(-s * self.delay_s) / (s * (1 + s * self.tau_s)))

    def next_block(self, n: int = 10, dt_s: float = 0.01) -> Block:
        with self._lock:
            if not self.ignore_period:
                self._running_period_s = self.values[PERIOD]
            period_s = self._running_period_s
            amp = self.values[AMP] if self.values.get(ENA, 1.0) else 0.0
            t = self._t_s + dt_s * np.arange(1, n + 1)
            self._t_s = float(t[-1])
        w = 2 * np.pi / period_s
        lw = self.loop(w)
        hw_c = amp / (1 + lw)
        ch_c = -lw * hw_c
        phase = np.exp(1j * w * t)
        noise = self.noise * self._rng.standard_normal((2, n))
        values = {
            HW: (hw_c * phase).imag + noise[0],
            CH: (ch_c * phase).imag + noise[1],
            OSC: amp * np.sin(w * t),
            PER_NOW: np.full(n, 0.0 if self.period_zero_when_off and amp <= 0.0 else period_s),
        }
        values.update({name: f(t, self) for name, f in self.extra.items()})
        return Block(t, values)


class FakeStream:
    """Streams blocks to the sweep's sink, a few ahead at most."""

    def __init__(self, ecu: FakeEcu, sink: Callable[[Any], None]) -> None:
        self._ecu = ecu
        self._sink = sink
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.stopped = False

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.0005):
            self._sink(self._ecu.next_block())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.stopped = True


FAKE_PLAN = """\
name: fake
ecu:
  transport: {type: can, interface: virtual, channel: fake}
  symbols:
    - {name: P, address: 0x1000, dtype: F32, kind: calibration, lower: 0, upper: 5}
    - {name: Per, address: 0x100C, dtype: F32, kind: calibration, lower: 0.01, upper: 100}
    - {name: Amp, address: 0x1010, dtype: F32, kind: calibration, upper: 10}
    - {name: Ena, address: 0x1014, dtype: U8, kind: calibration}
    - {name: Hw, address: 0x2000, dtype: F32, kind: measurement}
    - {name: Ch, address: 0x2004, dtype: F32, kind: measurement}
    - {name: PerNow, address: 0x2008, dtype: F32, kind: measurement}
    - {name: Osc, address: 0x200C, dtype: F32, kind: measurement}
signals: {hw: Hw, ch: Ch, osc: Osc, period: PerNow, event: 10ms}
oscillator: {period: Per, amplitude: Amp, enable: Ena}
tunings:
  - {name: P=0.5, calibration: {P: 0.5}}
  - {name: P=1, calibration: {P: 1.0}}
frequencies:
  periods_s: [1.0, 0.5]
  amplitude: 1.0
  settle: {mode: adaptive, min_periods: 4, max_periods: 12, period_timeout_s: 1.0}
stop:
  min_gain_margin_db: null
  min_phase_margin_deg: null
output: {dir: out}
"""
