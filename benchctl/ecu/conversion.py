"""Raw <-> physical conversion of ECU values, and packing of raw values into bytes.

Two independent steps, as in an A2L file:

* **Data type** (``U8`` ... ``F64``): how a raw value is laid out in ECU memory
  (:func:`pack_raw`, :func:`unpack_raw`, :data:`DATA_TYPE_INFO`). Little-endian
  (Intel, A2L ``MSB_LAST``) unless the byte order says otherwise.
* **Conversion** (an A2L ``COMPU_METHOD``): a small strategy hierarchy chosen by the
  factory :func:`make_conversion`, as cantools does it: :class:`IdenticalConversion`,
  :class:`LinearConversion` (``physical = factor * raw + offset``),
  :class:`RationalConversion` (``RAT_FUNC``, the linear case only) and
  :class:`VerbalConversion` (``TAB_VERB``: the physical value is the raw code, with a
  text per code).

:class:`ValueCodec` ties the two together for one ECU object.

Rounding and saturation rules
-----------------------------
* Physical -> raw for an **integer** data type: the exact inverse of the conversion is
  rounded to the nearest integer, ties away from zero (``2.5 -> 3``, ``-2.5 -> -3``).
  The physical value actually written is the one the rounded raw value represents
  (:attr:`EncodedValue.physical`); the caller reports that one, not the request.
* **No saturation**: a value whose raw representation does not fit the data type
  (``300`` into ``U8``; ``1e39`` into ``F32``), or that is not finite, is refused with
  :class:`~benchctl.errors.LimitError`. Nothing is clipped silently.
* Physical -> raw for a **float** data type: no rounding beyond the data type's own
  (``F32`` keeps 24 significant bits); the read-back comparison is on raw bytes.
* 64-bit integers travel as Python ints; physical values are floats, so beyond
  2**53 they are not exact.
"""

from __future__ import annotations

import math
import struct
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar, Literal

import numpy as np

from benchctl.errors import LimitError, SymbolError

ByteOrder = Literal["little", "big"]
RawValue = int | float


@dataclass(frozen=True)
class DataTypeInfo:
    """Layout of one ECU data type.

    Attributes
    ----------
    name : str
        ``U8`` ... ``F64`` (the names pyxcp's DAQ lists use too).
    struct_char : str
        :mod:`struct` format character, without byte order.
    size_bytes : int
        Size in ECU memory.
    is_float : bool
        IEEE 754 floating point.
    min_raw, max_raw : int or float
        Representable raw range.
    numpy_dtype : str
        The matching numpy dtype (``"u2"``).
    """

    name: str
    struct_char: str
    size_bytes: int
    is_float: bool
    min_raw: RawValue
    max_raw: RawValue
    numpy_dtype: str


def _int_type(name: str, char: str, size_bytes: int, signed: bool) -> DataTypeInfo:
    bits = 8 * size_bytes
    low, high = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return DataTypeInfo(name, char, size_bytes, False, low, high, f"{'i' if signed else 'u'}{size_bytes}")


_F32_MAX = float(np.finfo(np.float32).max)
_F64_MAX = float(np.finfo(np.float64).max)

DATA_TYPE_INFO: Mapping[str, DataTypeInfo] = MappingProxyType(
    {
        "U8": _int_type("U8", "B", 1, False),
        "I8": _int_type("I8", "b", 1, True),
        "U16": _int_type("U16", "H", 2, False),
        "I16": _int_type("I16", "h", 2, True),
        "U32": _int_type("U32", "I", 4, False),
        "I32": _int_type("I32", "i", 4, True),
        "U64": _int_type("U64", "Q", 8, False),
        "I64": _int_type("I64", "q", 8, True),
        "F32": DataTypeInfo("F32", "f", 4, True, -_F32_MAX, _F32_MAX, "f4"),
        "F64": DataTypeInfo("F64", "d", 8, True, -_F64_MAX, _F64_MAX, "f8"),
    }
)

