"""ECU memory: calibration RAM and measurement RAM with a symbol table.

The simulated ECU keeps two little-endian RAM regions, each a ``bytearray``:

* calibration RAM (default base ``0x7000_0000``): the only region an XCP master
  may write (``DOWNLOAD``); the ECU's tasks read their calibrations from it;
* measurement RAM (default base ``0x6000_0000``): written by the ECU's tasks,
  read-only to the master (``UPLOAD`` and DAQ).

Every symbol has a name, an address, a data type (a key of :data:`DTYPES`), a
linear conversion ``physical = factor * raw + offset`` and physical limits; the
A2L writer describes the same table. Symbols are laid out in declaration order
with natural alignment (``build_memory``).

``read`` accepts any range inside one mapped region, ``write`` only ranges
inside calibration RAM: a range touching measurement RAM raises
``MemoryAccessError(reason="read_only")``, anything else ``"unmapped"``.
Writes are stored as given: the memory never clamps. Sanitising a calibration
(NaN, out of limits) is the job of the task that reads it (see ``sim.ecu``).

Each write into calibration RAM (and each ``set`` of a calibration) bumps
``calibration_generation`` so a task can skip re-reading unchanged calibrations.

A task may publish its measurements lazily: it leaves a writer in ``pending_write``
instead of writing every tick, and the memory calls it (once) before anything reads
measurement RAM (``read``, ``get``, a measurement's ``getter``) or ``set`` writes a
symbol, so every read sees what an eager write would have left there.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

DTYPES: dict[str, str] = {
    "U8": "<B",
    "I8": "<b",
    "U16": "<H",
    "I16": "<h",
    "U32": "<I",
    "I32": "<i",
    "F32": "<f",
    "F64": "<d",
}

_INT_RANGES: dict[str, tuple[int, int]] = {
    "U8": (0, 0xFF),
    "I8": (-0x80, 0x7F),
    "U16": (0, 0xFFFF),
    "I16": (-0x8000, 0x7FFF),
    "U32": (0, 0xFFFF_FFFF),
    "I32": (-0x8000_0000, 0x7FFF_FFFF),
}
_F32_MAX = 3.4028234663852886e38
_F64_MAX = 1.7976931348623157e308

CALIBRATION_BASE = 0x7000_0000
MEASUREMENT_BASE = 0x6000_0000
REGION_SIZE = 0x1000

KINDS = ("measurement", "calibration")


def raw_range(dtype: str) -> tuple[float, float]:
    """Return the representable raw range of a data type.

    Parameters
    ----------
    dtype : str
        A key of :data:`DTYPES`.

    Returns
    -------
    tuple of float
        ``(lowest, highest)`` raw value.
    """
    if dtype in _INT_RANGES:
        low, high = _INT_RANGES[dtype]
        return float(low), float(high)
    if dtype == "F32":
        return -_F32_MAX, _F32_MAX
    return -_F64_MAX, _F64_MAX


class MemoryAccessError(Exception):
    """An access outside the mapped memory, or a write to read-only memory.

    Parameters
    ----------
    reason : str
        ``"unmapped"`` or ``"read_only"``.
    address : int
        First byte of the access.
    length : int
        Number of bytes of the access.
    """

    def __init__(self, reason: str, address: int, length: int) -> None:
        self.reason = reason
        self.address = address
        self.length = length
        super().__init__(f"{reason}: {length} byte(s) at 0x{address:08X}")


@dataclass(frozen=True)
class Symbol:
    """One measurement or calibration in ECU memory.

    ``lower``/``upper`` are physical limits; left at their defaults they become
    the physical range the data type can represent. ``event`` names the task
    that updates a measurement (``"10ms"``, ``"1ms"``).
    """

    name: str
    address: int
    dtype: str
    kind: str
    unit: str = ""
    lower: float = -math.inf
    upper: float = math.inf
    factor: float = 1.0
    offset: float = 0.0
    description: str = ""
    event: str | None = None

    def __post_init__(self) -> None:
        if self.dtype not in DTYPES:
            raise ValueError(f"{self.name}: unknown dtype {self.dtype!r}")
        if self.kind not in KINDS:
            raise ValueError(f"{self.name}: kind must be one of {KINDS}, not {self.kind!r}")
        if self.factor == 0.0 or not math.isfinite(self.factor):
            raise ValueError(f"{self.name}: factor must be finite and nonzero")
        raw_low, raw_high = raw_range(self.dtype)
        ends = sorted((self.factor * raw_low + self.offset, self.factor * raw_high + self.offset))
        object.__setattr__(self, "lower", max(float(self.lower), ends[0]))
        object.__setattr__(self, "upper", min(float(self.upper), ends[1]))
        if self.lower > self.upper:
            raise ValueError(f"{self.name}: lower limit {self.lower} > upper limit {self.upper}")

    @property
    def size(self) -> int:
        """Size of the value in bytes."""
        return struct.calcsize(DTYPES[self.dtype])

    @property
    def is_integer(self) -> bool:
        """True for the integer data types."""
        return self.dtype in _INT_RANGES


@dataclass(frozen=True)
class SymbolSpec:
    """A symbol before layout: everything but the address, plus its boot value."""

    name: str
    dtype: str
    kind: str
    initial: float = 0.0
    unit: str = ""
    lower: float = -math.inf
    upper: float = math.inf
    factor: float = 1.0
    offset: float = 0.0
    description: str = ""
    event: str | None = None


@dataclass(frozen=True)
class _Slot:
    """Precompiled access to one symbol: its region buffer, offset and codec."""

    symbol: Symbol
    buffer: bytearray
    offset_bytes: int
    codec: struct.Struct
    is_calibration: bool


@dataclass
class _Region:
    start: int
    data: bytearray = field(repr=False)

    @property
    def end(self) -> int:
        return self.start + len(self.data)

    def contains(self, address: int, length: int) -> bool:
        return self.start <= address and address + length <= self.end

    def overlaps(self, address: int, length: int) -> bool:
        return address < self.end and address + length > self.start


class EcuMemory:
    """Calibration and measurement RAM with a symbol table.

    Parameters
    ----------
    symbols : sequence of Symbol
        The symbol table; every symbol must lie inside the region of its kind.
    calibration_range, measurement_range : tuple of int
        ``[start, end)`` of each region.

    Raises
    ------
    ValueError
        If a symbol lies outside its region, overlaps another, or a name repeats.
    """

    def __init__(
        self,
        symbols: Sequence[Symbol],
        calibration_range: tuple[int, int] = (CALIBRATION_BASE, CALIBRATION_BASE + REGION_SIZE),
        measurement_range: tuple[int, int] = (MEASUREMENT_BASE, MEASUREMENT_BASE + REGION_SIZE),
    ) -> None:
        self.calibration_range = (int(calibration_range[0]), int(calibration_range[1]))
        self.measurement_range = (int(measurement_range[0]), int(measurement_range[1]))
        cal_start, cal_end = self.calibration_range
        mea_start, mea_end = self.measurement_range
        if cal_start < mea_end and mea_start < cal_end:
            raise ValueError("calibration and measurement ranges overlap")
        self._cal = _Region(cal_start, bytearray(cal_end - cal_start))
        self._mea = _Region(mea_start, bytearray(mea_end - mea_start))
        self.symbols: tuple[Symbol, ...] = tuple(symbols)
        self._slots: dict[str, _Slot] = {}
        self.calibration_generation = 0
        self.pending_write: Callable[[], None] | None = None
        """Writes measurements not written yet; called once before the next read (lazy publishing)."""
        taken: list[tuple[int, int, str]] = []
        for sym in self.symbols:
            region = self._cal if sym.kind == "calibration" else self._mea
            if sym.name in self._slots:
                raise ValueError(f"duplicate symbol name {sym.name}")
            if not region.contains(sym.address, sym.size):
                raise ValueError(f"{sym.name}: 0x{sym.address:08X} outside the {sym.kind} range")
            taken.append((sym.address, sym.address + sym.size, sym.name))
            self._slots[sym.name] = _Slot(
                symbol=sym,
                buffer=region.data,
                offset_bytes=sym.address - region.start,
                codec=struct.Struct(DTYPES[sym.dtype]),
                is_calibration=sym.kind == "calibration",
            )
        taken.sort()
        for (_, end_a, name_a), (start_b, _, name_b) in zip(taken, taken[1:]):
            if start_b < end_a:
                raise ValueError(f"symbols {name_a} and {name_b} overlap")

    # -- symbol table ---------------------------------------------------------------
    def symbol(self, name: str) -> Symbol:
        """Return the symbol called ``name``.

        Raises
        ------
        KeyError
            If there is no such symbol.
        """
        try:
            return self._slots[name].symbol
        except KeyError:
            raise KeyError(f"no symbol named {name!r}") from None

    def names(self, kind: str | None = None) -> tuple[str, ...]:
        """Names of all symbols, or of one kind (``"measurement"``/``"calibration"``)."""
        return tuple(s.name for s in self.symbols if kind is None or s.kind == kind)

    def __contains__(self, name: object) -> bool:
        return name in self._slots

    # -- raw access (the XCP slave) -------------------------------------------------
    def read(self, address: int, length: int) -> bytes:
        """Read ``length`` bytes at ``address`` from either region.

        Raises
        ------
        MemoryAccessError
            ``"unmapped"`` unless the whole range lies inside one region.
        """
        pending = self.pending_write
        if pending is not None:
            self.pending_write = None
            pending()
        for region in (self._cal, self._mea):
            if length >= 0 and region.contains(address, length):
                start = address - region.start
                return bytes(region.data[start : start + length])
        raise MemoryAccessError("unmapped", address, length)

    def locate(self, address: int, length: int) -> tuple[bytearray, int]:
        """The region buffer holding ``length`` bytes at ``address``, and their offset in it.

        Slicing the buffer reads the range as :meth:`read` does, once :meth:`write_pending`
        has run (the buffers are never replaced).

        Raises
        ------
        MemoryAccessError
            ``"unmapped"`` unless the whole range lies inside one region.
        """
        for region in (self._cal, self._mea):
            if length >= 0 and region.contains(address, length):
                return region.data, address - region.start
        raise MemoryAccessError("unmapped", address, length)

    def write(self, address: int, data: bytes) -> None:
        """Write ``data`` at ``address``; only calibration RAM is writable.

        Raises
        ------
        MemoryAccessError
            ``"read_only"`` if the range touches measurement RAM, ``"unmapped"`` if it
            is not wholly inside calibration RAM.
        """
        length = len(data)
        if self._cal.contains(address, length):
            start = address - self._cal.start
            self._cal.data[start : start + length] = data
            self.calibration_generation += 1
            return
        if self._mea.overlaps(address, length):
            raise MemoryAccessError("read_only", address, length)
        raise MemoryAccessError("unmapped", address, length)

    # -- physical access (the ECU's tasks, tests) -----------------------------------
    def get(self, name: str) -> float:
        """Physical value of a symbol (``factor * raw + offset``; NaN stays NaN)."""
        self.write_pending()
        slot = self._slots[name]
        (raw,) = slot.codec.unpack_from(slot.buffer, slot.offset_bytes)
        return slot.symbol.factor * raw + slot.symbol.offset

    def set(self, name: str, value: float) -> None:
        """Store a physical value into any symbol (internal and test use).

        Integer types round to the nearest raw value (halves away from zero) and
        saturate at the type's range (also for +-inf); NaN becomes raw 0.
        """
        self.write_pending()
        self.setter(name)(value)
        if self._slots[name].is_calibration:
            self.calibration_generation += 1

    def write_pending(self) -> None:
        """Write the measurements published lazily (``pending_write``), if any."""
        pending = self.pending_write
        if pending is not None:
            self.pending_write = None
            pending()

    def getter(self, name: str) -> Callable[[], float]:
        """A fast zero-argument reader of the symbol's physical value."""
        slot = self._slots[name]
        unpack_from, buf, off = slot.codec.unpack_from, slot.buffer, slot.offset_bytes
        factor, offset = slot.symbol.factor, slot.symbol.offset
        if not slot.is_calibration:  # measurements may be published lazily
            write_pending = self.write_pending
            return lambda: (write_pending(), factor * unpack_from(buf, off)[0] + offset)[1]
        if factor == 1.0 and offset == 0.0:
            return lambda: unpack_from(buf, off)[0]
        return lambda: factor * unpack_from(buf, off)[0] + offset

    def raw_setter(self, name: str) -> Callable[[int | float], None]:
        """A fast writer of the symbol's raw value (no conversion, no range check)."""
        slot = self._slots[name]
        pack_into, buf, off = slot.codec.pack_into, slot.buffer, slot.offset_bytes
        return lambda raw: pack_into(buf, off, raw)

    def setter(self, name: str) -> Callable[[float], None]:
        """A fast one-argument writer of the symbol's physical value.

        Writing through a setter does not bump ``calibration_generation``: it is meant
        for the tasks publishing measurements.
        """
        slot = self._slots[name]
        pack_into, buf, off = slot.codec.pack_into, slot.buffer, slot.offset_bytes
        sym = slot.symbol
        if not sym.is_integer:
            if sym.factor == 1.0 and sym.offset == 0.0:
                return lambda value: pack_into(buf, off, value)
            factor, offset = sym.factor, sym.offset
            return lambda value: pack_into(buf, off, (value - offset) / factor)
        low, high = _INT_RANGES[sym.dtype]
        inverse, offset = 1.0 / sym.factor, sym.offset
        zero = 0 if low <= 0 <= high else low

        def set_int(value: float) -> None:
            raw = (value - offset) * inverse
            if raw >= high:
                pack_into(buf, off, high)
            elif raw <= low:
                pack_into(buf, off, low)
            elif raw == raw:
                pack_into(buf, off, int(raw + 0.5) if raw >= 0.0 else -int(0.5 - raw))
            else:  # NaN
                pack_into(buf, off, zero)

        return set_int


