"""The simulated ECU: memory, tasks, oscillator and a plant model.

Time advances in base ticks of 1 ms (``step()``), counted as an integer so
``time_s`` and ``timestamp_us`` never drift. Each tick, in this order:

1. the plant advances one tick and the **1 ms task** runs (event channel 1,
   ``"1ms"``): for the throttle model the servo's position loop and the
   throttle-angle measurement;
2. every ``task_period_s`` (default 10 ms), the **loop task** runs (event
   channel 0, named after its period, ``"10ms"`` by default). It first reads
   its calibrations from memory, then computes Ch (the model's controller),
   runs the oscillator and forms ``Hw = Ch + osc``, which the servo follows
   until the next loop task; finally it publishes its measurements.

The first loop task runs at ``t = task_period_s``. ``step()`` returns the event
channels that fired in that tick, ascending; measurements are in memory when it
returns, stamped ``timestamp_us`` (the 1 ms task's are written lazily, when memory is
next read: ``EcuMemory.pending_write``; the bytes read are the same).

Calibrations are read by the loop task when it starts, so anything written
between two ``step()`` calls lands atomically at the next loop task. A
calibration value that is not finite (a NaN written over XCP, say) is ignored:
the task keeps the last good value. A finite value outside the symbol's
``[lower, upper]`` is clamped to the limit. Memory keeps what was written (a
read-back shows it); ``calibration_values()`` shows what the tasks use.

The reported Hw and Ch carry white measurement noise (``noise.hw``,
``noise.ch`` times ``noise.scale``), seeded by ``seed``; the loop itself runs on
the noise-free values (``hw``, ``ch``), apart from the noise the model feeds
its own controller (the throttle model's air-charge measurement).
"""

from __future__ import annotations

import difflib
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sim.config import BASE_TICK_S, SimConfig, SimConfigError
from sim.memory import EcuMemory, SymbolSpec, build_memory
from sim.models import model_class
from sim.models.base import PlantModel
from sim.oscillator import Oscillator
from sim.truth import DiscreteLoop, Truth, linearise, truth_from_loop

HW = "sVcAesHw_X_ThrTar"
CH = "sVcAesCh_X_ThrPosnTar"
OSC = "sVcAesCo_Z_Oscr"
OSC_PERIOD = "rVcAesCo_t_OscrPerd"
OSC_PERIOD_CAL = "cVcAesCo_t_OscrPerd"
OSC_AMPLITUDE_CAL = "cVcAesCo_X_OscrAmp"
OSC_ENABLE_CAL = "cVcAesCo_B_OscrEna"
ENGINE_SPEED = "nEng"
COUNTER_LOOP = "OsTsk_ctr_LoopTask"
COUNTER_FAST = "OsTsk_ctr_1ms"

LOOP_CHANNEL = 0
FAST_CHANNEL = 1


@dataclass(frozen=True)
class EcuEvent:
    """An XCP event channel: a task that updates measurements."""

    channel: int
    name: str
    period_s: float


def _event_name(period_s: float) -> str:
    ms = period_s * 1000.0
    return f"{int(round(ms))}ms" if abs(ms - round(ms)) < 1e-9 else f"{ms:g}ms"


