"""Configuration of the simulated ECU and plant.

A configuration is a tree of frozen dataclasses with defaults;
``SimConfig.from_mapping`` builds one from a (YAML) mapping and validates every
key and type, raising :class:`SimConfigError` with the dotted key path
(``noise.hw``, ``loop.num[1]``) and a did-you-mean for unknown keys.
``load_sim_config`` reads a YAML file; a top-level ``sim:`` key may wrap it.

Keys (see ``configs/sim-throttle.yaml`` for a commented example):

``model``            ``"throttle"`` (default) or ``"loop"``
``task_period_s``    period of the loop task, a multiple of the 1 ms base tick (0.01)
``speed``            simulated seconds per wall second for the threaded runner (20); in a
                     lockstep dry run (``pacing``) an upper bound
``seed``             seed of the measurement noise (fixed default: runs reproduce)
``noise``            measurement noise std: ``hw``, ``ch`` (signal units), ``air_charge``
                     (mg/stk, seen by the throttle model's controller), ``scale``
``nonlinear``        throttle nonlinearities: ``enabled``, ``limp_home``, ``asymmetry``,
                     ``friction`` (scale factors, 1.0 = nominal, 0 = off)
``throttle``         parameters of the throttle plant and controller (ThrottleParams)
``loop``             ``num``, ``den`` (descending powers of s), ``delay_s``
``gain_calibration`` name of the loop model's gain calibration (``loop_gain``)
``calibration``      boot values overriding the ECU's defaults, by calibration name
``seed_key``         CAL/PAG and DAQ locked until unlocked by seed & key (false)
``faults``           faults to inject, a list of ``{kind: ..., ...}`` (see ``sim.faults``)
``can_fd``           the dry run's XCP transport: CAN FD, MAX_CTO/MAX_DTO 64, one DAQ frame
                     per sample (true, default), or classic CAN, 8-byte frames (false)
``pacing``           the dry run's clock (``sim.lockstep``): ``lockstep`` (default), at most
                     0.3 s of ECU time ahead of the DAQ the sweep consumed, ``speed`` an
                     upper bound; or ``free_running``, ``speed`` against the wall clock,
                     capped to what the transport's DAQ stream sustains
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sim.faults import FaultSpec, FaultSpecError, parse_faults

MODELS = ("throttle", "loop")
BASE_TICK_S = 0.001
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\[\]]*$")


class SimConfigError(Exception):
    """The simulator's configuration is invalid.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    key : str, optional
        Dotted key path of the offending entry.
    file : str, optional
        The configuration file, when known.
    line : int, optional
        1-based line in ``file``.

    ``str()`` is ``"file:line: key: message"`` with the known parts.
    """

    def __init__(
        self, message: str, key: str | None = None, file: str | None = None, line: int | None = None
    ) -> None:
        self.message = message
        self.key = key
        self.file = file
        self.line = line
        place = f"{file}:{line}" if file and line else file
        prefix = "".join(f"{part}: " for part in (place, key) if part)
        super().__init__(prefix + message)


def _positive(value: float) -> bool:
    return value > 0.0


def _non_negative(value: float) -> bool:
    return value >= 0.0


def _check(predicate: typing.Callable[[float], bool], text: str) -> dict[str, Any]:
    return {"check": (predicate, text)}


_POS = _check(_positive, "must be > 0")
_NONNEG = _check(_non_negative, "must be >= 0")


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the measurement noise (white, Gaussian).

    ``hw`` and ``ch`` are added to the reported Hw and Ch (signal units, % for the
    throttle model); ``air_charge`` (mg/stk) to the air charge the throttle model's
    controller sees. All are multiplied by ``scale``.
    """

    hw: float = field(default=0.02, metadata=_NONNEG)
    ch: float = field(default=0.02, metadata=_NONNEG)
    air_charge: float = field(default=0.5, metadata=_NONNEG)
    scale: float = field(default=1.0, metadata=_NONNEG)


@dataclass(frozen=True)
class NonlinearConfig:
    """Switches and scale factors of the throttle model's nonlinearities.

    With ``enabled: false`` the plant is exactly the linear model the truth uses.
    ``limp_home`` scales the spring preload torque of equation (2), ``asymmetry``
    the open/close asymmetry (damping and manifold filling), ``friction`` the
    Coulomb friction of the valve; ``enabled`` also switches the servo's voltage
    saturation.
    """

    enabled: bool = True
    limp_home: float = field(default=1.0, metadata=_NONNEG)
    asymmetry: float = field(default=1.0, metadata=_NONNEG)
    friction: float = field(default=1.0, metadata=_NONNEG)