_BYTE_ORDER_PREFIX: Mapping[str, str] = MappingProxyType({"little": "<", "big": ">"})


def data_type_info(dtype: str) -> DataTypeInfo:
    """Look up a data type by name.

    Raises
    ------
    SymbolError
        Unknown data type name.
    """
    try:
        return DATA_TYPE_INFO[dtype]
    except KeyError as exc:
        known = ", ".join(DATA_TYPE_INFO)
        raise SymbolError(f"unknown data type {dtype!r} (known: {known})") from exc


def _struct_for(dtype: str, byte_order: ByteOrder) -> struct.Struct:
    return struct.Struct(_BYTE_ORDER_PREFIX[byte_order] + data_type_info(dtype).struct_char)


def pack_raw(raw: RawValue, dtype: str, byte_order: ByteOrder = "little") -> bytes:
    """Pack a raw value into the bytes ECU memory holds.

    Parameters
    ----------
    raw : int or float
        Raw value; an int for integer types (already rounded).
    dtype : str
        Data type name (``U8`` ... ``F64``).
    byte_order : {"little", "big"}
        Byte order of the ECU memory.

    Returns
    -------
    bytes
        ``data_type_info(dtype).size_bytes`` bytes.

    Raises
    ------
    LimitError
        ``raw`` does not fit the data type.
    """
    info = data_type_info(dtype)
    value: RawValue = float(raw) if info.is_float else int(raw)
    if info.is_float and not math.isfinite(value):
        raise LimitError(f"raw value {raw!r} is not finite")
    if not info.min_raw <= value <= info.max_raw:
        raise LimitError(f"raw value {raw!r} does not fit {dtype} [{info.min_raw}, {info.max_raw}]")
    try:
        return _struct_for(dtype, byte_order).pack(value)
    except (struct.error, OverflowError) as exc:
        raise LimitError(f"raw value {raw!r} does not fit {dtype}: {exc}") from exc


def unpack_raw(data: bytes, dtype: str, byte_order: ByteOrder = "little") -> RawValue:
    """Unpack the bytes of one ECU value into its raw value.

    Raises
    ------
    SymbolError
        ``data`` has the wrong length for ``dtype``.
    """
    packer = _struct_for(dtype, byte_order)
    if len(data) != packer.size:
        raise SymbolError(f"{dtype} needs {packer.size} bytes, got {len(data)}")
    return packer.unpack(data)[0]


def round_half_away(value: float) -> int:
    """Round to the nearest integer, ties away from zero (``2.5 -> 3``, ``-2.5 -> -3``)."""
    return int(math.copysign(math.floor(abs(value) + 0.5), value))


class Conversion(ABC):
    """Raw <-> physical conversion of one ECU object (an A2L ``COMPU_METHOD``)."""

    kind: ClassVar[str] = ""

    @abstractmethod
    def to_physical(self, raw: float | np.ndarray) -> float | np.ndarray:
        """Physical value(s) of raw value(s); works element-wise on arrays."""

    @abstractmethod
    def to_internal(self, physical: float) -> float:
        """The exact, unrounded raw value that represents ``physical``."""

    def text(self, raw: RawValue) -> str | None:
        """The verbal text of a raw value (``TAB_VERB``), else ``None``."""
        return None

    def raw_for_text(self, text: str) -> int:
        """The raw code of a verbal text (``TAB_VERB`` only).

        Raises
        ------
        SymbolError
            This conversion has no texts, or not this one.
        """
        raise SymbolError(f"conversion {self.describe()} has no verbal texts, cannot use {text!r}")

    @abstractmethod
    def describe(self) -> str:
        """One-line description for messages (``LINEAR 0.01*raw + 0``)."""


class IdenticalConversion(Conversion):
    """``physical = raw`` (A2L ``IDENTICAL``, or ``LINEAR`` 1, 0)."""

    kind = "IDENTICAL"

    def to_physical(self, raw: float | np.ndarray) -> float | np.ndarray:
        return raw

    def to_internal(self, physical: float) -> float:
        return physical

    def describe(self) -> str:
        return "IDENTICAL"