def core_symbol_specs(config: SimConfig, loop_event: str, unit: str, limits: tuple[float, float]) -> list[SymbolSpec]:
    """The symbols every model shares: Hw, Ch, the oscillator, speed and task counters."""
    low, high = limits
    return [
        SymbolSpec(OSC_PERIOD_CAL, "F32", "calibration", 1.0, "s", 2.0 * config.task_period_s, 100.0,
                   description="Oscillator period"),
        SymbolSpec(OSC_AMPLITUDE_CAL, "F32", "calibration", 0.0, unit, 0.0, 10.0,
                   description="Oscillator amplitude"),
        SymbolSpec(OSC_ENABLE_CAL, "U8", "calibration", 0.0, "-", 0.0, 1.0,
                   description="Oscillator enable (0 = off, 1 = on)"),
        SymbolSpec(HW, "F32", "measurement", 0.0, unit, low, high, event=loop_event,
                   description="Superimposed control signal to the throttle servo loop (Hw = Ch + osc)"),
        SymbolSpec(CH, "F32", "measurement", 0.0, unit, low, high, event=loop_event,
                   description="The original control signal to the throttle servo loop (Ch)"),
        SymbolSpec(OSC, "F32", "measurement", 0.0, unit, -10.0, 10.0, event=loop_event,
                   description="Oscillator output"),
        SymbolSpec(OSC_PERIOD, "F32", "measurement", 0.0, "s", 0.0, 100.0, event=loop_event,
                   description="Oscillator period in effect (0 = oscillator off)"),
        SymbolSpec(ENGINE_SPEED, "F32", "measurement", config.throttle.engine_speed_rpm, "rpm", 0.0, 8000.0,
                   event=loop_event, description="Engine speed"),
        SymbolSpec(COUNTER_LOOP, "U32", "measurement", 0.0, "-", 0.0, 4294967295.0, event=loop_event,
                   description="Loop task activation counter"),
        SymbolSpec(COUNTER_FAST, "U32", "measurement", 0.0, "-", 0.0, 4294967295.0, event="1ms",
                   description="1 ms task activation counter"),
    ]


class _CalibrationReader:
    """Reads calibrations from memory at a task start and sanitises them."""

    def __init__(self, memory: EcuMemory, names: Sequence[str]) -> None:
        self._memory = memory
        self._entries = []
        self.values: dict[str, float] = {}
        for name in names:
            sym = memory.symbol(name)
            self._entries.append((name, memory.getter(name), sym.lower, sym.upper))
        self._generation = -1
        self.refresh()

    def sanitised(self) -> dict[str, float]:
        """What the next task would use, without changing ``values``."""
        out = dict(self.values)
        for name, get, low, high in self._entries:
            value = get()
            if not math.isfinite(value):
                continue
            out[name] = low if value < low else high if value > high else value
        return out

    def refresh(self) -> bool:
        """Re-read memory if it changed since the last call; True if it did."""
        generation = self._memory.calibration_generation
        if generation == self._generation:
            return False
        self._generation = generation
        self.values = self.sanitised()
        return True