@dataclass(frozen=True)
class ThrottleParams:
    """Parameters of the throttle plant (servo, air path) and the ECU's controller.

    The servo follows equations (2) to (4) of the thesis in normalised units: the
    valve angle in % (0 = closed, 100 = wide open) and torques expressed as the
    angular acceleration they cause (%/s^2). The defaults give, with the thesis's
    Table 4 setup, the shape of its Table 6 (see ``sim.models.throttle``).

    Attributes
    ----------
    engine_speed_rpm, throttle_op_pct
        The operating point (1750 rpm, 19 % throttle); the air-charge request is
        what the plant draws at ``throttle_op_pct``.
    limp_home_pct, motor_gain_pct_s2_per_v, damping_per_s, spring_rate_per_s2
        theta0, b, a1 and a0 of the servo plant ``q'' = b V - a1 q' - a0 q``.
    preload_pct_s2, friction_pct_s2
        Spring preload Tp (equation 2) and Coulomb friction Fc (nonlinear).
    asymmetry_ratio
        r: damping ``a1 (1 - r)`` when opening, ``a1 (1 + r)`` when closing; the
        manifold fills with ``tau (1 - r/2)`` and empties with ``tau (1 + r/2)``.
    voltage_limit_v, substeps
        Servo voltage saturation; plant sub-steps per 1 ms tick.
    servo_kp_v_per_pct, servo_ki_v_per_pct_s, servo_kd_v_s_per_pct, servo_derivative_filter_s
        PID of the 1 ms position loop F1 (derivative on the measured angle, first
        order filtered), plus a feedforward of the nominal spring torque. Tuned
        soft: a closed-loop resonance near 20 rad/s (+6 dB).
    air_charge_gain_mg_per_pct, air_leak_pct, intake_time_constant_s, induction_delay_s
        Static flow map ``m = gain (theta - leak)`` (choked flow), manifold time
        constant at the engine speed, intake-to-measurement delay.
    pd_base_gain, integral_gain_per_s, integral_smoothing_s
        Base gain the P and D calibrations multiply; gain and output smoothing of
        the I-part (reference correction).
    model_gain_mg_per_pct, model_leak_pct, reference_time_constant_s
        The ECU's inverse throttle model (slightly off the plant's) and the time
        constant of the reference model that forms the dynamic target.
    """

    engine_speed_rpm: float = field(default=1750.0, metadata=_POS)
    throttle_op_pct: float = field(default=19.0, metadata=_POS)
    # servo plant, equation (4): theta'' = b V - a1 theta' - a0 (theta - theta0) - preload
    limp_home_pct: float = field(default=9.5, metadata=_POS)
    motor_gain_pct_s2_per_v: float = field(default=3000.0, metadata=_POS)
    damping_per_s: float = field(default=30.0, metadata=_POS)
    spring_rate_per_s2: float = field(default=400.0, metadata=_NONNEG)
    preload_pct_s2: float = field(default=2000.0, metadata=_NONNEG)
    friction_pct_s2: float = field(default=30.0, metadata=_NONNEG)
    asymmetry_ratio: float = field(default=0.3, metadata=_check(lambda v: 0.0 <= v < 1.0, "must be in [0, 1)"))
    voltage_limit_v: float = field(default=12.0, metadata=_POS)
    substeps: int = field(default=2, metadata=_check(lambda v: 1 <= v <= 50, "must be in 1..50"))
    # servo position controller F1 (1 ms task): PID plus spring feedforward
    servo_kp_v_per_pct: float = field(default=0.15, metadata=_NONNEG)
    servo_ki_v_per_pct_s: float = field(default=3.2, metadata=_NONNEG)
    servo_kd_v_s_per_pct: float = field(default=0.0004, metadata=_NONNEG)
    servo_derivative_filter_s: float = field(default=0.002, metadata=_NONNEG)
    # air path G2 at the engine speed above
    air_charge_gain_mg_per_pct: float = field(default=15.0, metadata=_POS)
    air_leak_pct: float = field(default=2.0, metadata=_NONNEG)
    intake_time_constant_s: float = field(default=0.056, metadata=_POS)
    induction_delay_s: float = field(default=0.034, metadata=_NONNEG)
    # ECU air-charge controller (10 ms task)
    pd_base_gain: float = field(default=0.245, metadata=_NONNEG)
    integral_gain_per_s: float = field(default=1.5, metadata=_NONNEG)
    integral_smoothing_s: float = field(default=0.3, metadata=_NONNEG)
    model_gain_mg_per_pct: float = field(default=14.0, metadata=_POS)
    model_leak_pct: float = field(default=2.5, metadata=_NONNEG)
    reference_time_constant_s: float = field(default=0.056, metadata=_POS)

    def __post_init__(self) -> None:
        op = self.throttle_op_pct
        if not op < 100.0:
            raise SimConfigError("must be < 100", key="throttle_op_pct")
        for name in ("air_leak_pct", "model_leak_pct"):
            if not getattr(self, name) < op:
                raise SimConfigError(f"must be below throttle_op_pct ({op:g})", key=name)