@dataclass(frozen=True)
class LinearConversion(Conversion):
    """``physical = factor * raw + offset`` (A2L ``LINEAR``, ``COEFFS_LINEAR factor offset``)."""

    factor: float
    offset: float = 0.0
    kind: ClassVar[str] = "LINEAR"

    def __post_init__(self) -> None:
        if self.factor == 0 or not math.isfinite(self.factor) or not math.isfinite(self.offset):
            raise SymbolError(f"LINEAR conversion needs a finite non-zero factor, got {self.factor!r}")

    def to_physical(self, raw: float | np.ndarray) -> float | np.ndarray:
        return self.factor * raw + self.offset

    def to_internal(self, physical: float) -> float:
        return (physical - self.offset) / self.factor

    def describe(self) -> str:
        return f"LINEAR {self.factor:g}*raw + {self.offset:g}"


@dataclass(frozen=True)
class RationalConversion(Conversion):
    """A2L ``RAT_FUNC``: ``raw = (a*x**2 + b*x + c) / (d*x**2 + e*x + f)`` with ``x`` physical.

    Only the linear case (``a = d = e = 0``, ``b != 0``, ``f != 0``) is supported, so
    ``physical = (f*raw - c) / b``; :func:`make_conversion` refuses the others.
    """

    a: float
    b: float
    c: float
    d: float
    e: float
    f: float
    kind: ClassVar[str] = "RAT_FUNC"

    def __post_init__(self) -> None:
        if self.a != 0 or self.d != 0 or self.e != 0 or self.b == 0 or self.f == 0:
            raise SymbolError(
                f"RAT_FUNC {self.coefficients()}: only the linear case "
                "(a = d = e = 0, b != 0, f != 0) is supported"
            )

    def coefficients(self) -> tuple[float, float, float, float, float, float]:
        """The six coefficients ``(a, b, c, d, e, f)``."""
        return (self.a, self.b, self.c, self.d, self.e, self.f)

    def to_physical(self, raw: float | np.ndarray) -> float | np.ndarray:
        return (self.f * raw - self.c) / self.b

    def to_internal(self, physical: float) -> float:
        return (self.b * physical + self.c) / self.f

    def describe(self) -> str:
        return f"RAT_FUNC (raw*{self.f:g} - {self.c:g}) / {self.b:g}"


@dataclass(frozen=True)
class VerbalConversion(Conversion):
    """A2L ``TAB_VERB``: an enumeration. The physical value is the raw code itself.

    Attributes
    ----------
    table : mapping int -> str
        Text of each raw code.
    default_text : str or None
        Text of codes not in the table.
    """

    table: Mapping[int, str]
    default_text: str | None = None
    kind: ClassVar[str] = "TAB_VERB"

    def to_physical(self, raw: float | np.ndarray) -> float | np.ndarray:
        return raw

    def to_internal(self, physical: float) -> float:
        return physical

    def text(self, raw: RawValue) -> str | None:
        return self.table.get(int(raw), self.default_text)

    def raw_for_text(self, text: str) -> int:
        for code, entry in self.table.items():
            if entry == text:
                return code
        known = ", ".join(repr(t) for t in self.table.values())
        raise SymbolError(f"{text!r} is not one of the texts {known}")

    def describe(self) -> str:
        return "TAB_VERB " + ", ".join(f"{k}={v!r}" for k, v in sorted(self.table.items()))