def _align(address: int, size: int) -> int:
    return (address + size - 1) // size * size


def build_memory(
    specs: Iterable[SymbolSpec],
    *,
    calibration_base: int = CALIBRATION_BASE,
    measurement_base: int = MEASUREMENT_BASE,
    region_size: int = REGION_SIZE,
) -> EcuMemory:
    """Lay out symbols in declaration order (natural alignment) and set boot values.

    Parameters
    ----------
    specs : iterable of SymbolSpec
        Symbols with their boot (``initial``) values.
    calibration_base, measurement_base : int
        Start addresses of the two regions.
    region_size : int
        Size of each region in bytes.

    Returns
    -------
    EcuMemory
        The memory with every symbol at its boot value.

    Raises
    ------
    ValueError
        If the symbols do not fit into a region, or a spec is invalid.
    """
    next_free = {"calibration": calibration_base, "measurement": measurement_base}
    symbols: list[Symbol] = []
    initial: list[tuple[str, float]] = []
    for spec in specs:
        if spec.kind not in next_free:
            raise ValueError(f"{spec.name}: kind must be one of {KINDS}, not {spec.kind!r}")
        size = struct.calcsize(DTYPES[spec.dtype]) if spec.dtype in DTYPES else 1
        address = _align(next_free[spec.kind], size)
        next_free[spec.kind] = address + size
        symbols.append(
            Symbol(
                name=spec.name,
                address=address,
                dtype=spec.dtype,
                kind=spec.kind,
                unit=spec.unit,
                lower=spec.lower,
                upper=spec.upper,
                factor=spec.factor,
                offset=spec.offset,
                description=spec.description,
                event=spec.event,
            )
        )
        initial.append((spec.name, spec.initial))
    memory = EcuMemory(
        symbols,
        calibration_range=(calibration_base, calibration_base + region_size),
        measurement_range=(measurement_base, measurement_base + region_size),
    )
    for name, value in initial:
        memory.set(name, value)
    memory.calibration_generation = 0
    return memory
