"""Raw <-> physical conversion, data-type packing, rounding and saturation rules."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from benchctl.ecu.conversion import (
    DATA_TYPE_INFO,
    IdenticalConversion,
    LinearConversion,
    RationalConversion,
    ValueCodec,
    VerbalConversion,
    make_conversion,
    pack_raw,
    round_half_away,
    unpack_raw,
)
from benchctl.errors import LimitError, SymbolError


@pytest.mark.parametrize(
    ("dtype", "raw", "byte_order", "expected"),
    [
        ("U8", 200, "little", b"\xc8"),
        ("I8", -1, "little", b"\xff"),
        ("U16", 0x1234, "little", b"\x34\x12"),
        ("U16", 0x1234, "big", b"\x12\x34"),
        ("I16", -2, "big", b"\xff\xfe"),
        ("U32", 0xDEADBEEF, "little", b"\xef\xbe\xad\xde"),
        ("I32", -(2**31), "little", b"\x00\x00\x00\x80"),
        ("U64", 2**64 - 1, "little", b"\xff" * 8),
        ("I64", -(2**63), "big", b"\x80" + b"\x00" * 7),
        ("F32", 2.0, "little", b"\x00\x00\x00\x40"),
        ("F32", 2.0, "big", b"\x40\x00\x00\x00"),
        ("F64", -1.5, "little", struct.pack("<d", -1.5)),
    ],
)
def test_pack_and_unpack_round_trip(dtype, raw, byte_order, expected):
    assert pack_raw(raw, dtype, byte_order) == expected
    assert unpack_raw(expected, dtype, byte_order) == raw


@pytest.mark.parametrize(
    ("dtype", "raw"),
    [("U8", 256), ("U8", -1), ("I8", 128), ("I16", -32769), ("U32", 2**32), ("F32", 1e39), ("F32", math.nan)],
)
def test_pack_refuses_values_the_type_cannot_hold(dtype, raw):
    with pytest.raises(LimitError):
        pack_raw(raw, dtype)


def test_unknown_data_type_and_wrong_length_are_symbol_errors():
    with pytest.raises(SymbolError, match="unknown data type 'U12'"):
        pack_raw(1, "U12")
    with pytest.raises(SymbolError, match="needs 2 bytes"):
        unpack_raw(b"\x00", "U16")


@pytest.mark.parametrize(
    ("value", "expected"),
    [(2.5, 3), (-2.5, -3), (2.4999, 2), (-0.5, -1), (0.49, 0), (28.999999999999996, 29), (0.0, 0)],
)
def test_rounding_is_to_nearest_ties_away_from_zero(value, expected):
    assert round_half_away(value) == expected


@pytest.mark.parametrize(
    ("kind", "options", "expected_type", "raw", "physical"),
    [
        ("IDENTICAL", {}, IdenticalConversion, 7.0, 7.0),
        ("LINEAR", {"factor": 1.0, "offset": 0.0}, IdenticalConversion, 3.0, 3.0),
        ("LINEAR", {"factor": 0.01, "offset": 0.0}, LinearConversion, 1234.0, 12.34),
        ("linear", {"factor": 0.5, "offset": -40.0}, LinearConversion, 100.0, 10.0),
        ("RAT_FUNC", {"coefficients": (0, 10, 400, 0, 0, 1)}, RationalConversion, 650.0, 25.0),
        ("RAT_FUNC", {"coefficients": (0, 1, 0, 0, 0, 4)}, RationalConversion, 3.0, 12.0),
        ("TAB_VERB", {"table": {0: "OFF", 1: "ON"}}, VerbalConversion, 1.0, 1.0),
    ],
)
def test_factory_chooses_strategy_and_converts_both_ways(kind, options, expected_type, raw, physical):
    conversion = make_conversion(kind, **options)
    assert isinstance(conversion, expected_type)
    assert conversion.to_physical(raw) == pytest.approx(physical)
    assert conversion.to_internal(physical) == pytest.approx(raw)


@pytest.mark.parametrize(
    ("kind", "options", "message"),
    [
        ("FORM", {}, "not supported"),
        ("TAB_INTP", {}, "not supported"),
        ("RAT_FUNC", {"coefficients": (1, 1, 0, 0, 0, 1)}, "only the linear case"),
        ("RAT_FUNC", {"coefficients": (0, 1, 0, 0, 1, 1)}, "only the linear case"),
        ("RAT_FUNC", {"coefficients": (0, 0, 1, 0, 0, 1)}, "only the linear case"),
        ("RAT_FUNC", {}, "six COEFFS"),
        ("LINEAR", {"factor": 0.0}, "non-zero factor"),
    ],
)
def test_factory_refuses_what_it_cannot_convert(kind, options, message):
    with pytest.raises(SymbolError, match=message):
        make_conversion(kind, **options)


def test_conversions_work_element_wise_on_arrays():
    conversion = make_conversion("LINEAR", factor=0.1, offset=1.0)
    np.testing.assert_allclose(conversion.to_physical(np.array([0.0, 10.0, -10.0])), [1.0, 2.0, 0.0])


def test_verbal_conversion_texts():
    conversion = make_conversion("TAB_VERB", table={0: "OFF", 2: "RUN"}, default_text="UNKNOWN")
    assert conversion.text(2) == "RUN"
    assert conversion.text(5) == "UNKNOWN"
    assert conversion.raw_for_text("OFF") == 0
    with pytest.raises(SymbolError, match="'IDLE' is not one of the texts"):
        conversion.raw_for_text("IDLE")
    with pytest.raises(SymbolError, match="no verbal texts"):
        make_conversion("IDENTICAL").raw_for_text("OFF")


@pytest.mark.parametrize(
    ("dtype", "conversion", "physical", "raw", "written_physical"),
    [
        ("U8", make_conversion("IDENTICAL"), 2.5, 3, 3.0),
        ("I8", make_conversion("IDENTICAL"), -2.5, -3, -3.0),
        ("U16", make_conversion("LINEAR", factor=0.01), 12.345, 1235, 12.35),
        ("U16", make_conversion("LINEAR", factor=0.01), 0.29, 29, 0.29),
        ("I16", make_conversion("RAT_FUNC", coefficients=(0, 10, 400, 0, 0, 1)), -40.0, 0, -40.0),
        ("I16", make_conversion("LINEAR", factor=0.5, offset=-40.0), 10.2, 100, 10.0),
        ("U32", make_conversion("IDENTICAL"), 4294967295.0, 4294967295, 4294967295.0),
        ("F32", make_conversion("IDENTICAL"), 0.1, float(np.float32(0.1)), float(np.float32(0.1))),
        ("F64", make_conversion("LINEAR", factor=2.0), 3.0, 1.5, 3.0),
    ],
)
def test_codec_rounds_to_the_data_type_and_reports_what_is_written(dtype, conversion, physical, raw, written_physical):
    codec = ValueCodec(dtype, conversion, "little")
    encoded = codec.encode(physical)
    assert encoded.raw_value == raw
    assert encoded.physical == pytest.approx(written_physical, rel=1e-12)
    assert len(encoded.raw_bytes) == DATA_TYPE_INFO[dtype].size_bytes
    assert codec.decode(encoded.raw_bytes) == encoded


@pytest.mark.parametrize(
    ("dtype", "conversion", "physical"),
    [
        ("U8", make_conversion("IDENTICAL"), 255.5),  # rounds to 256: no saturation
        ("U8", make_conversion("IDENTICAL"), -0.6),
        ("U16", make_conversion("LINEAR", factor=0.01), 655.36),
        ("I8", make_conversion("LINEAR", factor=-1.0), 129.0),
        ("F32", make_conversion("IDENTICAL"), 1e39),
        ("F32", make_conversion("IDENTICAL"), math.inf),
        ("F64", make_conversion("IDENTICAL"), math.nan),
    ],
)
def test_codec_refuses_instead_of_saturating(dtype, conversion, physical):
    with pytest.raises(LimitError):
        ValueCodec(dtype, conversion).encode(physical)


def test_codec_physical_range_follows_the_conversion():
    assert ValueCodec("U16", make_conversion("LINEAR", factor=0.01)).physical_range() == pytest.approx((0.0, 655.35))
    assert ValueCodec("I8", make_conversion("LINEAR", factor=-1.0)).physical_range() == (-127.0, 128.0)


def test_codec_big_endian_layout():
    codec = ValueCodec("U16", make_conversion("LINEAR", factor=0.01), "big")
    assert codec.encode(12.34).raw_bytes == (1234).to_bytes(2, "big")