def make_conversion(
    kind: str,
    *,
    factor: float = 1.0,
    offset: float = 0.0,
    coefficients: tuple[float, float, float, float, float, float] | None = None,
    table: Mapping[int, str] | None = None,
    default_text: str | None = None,
) -> Conversion:
    """Choose the conversion strategy for an A2L ``COMPU_METHOD`` (or a table symbol).

    Parameters
    ----------
    kind : str
        ``IDENTICAL``, ``LINEAR``, ``RAT_FUNC`` or ``TAB_VERB`` (case-insensitive).
    factor, offset : float
        ``LINEAR``: ``physical = factor * raw + offset``. ``1, 0`` gives identity.
    coefficients : tuple of six floats
        ``RAT_FUNC``: ``(a, b, c, d, e, f)``.
    table, default_text
        ``TAB_VERB``: code -> text, and the text of other codes.

    Returns
    -------
    Conversion

    Raises
    ------
    SymbolError
        Unsupported kind, or parameters the kind cannot use.
    """
    upper = kind.upper()
    if upper == "IDENTICAL" or (upper == "LINEAR" and factor == 1.0 and offset == 0.0):
        return IdenticalConversion()
    if upper == "LINEAR":
        return LinearConversion(float(factor), float(offset))
    if upper == "RAT_FUNC":
        if coefficients is None or len(coefficients) != 6:
            raise SymbolError("RAT_FUNC needs six COEFFS a b c d e f")
        return RationalConversion(*(float(c) for c in coefficients))
    if upper == "TAB_VERB":
        return VerbalConversion(MappingProxyType(dict(table or {})), default_text)
    raise SymbolError(
        f"COMPU_METHOD kind {kind!r} is not supported (IDENTICAL, LINEAR, RAT_FUNC, TAB_VERB are)"
    )


@dataclass(frozen=True)
class EncodedValue:
    """One value in all its forms.

    Attributes
    ----------
    raw_value : int or float
        Raw value (an int for integer data types).
    raw_bytes : bytes
        What ECU memory holds.
    physical : float
        The physical value ``raw_value`` represents (after rounding).
    """

    raw_value: RawValue
    raw_bytes: bytes
    physical: float


class ValueCodec:
    """Physical value <-> memory bytes of one ECU object.

    Parameters
    ----------
    dtype : str
        Data type name.
    conversion : Conversion
    byte_order : {"little", "big"}
    """

    def __init__(self, dtype: str, conversion: Conversion, byte_order: ByteOrder = "little") -> None:
        self.info = data_type_info(dtype)
        self.conversion = conversion
        self.byte_order: ByteOrder = byte_order
        self._struct = _struct_for(dtype, byte_order)

    def raw_for(self, physical: float) -> RawValue:
        """The raw value written for ``physical`` (rounded, range-checked).

        Raises
        ------
        LimitError
            Not finite, or outside what the data type can hold (no saturation).
        """
        if not math.isfinite(physical):
            raise LimitError(f"value {physical!r} is not finite")
        internal = self.conversion.to_internal(float(physical))
        raw: RawValue = internal if self.info.is_float else round_half_away(internal)
        if not (math.isfinite(raw) and self.info.min_raw <= raw <= self.info.max_raw):
            low = self.conversion.to_physical(self.info.min_raw)
            high = self.conversion.to_physical(self.info.max_raw)
            low, high = min(low, high), max(low, high)
            raise LimitError(
                f"value {physical!r} needs raw {internal!r}, outside {self.info.name} "
                f"(physical range [{low:g}, {high:g}])"
            )
        return raw

    def encode(self, physical: float) -> EncodedValue:
        """Encode a physical value for writing (see the module's rounding rules)."""
        raw = self.raw_for(physical)
        data = pack_raw(raw, self.info.name, self.byte_order)
        return self.decode(data)

    def decode(self, data: bytes) -> EncodedValue:
        """Decode memory bytes into raw and physical value."""
        if len(data) != self.info.size_bytes:
            raise SymbolError(f"{self.info.name} needs {self.info.size_bytes} bytes, got {len(data)}")
        raw = self._struct.unpack(bytes(data))[0]
        return EncodedValue(raw, bytes(data), float(self.conversion.to_physical(raw)))

    def physical_range(self) -> tuple[float, float]:
        """Physical values the data type can represent, ``(lowest, highest)``."""
        ends = (
            float(self.conversion.to_physical(self.info.min_raw)),
            float(self.conversion.to_physical(self.info.max_raw)),
        )
        return (min(ends), max(ends))
