"""Tests of sim.memory: layout, raw access rules, conversions, generation counter."""

from __future__ import annotations

import math
import struct

import pytest

from sim.memory import (
    CALIBRATION_BASE,
    DTYPES,
    MEASUREMENT_BASE,
    EcuMemory,
    MemoryAccessError,
    Symbol,
    SymbolSpec,
    build_memory,
)


def _memory() -> EcuMemory:
    return build_memory(
        [
            SymbolSpec("cal_u8", "U8", "calibration", 1, lower=0, upper=1),
            SymbolSpec("cal_f32", "F32", "calibration", 2.5, lower=0, upper=5),
            SymbolSpec("cal_i16", "I16", "calibration", -3.0, factor=0.5),
            SymbolSpec("mea_f32", "F32", "measurement", 19.0, event="10ms"),
            SymbolSpec("mea_u16", "U16", "measurement", 19.0, factor=0.025, offset=-5.0, event="1ms"),
            SymbolSpec("mea_u32", "U32", "measurement", 7, event="10ms"),
            SymbolSpec("mea_f64", "F64", "measurement", -1.25),
        ]
    )


def test_layout_is_aligned_and_in_region():
    mem = _memory()
    for sym in mem.symbols:
        assert sym.address % sym.size == 0
        region = mem.calibration_range if sym.kind == "calibration" else mem.measurement_range
        assert region[0] <= sym.address and sym.address + sym.size <= region[1]
    assert mem.symbol("cal_u8").address == CALIBRATION_BASE
    assert mem.symbol("cal_f32").address == CALIBRATION_BASE + 4
    assert mem.symbol("mea_f32").address == MEASUREMENT_BASE
    assert mem.symbol("mea_f64").address % 8 == 0


@pytest.mark.parametrize(
    ("name", "expected"),
    [("cal_u8", 1.0), ("cal_f32", 2.5), ("cal_i16", -3.0), ("mea_f32", 19.0), ("mea_u16", 19.0),
     ("mea_u32", 7.0), ("mea_f64", -1.25)],
)
def test_boot_values_round_trip(name, expected):
    assert _memory().get(name) == pytest.approx(expected, abs=1e-6)


def test_raw_bytes_are_little_endian_with_conversion():
    mem = _memory()
    u16 = mem.symbol("mea_u16")
    raw = mem.read(u16.address, 2)
    assert struct.unpack("<H", raw)[0] == 960  # (19 + 5) / 0.025
    i16 = mem.symbol("cal_i16")
    assert struct.unpack("<h", mem.read(i16.address, 2))[0] == -6


@pytest.mark.parametrize(
    ("address", "length", "ok"),
    [
        (CALIBRATION_BASE, 4, True),
        (MEASUREMENT_BASE + 0x20, 16, True),
        (CALIBRATION_BASE + 0x1000 - 4, 4, True),
        (CALIBRATION_BASE + 0x1000 - 2, 4, False),
        (0x1234, 1, False),
        (MEASUREMENT_BASE - 1, 2, False),
    ],
)
def test_read_mapped_only(address, length, ok):
    mem = _memory()
    if ok:
        assert len(mem.read(address, length)) == length
    else:
        with pytest.raises(MemoryAccessError) as info:
            mem.read(address, length)
        assert info.value.reason == "unmapped"


@pytest.mark.parametrize(
    ("address", "reason"),
    [
        (MEASUREMENT_BASE, "read_only"),
        (MEASUREMENT_BASE + 0x1000 - 2, "read_only"),
        (MEASUREMENT_BASE - 2, "read_only"),  # straddles into measurement RAM
        (CALIBRATION_BASE - 2, "unmapped"),
        (CALIBRATION_BASE + 0x1000 - 2, "unmapped"),
        (0x0, "unmapped"),
    ],
)
def test_write_refused(address, reason):
    mem = _memory()
    with pytest.raises(MemoryAccessError) as info:
        mem.write(address, b"\x00\x00\x00\x00")
    assert info.value.reason == reason
    assert info.value.address == address
    assert mem.calibration_generation == 0


def test_write_calibration_changes_value_and_generation():
    mem = _memory()
    sym = mem.symbol("cal_f32")
    mem.write(sym.address, struct.pack("<f", 4.0))
    assert mem.get("cal_f32") == 4.0
    assert mem.calibration_generation == 1
    mem.write(sym.address, struct.pack("<f", math.nan))  # memory stores garbage as written
    assert math.isnan(mem.get("cal_f32"))
    assert mem.calibration_generation == 2


@pytest.mark.parametrize(
    ("name", "value", "expected"),
    [
        ("mea_u16", -100.0, -5.0),  # saturates at raw 0
        ("mea_u16", 1e9, 0.025 * 65535 - 5.0),  # saturates at raw 65535
        ("mea_u16", math.nan, -5.0),  # non-finite -> raw 0
        ("mea_u16", 19.0124, 19.0),  # rounds to the nearest count
        ("cal_i16", -1e9, -0x8000 * 0.5),
        ("mea_u32", 2.0**33, 2.0**32 - 1),
    ],
)
def test_integer_setters_saturate(name, value, expected):
    mem = _memory()
    mem.set(name, value)
    assert mem.get(name) == pytest.approx(expected)


def test_getter_setter_match_get_set():
    mem = _memory()
    mem.setter("mea_f32")(42.5)
    assert mem.getter("mea_f32")() == 42.5 == mem.get("mea_f32")
    mem.setter("mea_u16")(20.0)
    assert mem.getter("mea_u16")() == pytest.approx(20.0)
    assert mem.calibration_generation == 0  # setters are for the tasks' measurements


@pytest.mark.parametrize(
    ("dtype", "lower", "upper"),
    [("U8", 0.0, 255.0), ("I16", -32768.0, 32767.0), ("F32", -3.4028234663852886e38, 3.4028234663852886e38)],
)
def test_default_limits_are_the_type_range(dtype, lower, upper):
    sym = Symbol("x", CALIBRATION_BASE, dtype, "calibration")
    assert (sym.lower, sym.upper) == (lower, upper)
    assert sym.size == struct.calcsize(DTYPES[dtype])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dtype": "F16"},
        {"kind": "parameter"},
        {"factor": 0.0},
        {"lower": 2.0, "upper": 1.0},
    ],
)
def test_invalid_symbols_rejected(kwargs):
    base = {"name": "x", "address": CALIBRATION_BASE, "dtype": "F32", "kind": "calibration"}
    base.update(kwargs)
    with pytest.raises(ValueError):
        Symbol(**base)


def test_overlap_and_duplicates_rejected():
    a = Symbol("a", CALIBRATION_BASE, "F32", "calibration")
    b = Symbol("b", CALIBRATION_BASE + 2, "U16", "calibration")
    with pytest.raises(ValueError, match="overlap"):
        EcuMemory([a, b])
    with pytest.raises(ValueError, match="duplicate"):
        EcuMemory([a, Symbol("a", CALIBRATION_BASE + 8, "F32", "calibration")])
    with pytest.raises(ValueError, match="outside"):
        EcuMemory([Symbol("m", CALIBRATION_BASE, "F32", "measurement")])


def test_symbol_lookup():
    mem = _memory()
    assert "cal_u8" in mem and "nope" not in mem
    assert mem.names("calibration") == ("cal_u8", "cal_f32", "cal_i16")
    with pytest.raises(KeyError, match="nope"):
        mem.symbol("nope")
