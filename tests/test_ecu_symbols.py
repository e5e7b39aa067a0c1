"""Symbol resolution: from an A2L (hand-made fixture and the simulator's), and from a table."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from benchctl.ecu.a2l import A2lError, load_a2l, parse_daq_event, parse_xcp_events
from benchctl.ecu.config import CanTransport, EcuConfig, SymbolDef
from benchctl.ecu.conversion import IdenticalConversion, LinearConversion, RationalConversion, VerbalConversion
from benchctl.ecu.symbols import EventInfo, SymbolTable, build_symbol_table, symbol_from_def
from benchctl.errors import InputError, SymbolError
from sim.bench import SimulatedBench

FIXTURE_A2L = Path(__file__).parent / "data" / "ecu_symbols.a2l"


@pytest.fixture(scope="module")
def fixture_a2l():
    return load_a2l(FIXTURE_A2L)


@pytest.fixture(scope="module")
def sim_a2l(tmp_path_factory):
    bench = SimulatedBench(channel="symbols-unused")  # not started: only its A2L is needed
    path = bench.write_a2l(tmp_path_factory.mktemp("a2l") / "sim.a2l")
    return bench, load_a2l(path)


def _config(**kw):
    return EcuConfig(transport=CanTransport(interface="virtual", channel="unused"), **kw)


@pytest.mark.parametrize(
    ("name", "kind", "dtype", "address", "extension", "conversion", "lower", "upper"),
    [
        ("Kp", "calibration", "F32", 0x10000, 0, IdenticalConversion, 0.0, 10.0),
        ("DutyLimit", "calibration", "U16", 0x10004, 0, LinearConversion, 0.0, 100.0),
        ("TempThreshold", "calibration", "I16", 0x10008, 1, RationalConversion, -40.0, 150.0),
        ("Mode", "calibration", "U8", 0x1000C, 0, VerbalConversion, 0.0, 2.0),
        ("Hw", "measurement", "F32", 0x20000, 0, IdenticalConversion, -100.0, 100.0),
        ("EngineSpeedRaw", "measurement", "U16", 0x20008, 0, LinearConversion, 0.0, 655.35),
    ],
)
def test_fixture_a2l_objects(fixture_a2l, name, kind, dtype, address, extension, conversion, lower, upper):
    symbol = fixture_a2l.symbols[name]
    assert (symbol.kind, symbol.dtype, symbol.address, symbol.extension) == (kind, dtype, address, extension)
    assert isinstance(symbol.conversion, conversion)
    assert (symbol.lower, symbol.upper) == (lower, upper)
    assert symbol.source == "a2l"
    assert symbol.byte_order == "little"  # MOD_COMMON BYTE_ORDER MSB_LAST


def test_fixture_a2l_details(fixture_a2l):
    assert fixture_a2l.epk == "TestEcu_SW_1.4.2"  # MOD_PAR EPK: the report's ECU identity
    symbols = fixture_a2l.symbols
    assert [(lim.lower, lim.upper, lim.source) for lim in symbols["Kp"].limits()] == [
        (0.0, 10.0, "A2L"), (-1.0, 20.0, "A2L EXTENDED_LIMITS")]
    assert symbols["DutyLimit"].unit == "%"
    assert symbols["TempThreshold"].conversion.to_physical(650) == 25.0
    assert symbols["Mode"].conversion.text(2) == "RUN"
    assert symbols["ReadOnlyCal"].read_only
    assert symbols["Ch"].event_channel == 0 and symbols["Hw"].event_channel is None
    assert fixture_a2l.events == (
        EventInfo(0, "10ms", pytest.approx(0.01)), EventInfo(1, "1ms", pytest.approx(0.001)),
        EventInfo(2, "100us", pytest.approx(1e-4)))


def test_sim_a2l_matches_the_simulated_memory(sim_a2l):
    bench, description = sim_a2l
    memory_symbols = bench.ecu.memory.symbols
    assert {s.name for s in memory_symbols} <= set(description.symbols)
    for expected in memory_symbols:
        symbol = description.symbols[expected.name]
        assert (symbol.address, symbol.dtype, symbol.kind) == (expected.address, expected.dtype, expected.kind)
        assert symbol.conversion.to_physical(1000.0) == pytest.approx(expected.factor * 1000.0 + expected.offset)
        if math.isfinite(expected.lower):
            assert symbol.lower == pytest.approx(expected.lower)
            assert symbol.upper == pytest.approx(expected.upper)
    channels = {e.name: (e.channel, e.cycle_s) for e in description.events}
    for event in bench.ecu.events:
        assert channels[event.name] == (event.channel, pytest.approx(event.period_s))


def test_sim_a2l_measurement_events(sim_a2l):
    bench, description = sim_a2l
    by_name = {e.name: e.channel for e in bench.ecu.events}
    for expected in bench.ecu.memory.symbols:
        if expected.kind == "measurement" and expected.event:
            assert description.symbols[expected.name].event_channel == by_name[expected.event]


def test_the_table_wins_over_the_a2l(fixture_a2l):
    override = SymbolDef("Kp", 0x30000, "U16", "calibration", factor=0.001, upper=50.0)
    added = SymbolDef("Extra", 0x30010, "I32", "measurement", extension=2, unit="rpm")
    table = build_symbol_table(_config(symbols=(override, added)), a2l=fixture_a2l)
    kp = table.resolve("Kp")
    assert (kp.address, kp.dtype, kp.source, kp.upper) == (0x30000, "U16", "table", 50.0)
    assert table.resolve("Extra").extension == 2
    assert table.resolve("Hw").source == "a2l"


def test_table_only_symbols():
    definition = SymbolDef("Gain", 0x7000_0000, "I16", "calibration", factor=0.01, offset=1.0, lower=-1.0, upper=2.0)
    symbol = symbol_from_def(definition)
    assert symbol.conversion.to_physical(100) == pytest.approx(2.0)
    assert [(lim.lower, lim.upper) for lim in symbol.limits()] == [(-1.0, 2.0)]
    assert symbol_from_def(SymbolDef("Raw", 0, "U8", "measurement")).limits() == []
    assert symbol_from_def(SymbolDef("Half", 0, "U8", "calibration", upper=9.0)).limits()[0].lower == 0.0


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("kp", "not in the A2L or the symbol table; did you mean Kp"),
        ("NoSuchThing", "not in the A2L or the symbol table"),
    ],
)
def test_unknown_names(fixture_a2l, name, message):
    table = build_symbol_table(_config(), a2l=fixture_a2l)
    with pytest.raises(SymbolError, match=message):
        table.resolve(name)


@pytest.mark.parametrize(
    ("event", "expected"),
    [("10ms", EventInfo(0, "10ms", 0.01)), (1, EventInfo(1, "1ms", 0.001)), ("2", EventInfo(2, "100us", 1e-4)),
     (7, EventInfo(7, "channel 7", None))],
)
def test_events_by_name_or_channel(fixture_a2l, event, expected):
    info = build_symbol_table(_config(), a2l=fixture_a2l).event(event)
    assert (info.channel, info.name) == (expected.channel, expected.name)
    assert info.cycle_s == (pytest.approx(expected.cycle_s) if expected.cycle_s else None)


@pytest.mark.parametrize("event", ["5ms", -1, 2.5])
def test_bad_events(fixture_a2l, event):
    with pytest.raises(SymbolError):
        build_symbol_table(_config(), a2l=fixture_a2l).event(event)


def test_unsupported_objects_say_why(tmp_path):
    text = FIXTURE_A2L.read_text().replace(
        "/begin CHARACTERISTIC Mode", '/begin CHARACTERISTIC Curve "a curve" CURVE 0x100 RL_F32 0 CM_IDENT 0 1\n'
        "      /begin AXIS_DESCR FIX_AXIS NO_INPUT_QUANTITY CM_IDENT 2 0 1 FIX_AXIS_PAR 0 1 2 /end AXIS_DESCR\n"
        "    /end CHARACTERISTIC\n    /begin CHARACTERISTIC Mode")
    path = tmp_path / "curve.a2l"
    path.write_text(text)
    table = SymbolTable(load_a2l(path).symbols.values(), unsupported=load_a2l(path).unsupported)
    with pytest.raises(SymbolError, match="Curve: is a CURVE CHARACTERISTIC; only scalar VALUE"):
        table.resolve("Curve")


def test_missing_a2l_file_is_input_error(tmp_path):
    with pytest.raises(A2lError, match="A2L file not found") as info:
        load_a2l(tmp_path / "missing.a2l")
    assert isinstance(info.value, InputError) and info.value.file.endswith("missing.a2l")


def test_loading_an_a2l_keeps_the_excepthook_and_writes_no_database(tmp_path):
    hook = sys.excepthook
    path = tmp_path / "copy.a2l"
    path.write_text(FIXTURE_A2L.read_text())
    load_a2l(path)
    assert sys.excepthook is hook
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.a2l"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('/begin EVENT "10ms" "10ms" 0 DAQ 0xFF 10 6 0 /end EVENT', [(0, "10ms", 0.01)]),
        ('/begin EVENT "fast" "f" 0x03 DAQ_STIM 1 250 3 0 /end EVENT', [(3, "fast", 250e-6)]),
        ('/begin EVENT "crank" "c" 4 DAQ 1 0 0 0 /end EVENT', [(4, "crank", None)]),
        ('/begin EVENT "a" "a" 0 DAQ 1 1 9 0\n/end EVENT\n/begin EVENT "b" "b" 1 DAQ 1 100 7 0 /end EVENT',
         [(0, "a", 1.0), (1, "b", 1.0)]),
        ("/begin DAQ DYNAMIC /end DAQ", []),
    ],
)
def test_parse_xcp_events(text, expected):
    events = parse_xcp_events(text)
    assert [(e.channel, e.name) for e in events] == [(c, n) for c, n, _ in expected]
    for event, (_, _, cycle_s) in zip(events, expected):
        assert event.cycle_s == (pytest.approx(cycle_s) if cycle_s else None)


@pytest.mark.parametrize(
    ("text", "expected"),
    [("/begin DAQ_EVENT FIXED_EVENT_LIST EVENT 0x01 /end DAQ_EVENT", 1),
     ("/begin DAQ_EVENT DEFAULT_EVENT_LIST EVENT 3 EVENT 4 /end DAQ_EVENT", 3),
     ("/begin IF_DATA XCP /end IF_DATA", None)],
)
def test_parse_daq_event(text, expected):
    assert parse_daq_event(text) == expected