class SimulatedEcu:
    """A simulated engine ECU with its plant (see the module docstring).

    Not thread-safe: one thread steps it and accesses its memory (the runner's).

    Parameters
    ----------
    config : SimConfig, optional
        The configuration; default ``SimConfig.default()`` (the throttle model).

    Attributes
    ----------
    memory : EcuMemory
        Calibration and measurement RAM.
    events : tuple of EcuEvent
        Event channel 0 = the loop task, 1 = the 1 ms task.
    model : PlantModel
        The plant model (``config.model``).
    oscillator : Oscillator
        The oscillator run by the loop task.
    hw, ch : float
        Noise-free Hw and Ch of the last loop task (memory holds them with noise).

    Raises
    ------
    SimConfigError
        If ``config.calibration`` names an unknown calibration or a value outside
        its limits, or the model rejects its parameters.
    """

    base_tick_s: float = BASE_TICK_S

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config if config is not None else SimConfig.default()
        cls = model_class(self.config.model)
        self._model_cls = cls
        self._ticks_per_task = self.config.ticks_per_task
        loop_name = _event_name(self.config.task_period_s)
        self.events: tuple[EcuEvent, ...] = (
            EcuEvent(LOOP_CHANNEL, loop_name, self.config.task_period_s),
            EcuEvent(FAST_CHANNEL, "1ms", BASE_TICK_S),
        )
        specs = core_symbol_specs(self.config, loop_name, cls.signal_unit, cls.signal_limits)
        specs += [
            spec if spec.event is None or spec.event == "1ms" else _with_event(spec, loop_name)
            for spec in cls.symbol_specs(self.config)
        ]
        self.memory: EcuMemory = build_memory(specs)
        self._apply_boot_overrides()
        self.memory.calibration_generation = 0
        self._rng = random.Random(self.config.seed)
        try:
            self.model: PlantModel = cls(self.config, rng=random.Random(self.config.seed + 1))
        except ValueError as exc:  # parameters the model cannot run with
            raise SimConfigError(str(exc), key=self.config.model) from None
        self._model_cal_names = cls.calibration_names(self.config)
        self._cal = _CalibrationReader(
            self.memory, (OSC_PERIOD_CAL, OSC_AMPLITUDE_CAL, OSC_ENABLE_CAL, *self._model_cal_names)
        )
        self.model.apply_calibration(self._cal.values)
        self.oscillator = Oscillator(self.config.task_period_s)
        noise = self.config.noise
        self._sigma_hw = noise.hw * noise.scale
        self._sigma_ch = noise.ch * noise.scale
        self._tick = 0
        self._loop_count = 0
        self.ch = self.hw = self.model.hw_operating_point
        mem = self.memory
        self._set_loop = (mem.setter(HW), mem.setter(CH), mem.setter(OSC), mem.setter(OSC_PERIOD),
                          mem.raw_setter(COUNTER_LOOP))
        self._set_fast_counter = mem.raw_setter(COUNTER_FAST)
        self._fast_setters = tuple(mem.setter(n) for n in cls.fast_measurements)
        self._write_fast = self._publish_fast  # bound once: step() leaves it pending every tick
        self._loop_setters = tuple(mem.setter(n) for n in cls.loop_measurements)
        self._publish_loop(0.0)  # memory is consistent from power-on
        for setter, value in zip(self._loop_setters, self.model.loop_outputs()):
            setter(value)
        for setter, value in zip(self._fast_setters, self.model.fast_outputs()):
            setter(value)

    # -- construction helpers ------------------------------------------------------
    def _apply_boot_overrides(self) -> None:
        for name, value in self.config.calibration.items():
            key = f"calibration.{name}"
            if name not in self.memory:
                close = difflib.get_close_matches(name, self.memory.names("calibration"), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise SimConfigError(f"no such calibration{hint}", key=key)
            sym = self.memory.symbol(name)
            if sym.kind != "calibration":
                raise SimConfigError("is a measurement, not a calibration", key=key)
            if not sym.lower <= value <= sym.upper:
                raise SimConfigError(f"{value:g} outside the limits [{sym.lower:g}, {sym.upper:g}]", key=key)
            self.memory.set(name, value)

    # -- time ------------------------------------------------------------------------
    @property
    def tick(self) -> int:
        """Number of base ticks since power-on."""
        return self._tick

    @property
    def time_s(self) -> float:
        """Simulated time since power-on (s)."""
        return self._tick * BASE_TICK_S

    @property
    def timestamp_us(self) -> int:
        """Simulated clock in microseconds (unbounded)."""
        return self._tick * 1000

    # -- running -----------------------------------------------------------------------
    def step(self) -> tuple[int, ...]:
        """Advance one base tick (1 ms) and run the tasks that are due.

        Returns
        -------
        tuple of int
            The event channels that fired, ascending: ``(1,)`` or ``(0, 1)``.
        """
        self._tick = tick = self._tick + 1
        self.model.fast_task(self.hw)
        self.memory.pending_write = self._write_fast  # written when memory is next read
        if tick % self._ticks_per_task:
            return (FAST_CHANNEL,)
        self._loop_task()
        return (LOOP_CHANNEL, FAST_CHANNEL)

    def fast_ticks_to_loop(self) -> int:
        """Base ticks that would run the 1 ms task only before the next loop task (0 to ``ticks_per_task - 1``)."""
        return self._ticks_per_task - 1 - self._tick % self._ticks_per_task

    def step_fast(self, count: int) -> None:
        """``count`` calls of :meth:`step` that run the 1 ms task only, as one call.

        Memory afterwards holds what it would after the last of them (the 1 ms task's
        measurements are published lazily either way); nothing is observable between
        them, so use it only where nothing needs to be (no DAQ list on the 1 ms event,
        no command in between). The model runs them in one loop
        (:meth:`~sim.models.base.PlantModel.fast_ticks`).

        Raises
        ------
        ValueError
            If one of the ticks would run the loop task (``count`` >
            :meth:`fast_ticks_to_loop`) or ``count`` is negative.
        """
        if not 0 <= count <= self.fast_ticks_to_loop():
            raise ValueError(f"{count} ticks would reach the loop task ({self.fast_ticks_to_loop()} before it)")
        if count:
            self._tick += count
            self.model.fast_ticks(self.hw, count)
            self.memory.pending_write = self._write_fast

    def _publish_fast(self) -> None:
        """Write the 1 ms task's measurements of the last tick (what ``step`` leaves pending)."""
        self._set_fast_counter(self._tick & 0xFFFF_FFFF)
        for setter, value in zip(self._fast_setters, self.model.fast_outputs()):
            setter(value)

    def run(self, duration_s: float) -> None:
        """Step for ``duration_s`` of simulated time (rounded to whole ticks)."""
        for _ in range(int(round(duration_s / BASE_TICK_S))):
            self.step()

    def _loop_task(self) -> None:
        cal = self._cal
        if cal.refresh():
            self.model.apply_calibration(cal.values)
        values = cal.values
        ch = self.model.loop_task()
        osc = self.oscillator.step(
            values[OSC_ENABLE_CAL] >= 0.5, values[OSC_AMPLITUDE_CAL], values[OSC_PERIOD_CAL]
        )
        self.ch = ch
        self.hw = ch + osc
        self._loop_count += 1
        self._publish_loop(osc)
        for setter, value in zip(self._loop_setters, self.model.loop_outputs()):
            setter(value)

    def _publish_loop(self, osc: float) -> None:
        gauss = self._rng.gauss
        hw, ch = self.hw, self.ch
        if self._sigma_hw > 0.0:
            hw += gauss(0.0, self._sigma_hw)
        if self._sigma_ch > 0.0:
            ch += gauss(0.0, self._sigma_ch)
        set_hw, set_ch, set_osc, set_period, set_count = self._set_loop
        set_hw(hw)
        set_ch(ch)
        set_osc(osc)
        set_period(self.oscillator.period_s)
        set_count(self._loop_count & 0xFFFF_FFFF)

    # -- inspection ------------------------------------------------------------------
    def calibration_values(self) -> dict[str, float]:
        """The sanitised calibration values the next loop task will use, by name."""
        return self._cal.sanitised()

    def linear_loop(self) -> DiscreteLoop:
        """The linear step map of the loop for the current calibration (see ``sim.truth``)."""
        model = self._model_cls(self.config, linear=True)
        model.apply_calibration(self._cal.sanitised())
        n_fast = self._ticks_per_task

        def step_period(hw: float) -> float:
            model.fast_ticks(hw, n_fast)
            return model.loop_task()

        return linearise(
            model.get_state, model.set_state, step_period, model.hw_operating_point, self.config.task_period_s
        )

    def truth(self, omega_rad_s: Sequence[float] | np.ndarray | None = None) -> Truth:
        """Exact frequency response and margins of ``L = -Ch/Hw`` for the current calibration.

        Parameters
        ----------
        omega_rad_s : array_like, optional
            Frequencies of the response; default a log grid up to Nyquist.

        Returns
        -------
        Truth
        """
        return truth_from_loop(self.linear_loop(), omega_rad_s)


def _with_event(spec: SymbolSpec, event: str) -> SymbolSpec:
    return replace(spec, event=event)