@dataclass(frozen=True)
class LoopParams:
    """A generic open loop ``L(s) = K num(s)/den(s) exp(-s delay_s)``.

    ``num`` and ``den`` are polynomial coefficients in descending powers of s;
    ``L`` must be strictly proper.
    """

    num: tuple[float, ...] = (1.0, 1.5)
    den: tuple[float, ...] = (0.0024, 0.11, 1.0, 0.0)
    delay_s: float = field(default=0.04, metadata=_NONNEG)


PACINGS = ("lockstep", "free_running")
"""The dry run's clock pacings (:mod:`sim.lockstep`)."""


@dataclass(frozen=True)
class SimConfig:
    """The whole simulator configuration (see the module docstring for the keys)."""

    model: str = "throttle"
    task_period_s: float = field(default=0.01, metadata=_POS)
    speed: float = field(default=20.0, metadata=_POS)
    seed: int = 20240601
    noise: NoiseConfig = NoiseConfig()
    nonlinear: NonlinearConfig = NonlinearConfig()
    throttle: ThrottleParams = ThrottleParams()
    loop: LoopParams = LoopParams()
    gain_calibration: str = "loop_gain"
    calibration: Mapping[str, float] = field(default_factory=dict)
    seed_key: bool = False
    faults: tuple[FaultSpec, ...] = field(default=(), metadata={"parse": parse_faults})
    can_fd: bool = True
    pacing: str = "lockstep"

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise SimConfigError(f"must be one of {', '.join(MODELS)}, not {self.model!r}", key="model")
        if self.pacing not in PACINGS:
            raise SimConfigError(f"must be one of {', '.join(PACINGS)}, not {self.pacing!r}", key="pacing")
        ticks = self.task_period_s / BASE_TICK_S
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            raise SimConfigError("must be a whole number of 1 ms ticks", key="task_period_s")
        if not _IDENT.match(self.gain_calibration):
            raise SimConfigError("must be a C identifier", key="gain_calibration")
        _check_loop(self.loop)
        object.__setattr__(self, "calibration", dict(self.calibration))

    @property
    def ticks_per_task(self) -> int:
        """Number of 1 ms base ticks per loop task."""
        return int(round(self.task_period_s / BASE_TICK_S))

    @classmethod
    def default(cls) -> SimConfig:
        """The default configuration: the throttle model."""
        return cls()

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> SimConfig:
        """Build and validate a configuration from a mapping.

        Parameters
        ----------
        mapping : mapping or None
            The configuration; a single top-level ``sim`` key may wrap it.

        Returns
        -------
        SimConfig

        Raises
        ------
        SimConfigError
            On an unknown key, a wrong type or a value out of range.
        """
        if mapping is None:
            return cls()
        if not isinstance(mapping, Mapping):
            raise SimConfigError(f"expected a mapping, got {type(mapping).__name__}")
        if set(mapping) == {"sim"}:
            inner = mapping["sim"]
            return cls.from_mapping({} if inner is None else inner)
        return _build(cls, mapping, "")

    def replace(self, **changes: Any) -> SimConfig:
        """A copy with some top-level fields replaced."""
        return dataclasses.replace(self, **changes)


MAX_LOOP_DELAY_S = 10.0


