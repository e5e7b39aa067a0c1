"""The generated A2L loads in pya2ldb and reads back exactly the simulator's memory map."""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from sim.a2l import A2L_DATATYPES, render_a2l, write_a2l
from sim.config import SimConfig
from sim.ecu import SimulatedEcu
from sim.xcp.can_transport import CanIds

_hooks = sys.excepthook, sys.displayhook
import pya2l  # noqa: E402
import pya2l.model as a2l_model  # noqa: E402
from pya2l.api import inspect as a2l_inspect  # noqa: E402

sys.excepthook, sys.displayhook = _hooks

MODELS = {"throttle": {}, "loop": {"model": "loop", "loop": {"num": [2.0], "den": [0.05, 1.0, 0.0]}}}
RAW_PROBES = (0.0, 1.0, 250.0, -3.0)


@dataclass
class Loaded:
    ecu: SimulatedEcu
    session: object
    path: Path


@pytest.fixture(scope="module", params=sorted(MODELS))
def loaded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Loaded:
    ecu = SimulatedEcu(SimConfig.from_mapping(MODELS[request.param]))
    path = write_a2l(ecu, tmp_path_factory.mktemp("a2l") / f"{request.param}.a2l", can_ids=CanIds(0x7E0, 0x7E1))
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    sys.excepthook, sys.displayhook = _hooks
    return Loaded(ecu, session, path)


def _conversion_errors(name: str, compu, factor: float, offset: float) -> list[str]:
    errors = []
    expected_type = "IDENTICAL" if (factor, offset) == (1.0, 0.0) else "LINEAR"
    if compu.conversionType != expected_type:
        errors.append(f"{name}: conversion {compu.conversionType}, expected {expected_type}")
    for raw in RAW_PROBES:
        physical = float(compu.int_to_physical(raw))
        if not math.isclose(physical, factor * raw + offset, rel_tol=1e-12, abs_tol=1e-12):
            errors.append(f"{name}: raw {raw} -> {physical}, expected {factor * raw + offset}")
    return errors


def test_every_measurement_reads_back(loaded: Loaded) -> None:
    symbols = [s for s in loaded.ecu.memory.symbols if s.kind == "measurement"]
    names = {m.name for m in loaded.session.query(a2l_model.Measurement).all()}
    assert names == {s.name for s in symbols}
    errors: list[str] = []
    for symbol in symbols:
        m = a2l_inspect.Measurement(loaded.session, symbol.name)
        got = (m.datatype, m.ecuAddress, m.lowerLimit, m.upperLimit, m.compuMethod.unit)
        want = (A2L_DATATYPES[symbol.dtype], symbol.address, symbol.lower, symbol.upper, symbol.unit)
        if got != want:
            errors.append(f"{symbol.name}: {got} != {want}")
        errors += _conversion_errors(symbol.name, m.compuMethod, symbol.factor, symbol.offset)
    assert not errors, "\n".join(errors)


def test_every_calibration_reads_back(loaded: Loaded) -> None:
    symbols = [s for s in loaded.ecu.memory.symbols if s.kind == "calibration"]
    names = {c.name for c in loaded.session.query(a2l_model.Characteristic).all()}
    assert names == {s.name for s in symbols}
    errors: list[str] = []
    for symbol in symbols:
        c = a2l_inspect.Characteristic(loaded.session, symbol.name)
        got = (c.type, c.address, c.deposit.fncValues.data_type, c.lowerLimit, c.upperLimit, c.compuMethod.unit)
        want = ("VALUE", symbol.address, A2L_DATATYPES[symbol.dtype], symbol.lower, symbol.upper, symbol.unit)
        if got != want:
            errors.append(f"{symbol.name}: {got} != {want}")
        errors += _conversion_errors(symbol.name, c.compuMethod, symbol.factor, symbol.offset)
    assert not errors, "\n".join(errors)


def test_xcp_if_data_describes_events_and_can_ids(loaded: Loaded) -> None:
    module = loaded.session.query(a2l_model.Module).first()
    (xcp,) = [entry["XCP"] for entry in loaded.session.parse_ifdata(module.if_data) if "XCP" in entry]
    blocks = {key: value for part in xcp for key, value in part.items()}
    protocol, daq, can_params = blocks["PROTOCOL_LAYER"], blocks["DAQ"], blocks["XCP_ON_CAN"][0][1]
    assert protocol[8:12] == [8, 8, "BYTE_ORDER_MSB_LAST", "ADDRESS_GRANULARITY_BYTE"]
    assert daq[0] == "DYNAMIC" and daq[2] == len(loaded.ecu.events)
    options = daq[-1]
    assert options["TIMESTAMP_SUPPORTED"] == [1, "SIZE_DWORD", "UNIT_1US"]
    events = {(e[2], e[0], e[5], e[6]) for e in options["EVENT"]}
    assert events == {(e.channel, e.name, round(e.period_s * 1000), 6) for e in loaded.ecu.events}
    assert (can_params["CAN_ID_MASTER"], can_params["CAN_ID_SLAVE"]) == (0x7E0, 0x7E1)


def test_measurements_name_their_event_channel(loaded: Loaded) -> None:
    channels = {event.name: event.channel for event in loaded.ecu.events}
    text = loaded.path.read_text(encoding="latin-1")
    for symbol in loaded.ecu.memory.symbols:
        if symbol.kind != "measurement" or symbol.event is None:
            continue
        block = re.search(rf"/begin MEASUREMENT {re.escape(symbol.name)} .*?/end MEASUREMENT", text, re.S)
        assert block is not None
        assert f"FIXED_EVENT_LIST EVENT {channels[symbol.event]} " in block.group(0), symbol.name


def test_extended_can_ids_carry_the_29_bit_flag() -> None:
    text = render_a2l(SimulatedEcu(), can_ids=CanIds(0x18DA00F1, 0x18DAF100, extended=True))
    assert "CAN_ID_MASTER 0x98DA00F1" in text and "CAN_ID_SLAVE 0x98DAF100" in text


class _FakeMemory:
    def __init__(self, symbols, template) -> None:
        self.symbols = tuple(symbols)
        self.calibration_range = template.calibration_range
        self.measurement_range = template.measurement_range


class _FakeEcu:
    def __init__(self, symbols, template: SimulatedEcu) -> None:
        self.memory = _FakeMemory(symbols, template.memory)
        self.events = template.events


@pytest.mark.parametrize(
    ("change", "message"),
    [({"name": "bad name"}, "identifier"), ({"name": "9lives"}, "identifier"), ({"upper": math.inf}, "finite")],
)
def test_rejects_what_an_a2l_cannot_say(change: dict, message: str) -> None:
    template = SimulatedEcu()
    symbol = template.memory.symbols[0]
    broken = replace(symbol, lower=symbol.lower)  # a real Symbol...
    object.__setattr__(broken, next(iter(change)), next(iter(change.values())))  # ...with one bad field
    with pytest.raises(ValueError, match=message):
        render_a2l(_FakeEcu([broken], template))
