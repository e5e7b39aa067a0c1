"""ECU symbols: one neutral model (:class:`EcuSymbol`) from an A2L file or a table.

An A2L file is read by :mod:`benchctl.ecu.a2l` (pya2ldb, imported lazily, only when a
plan names an A2L file). The plan's own symbol table
(:class:`benchctl.ecu.config.SymbolDef`) wins over the A2L for the same name.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from benchctl.ecu.config import EcuConfig, SymbolDef
from benchctl.ecu.conversion import ByteOrder, Conversion, ValueCodec, data_type_info, make_conversion
from benchctl.errors import SymbolError

if TYPE_CHECKING:
    from benchctl.ecu.a2l import A2lDescription

Kind = Literal["calibration", "measurement"]


@dataclass(frozen=True)
class Limits:
    """One pair of physical limits and where it comes from.

    Attributes
    ----------
    lower, upper : float
        Inclusive physical limits.
    source : str
        ``"A2L"``, ``"A2L EXTENDED_LIMITS"``, ``"plan"`` or ``"data type"``.
    """

    lower: float
    upper: float
    source: str

    def contains(self, value: float) -> bool:
        """Whether ``lower <= value <= upper``."""
        return self.lower <= value <= self.upper

    def describe(self) -> str:
        """``[lower, upper] (source)``."""
        return f"[{self.lower:g}, {self.upper:g}] ({self.source})"


@dataclass(frozen=True, eq=False)
class EcuSymbol:
    """One scalar ECU object, wherever it was described.

    Attributes
    ----------
    name : str
    address : int
        ECU address.
    extension : int
        XCP address extension.
    dtype : str
        ``U8`` ... ``F64``.
    kind : {"calibration", "measurement"}
        ``calibration`` is an A2L ``CHARACTERISTIC``, the only kind that may be written.
    conversion : Conversion
        Raw <-> physical.
    unit : str
        Physical unit.
    lower, upper : float or None
        The object's physical limits (A2L lower/upper limit); ``None`` = data type range.
    extended_lower, extended_upper : float or None
        A2L ``EXTENDED_LIMITS``, if any.
    read_only : bool
        ``READ_ONLY`` or a ``CALIBRATION_ACCESS`` that forbids writing.
    byte_order : {"little", "big"} or None
        Memory byte order from the A2L; ``None`` = the ECU's (from CONNECT).
    event_channel : int or None
        A measurement's default XCP event channel (``DAQ_EVENT``), if described.
    source : str
        ``"a2l"`` or ``"table"``.
    description : str
    """

    name: str
    address: int
    dtype: str
    kind: Kind
    conversion: Conversion
    extension: int = 0
    unit: str = ""
    lower: float | None = None
    upper: float | None = None
    extended_lower: float | None = None
    extended_upper: float | None = None
    read_only: bool = False
    byte_order: ByteOrder | None = None
    event_channel: int | None = None
    source: str = "table"
    description: str = ""

    @property
    def size_bytes(self) -> int:
        """Size of the value in ECU memory."""
        return data_type_info(self.dtype).size_bytes

    @property
    def is_calibration(self) -> bool:
        """Whether this is a calibration object (a ``CHARACTERISTIC``)."""
        return self.kind == "calibration"

    def codec(self, default_byte_order: ByteOrder = "little") -> ValueCodec:
        """A codec for this object; ``default_byte_order`` applies if the A2L names none."""
        return ValueCodec(self.dtype, self.conversion, self.byte_order or default_byte_order)

    def limits(self) -> list[Limits]:
        """The object's own limits: A2L lower/upper (else the data type's), and extended."""
        result = []
        if self.lower is not None or self.upper is not None:
            codec_low, codec_high = self.codec().physical_range()
            result.append(
                Limits(
                    codec_low if self.lower is None else self.lower,
                    codec_high if self.upper is None else self.upper,
                    "A2L" if self.source == "a2l" else "symbol table",
                )
            )
        if self.extended_lower is not None and self.extended_upper is not None:
            result.append(Limits(self.extended_lower, self.extended_upper, "A2L EXTENDED_LIMITS"))
        return result


@dataclass(frozen=True)
class EventInfo:
    """One XCP event channel.

    Attributes
    ----------
    channel : int
        Event channel number.
    name : str
    cycle_s : float or None
        Cycle time; ``None`` if not cyclic or unknown.
    """

    channel: int
    name: str
    cycle_s: float | None


class SymbolTable:
    """Name -> :class:`EcuSymbol`, and the ECU's event channels.

    Parameters
    ----------
    symbols : iterable of EcuSymbol
    events : iterable of EventInfo
    unsupported : mapping name -> reason
        Names that exist but cannot be used (reported by :meth:`resolve`).
    epk : str or None
        The A2L's ``MOD_PAR EPK`` (the software version it describes), if it has one.
    """

    def __init__(
        self,
        symbols: Iterable[EcuSymbol],
        events: Iterable[EventInfo] = (),
        unsupported: Mapping[str, str] | None = None,
        epk: str | None = None,
    ) -> None:
        self._symbols: dict[str, EcuSymbol] = {s.name: s for s in symbols}
        self.events: tuple[EventInfo, ...] = tuple(events)
        self._unsupported = dict(unsupported or {})
        self.epk = epk

    def __contains__(self, name: object) -> bool:
        return name in self._symbols

    def __len__(self) -> int:
        return len(self._symbols)

    def __iter__(self) -> Iterator[EcuSymbol]:
        return iter(self._symbols.values())

    def names(self) -> list[str]:
        """All resolvable names, sorted."""
        return sorted(self._symbols)

    def resolve(self, name: str) -> EcuSymbol:
        """The symbol called ``name``.

        Raises
        ------
        SymbolError
            Unknown name (with close matches), or an object benchctl cannot use.
        """
        try:
            return self._symbols[name]
        except KeyError:
            pass
        if name in self._unsupported:
            raise SymbolError(f"{name}: {self._unsupported[name]}")
        by_lower = {n.lower(): n for n in self._symbols}
        close = [by_lower[c] for c in difflib.get_close_matches(name.lower(), list(by_lower), n=3)]
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise SymbolError(f"{name}: not in the A2L or the symbol table{hint}")

    def event(self, event: int | str) -> EventInfo:
        """Resolve an event by name (from the A2L) or by channel number.

        A channel number the A2L does not describe is accepted with unknown cycle time.

        Raises
        ------
        SymbolError
            An event name the A2L does not list, or a negative channel.
        """
        if isinstance(event, bool) or not isinstance(event, (int, str)):
            raise SymbolError(f"event must be a name or a channel number, got {event!r}")
        if isinstance(event, int):
            if event < 0:
                raise SymbolError(f"event channel must be >= 0, got {event}")
            for info in self.events:
                if info.channel == event:
                    return info
            return EventInfo(event, f"channel {event}", None)
        for info in self.events:
            if info.name == event:
                return info
        if event.strip().isdigit():
            return self.event(int(event))
        known = ", ".join(repr(e.name) for e in self.events) or "none (no A2L event list)"
        raise SymbolError(f"event {event!r} is not in the A2L's XCP event list (known: {known})")


def symbol_from_def(definition: SymbolDef) -> EcuSymbol:
    """Turn one plan symbol table entry into an :class:`EcuSymbol`.

    Raises
    ------
    SymbolError
        Unknown data type or unusable conversion.
    """
    data_type_info(definition.dtype)
    try:
        conversion = make_conversion("LINEAR", factor=definition.factor, offset=definition.offset)
    except SymbolError as exc:
        raise SymbolError(f"{definition.name}: {exc}") from exc
    return EcuSymbol(
        name=definition.name,
        address=int(definition.address),
        extension=int(definition.extension),
        dtype=definition.dtype,
        kind=definition.kind,
        conversion=conversion,
        unit=definition.unit,
        lower=definition.lower,
        upper=definition.upper,
        source="table",
    )


def build_symbol_table(config: EcuConfig, *, a2l: A2lDescription | None = None) -> SymbolTable:
    """All symbols of a plan: the A2L's (if any), overridden by the plan's table.

    Parameters
    ----------
    config : EcuConfig
    a2l : A2lDescription, optional
        An already loaded A2L; loaded from ``config.a2l`` when not given.
    """
    if a2l is None and config.a2l is not None:
        from benchctl.ecu.a2l import load_a2l

        a2l = load_a2l(config.a2l, config.a2l_include_path)
    symbols: dict[str, EcuSymbol] = dict(a2l.symbols) if a2l else {}
    unsupported = dict(a2l.unsupported) if a2l else {}
    for definition in config.symbols:
        symbols[definition.name] = symbol_from_def(definition)
        unsupported.pop(definition.name, None)
    return SymbolTable(symbols.values(), a2l.events if a2l else (), unsupported, a2l.epk if a2l else None)