def _check_loop(loop: LoopParams) -> None:
    if loop.delay_s > MAX_LOOP_DELAY_S:
        raise SimConfigError(f"must be <= {MAX_LOOP_DELAY_S:g} s", key="loop.delay_s")
    num = list(loop.num)
    den = list(loop.den)
    while den and den[0] == 0.0:
        den.pop(0)
    while num and num[0] == 0.0:
        num.pop(0)
    if not den:
        raise SimConfigError("must have a nonzero coefficient", key="loop.den")
    if not num:
        raise SimConfigError("must have a nonzero coefficient", key="loop.num")
    if len(num) >= len(den):
        raise SimConfigError(
            "L(s) must be strictly proper: num needs a lower degree than den", key="loop.num"
        )


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _build(cls: type, mapping: Mapping[str, Any], path: str) -> Any:
    """Build dataclass ``cls`` from ``mapping``, validating keys and types."""
    if not isinstance(mapping, Mapping):
        raise SimConfigError(f"expected a mapping, got {type(mapping).__name__}", key=path or None)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, raw in mapping.items():
        key_path = _join(path, str(key))
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SimConfigError(f"unknown key{hint}", key=key_path)
        parse = fields[key].metadata.get("parse")
        value = _parsed(parse, raw, key_path) if parse else _convert(hints[key], raw, key_path)
        check = fields[key].metadata.get("check")
        if check is not None and not check[0](value):
            raise SimConfigError(f"{check[1]}, got {raw!r}", key=key_path)
        values[key] = value
    try:
        return cls(**values)
    except SimConfigError as exc:
        if path and exc.key:
            raise SimConfigError(exc.message, key=_join(path, exc.key)) from None
        raise


def _parsed(parse: typing.Callable[[Any], Any], raw: Any, key: str) -> Any:
    """A field with its own parser (``faults``): its errors name the full key."""
    try:
        return parse(raw)
    except FaultSpecError as exc:
        raise SimConfigError(exc.message, key=f"{key}{exc.key}") from None


def _convert(hint: Any, raw: Any, key: str) -> Any:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _build(hint, {} if raw is None else raw, key)
    if hint is bool:
        if not isinstance(raw, bool):
            raise SimConfigError(f"expected true or false, got {raw!r}", key=key)
        return raw
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise SimConfigError(f"expected an integer, got {raw!r}", key=key)
        return raw
    if hint is float:
        return _number(raw, key)
    if hint is str:
        if not isinstance(raw, str):
            raise SimConfigError(f"expected a string, got {raw!r}", key=key)
        return raw
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(raw, (list, tuple)):
            raise SimConfigError(f"expected a list of numbers, got {raw!r}", key=key)
        return tuple(_number(item, f"{key}[{i}]") for i, item in enumerate(raw))
    if origin in (Mapping, dict) or hint is Mapping:
        if raw is None:
            return {}
        if not isinstance(raw, Mapping):
            raise SimConfigError(f"expected a mapping of name: value, got {raw!r}", key=key)
        return {str(name): _number(value, f"{key}.{name}") for name, value in raw.items()}
    raise SimConfigError(f"unsupported type {hint!r}", key=key)  # pragma: no cover


def _number(raw: Any, key: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise SimConfigError(f"expected a number, got {raw!r}", key=key)
    value = float(raw)
    if not math.isfinite(value):
        raise SimConfigError(f"expected a finite number, got {raw!r}", key=key)
    return value


def load_sim_config(path: str | os.PathLike[str]) -> SimConfig:
    """Read and validate a YAML simulator configuration.

    Parameters
    ----------
    path : str or path-like
        The YAML file; a top-level ``sim:`` key may wrap the configuration.

    Returns
    -------
    SimConfig

    Raises
    ------
    SimConfigError
        If the file cannot be read or parsed, or the configuration is invalid; the
        error's ``file`` is the path (and the line where YAML reports one).
    """
    import yaml

    file = os.fspath(path)
    try:
        with open(file, encoding="utf-8") as handle:
            text = handle.read()
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except OSError as exc:
        raise SimConfigError(f"cannot read: {exc.strerror or exc}", file=file) from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise SimConfigError(problem, file=file, line=mark.line + 1 if mark else None) from exc
    try:
        return SimConfig.from_mapping(data)
    except SimConfigError as exc:
        wrapped = isinstance(data, Mapping) and set(data) == {"sim"}
        path_in_file = f"sim.{exc.key}" if wrapped and exc.key else exc.key
        raise SimConfigError(exc.message, key=exc.key, file=file, line=_yaml_line(root, path_in_file)) from None


_PATH_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _yaml_line(root: Any, key: str | None) -> int | None:
    """1-based line of the node at dotted ``key`` in a composed YAML tree (best effort)."""
    import yaml

    if root is None:
        return None
    node, line = root, root.start_mark.line + 1
    for name, index in _PATH_PART.findall(key or ""):
        if name and isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                if str(key_node.value) == name:
                    node, line = value_node, key_node.start_mark.line + 1
                    break
            else:
                return line
        elif index and isinstance(node, yaml.SequenceNode) and int(index) < len(node.value):
            node = node.value[int(index)]
            line = node.start_mark.line + 1
        else:
            return line
    return line
