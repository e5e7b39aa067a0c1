"""The plan's ``ecu:`` section -> :class:`benchctl.ecu.config.EcuConfig`.

Keys (see ``configs/example-plan.yaml``)::

    ecu:
      transport: {type: can, interface, channel, bitrate, fd, data_bitrate,
                  can_id_master, can_id_slave, extended_id, max_dlc_required, padding_value}
               | {type: eth, protocol: tcp|udp, host, port}
      timeout_s, connect_retries, retries, safe_state_timeout_s, seed_key, a2l,
      a2l_include_path: [dir, ...], symbols: [...], limits: {name: [lo, hi]}

Paths (``a2l``, ``a2l_include_path``, a ``seed_key`` library) are resolved relative to
the plan file.
``a2l: sim`` names the simulator's own A2L and makes the plan dry-run-only.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchctl.ecu.config import DATA_TYPES, CanTransport, EcuConfig, EthTransport, SymbolDef
from benchctl.plan.reader import (
    Invalid,
    Section,
    check_range,
    convert_item,
    describe,
    to_float,
    to_int,
    to_name,
)

CAN_ID_MAX_11BIT = 0x7FF
CAN_ID_MAX_29BIT = 0x1FFF_FFFF
XCP_ADDRESS_MAX = 0xFFFF_FFFF
DTYPE_SIZES: dict[str, int] = {
    "U8": 1, "I8": 1, "U16": 2, "I16": 2, "U32": 4, "I32": 4, "U64": 8, "I64": 8, "F32": 4, "F64": 8,
}
SIM_A2L = "sim"
"""``ecu.a2l`` value naming the simulator's own generated A2L."""

_FUNCTION_REF = re.compile(r"^[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
_LIBRARY = re.compile(r"\.(?:so(?:\.\d+)*|dll|dylib)$", re.IGNORECASE)
_LITERAL_KEY = re.compile(r"^(?:0x)?[0-9A-Fa-f]{2}(?:[\s:,-]?[0-9A-Fa-f]{2}){3,}$")


@dataclass(frozen=True)
class EcuSection:
    """What the ``ecu:`` section yields.

    Attributes
    ----------
    config : EcuConfig or None
        ``None`` when the section is absent or invalid.
    sim_a2l : bool
        ``a2l: sim`` was given.
    """

    config: EcuConfig | None
    sim_a2l: bool = False


def read_ecu(ecu: Section, plan_dir: Path, *, has_sim: bool) -> EcuSection:
    """Validate the ``ecu:`` section, recording every problem in ``ecu.log``.

    Parameters
    ----------
    ecu : Section
        The ``ecu:`` mapping.
    plan_dir : Path
        Directory of the plan file, for relative paths.
    has_sim : bool
        The plan has a ``sim:`` section (needed for ``a2l: sim``).

    Returns
    -------
    EcuSection
    """
    transport_section = ecu.section("transport", required=True)
    transport = read_transport(transport_section) if transport_section else None
    timeout_s = ecu.number("timeout_s", default=2.0, gt=0)
    retries = ecu.integer("connect_retries", default=2, ge=0, le=100)
    command_retries = ecu.integer("retries", default=2, ge=0, le=20)
    safe_state_timeout_s = ecu.number("safe_state_timeout_s", default=60.0, gt=0)
    include_path = read_include_path(ecu, plan_dir)
    seed_key = ecu.get("seed_key", lambda v: _seed_key(v, plan_dir))
    a2l_text = ecu.get("a2l", _text)
    sim_a2l = a2l_text == SIM_A2L
    a2l: Path | None = None
    if sim_a2l and not has_sim:
        ecu.log.add(ecu.where("a2l"), "'sim' (the simulator's A2L) needs a sim: section")
    elif a2l_text is not None and not sim_a2l:
        a2l = _existing_file(ecu, "a2l", a2l_text, plan_dir)
    symbols = read_symbols(ecu)
    limits = read_limits(ecu)
    if "a2l" not in ecu.mapping and not ecu.mapping.get("symbols"):
        ecu.missing("a2l", "needs a2l: (an A2L file) or symbols: (a symbol table) to resolve names")
    ecu.finish()
    if None in (transport, timeout_s, retries, command_retries, safe_state_timeout_s, include_path, symbols,
                limits):
        return EcuSection(None, sim_a2l)
    config = EcuConfig(
        transport=transport,  # type: ignore[arg-type]
        timeout_s=timeout_s,  # type: ignore[arg-type]
        connect_retries=retries,  # type: ignore[arg-type]
        retries=command_retries,  # type: ignore[arg-type]
        safe_state_timeout_s=safe_state_timeout_s,  # type: ignore[arg-type]
        a2l_include_path=include_path,  # type: ignore[arg-type]
        seed_key=seed_key,
        a2l=a2l,
        symbols=symbols,  # type: ignore[arg-type]
        limits=limits,  # type: ignore[arg-type]
    )
    return EcuSection(config, sim_a2l)


def read_include_path(ecu: Section, plan_dir: Path) -> tuple[Path, ...] | None:
    """Validate ``ecu.a2l_include_path``: existing directories (relative to the plan's folder)."""
    items = ecu.sequence("a2l_include_path", what="directories")
    if items is None:
        return None if ecu.has("a2l_include_path") else ()
    directories: list[Path] = []
    ok = True
    for index, item in enumerate(items):
        key = ecu.where("a2l_include_path") + (index,)
        if not isinstance(item, str) or not item.strip():
            ecu.log.add(key, f"expected a directory, got {describe(item)}")
            ok = False
            continue
        path = Path(item).expanduser()
        path = path if path.is_absolute() else plan_dir / path
        if not path.is_dir():
            ecu.log.add(key, f"directory not found: {path} (relative paths start at the plan's folder)")
            ok = False
            continue
        directories.append(path.resolve())
    return tuple(directories) if ok else None


def read_transport(section: Section) -> CanTransport | EthTransport | None:
    """Validate ``ecu.transport`` (``type: can`` or ``type: eth``)."""
    kind = section.string("type", required=True, choices=("can", "eth"))
    if kind is None:  # the other keys cannot be judged without the type
        for key in section.mapping:
            section.has(key)
        return None
    if kind == "eth":
        protocol = section.string("protocol", required=True, choices=("tcp", "udp"))
        host = section.string("host", required=True)
        port = section.integer("port", default=5555, ge=1, le=65535)
        section.finish()
        if None in (protocol, host, port):
            return None
        return EthTransport(protocol=protocol, host=host, port=port)  # type: ignore[arg-type]
    interface = section.string("interface", required=True)
    channel = section.get("channel", _channel, required=True)
    bitrate = section.integer("bitrate", default=500_000, gt=0)
    fd = section.boolean("fd", default=False)
    data_bitrate = section.get("data_bitrate", _positive_int, nullable=True)
    max_dlc_required = section.boolean("max_dlc_required", default=False)
    padding_value = section.integer("padding_value", default=0, ge=0, le=255)
    extended = section.boolean("extended_id", default=False)
    check_id = _can_id_check(bool(extended))
    master = section.get("can_id_master", to_int, default=0x7E0, check=check_id)
    slave = section.get("can_id_slave", to_int, default=0x7E1, check=check_id)
    section.finish()
    if master is not None and master == slave:
        section.log.add(section.where("can_id_slave"), f"must differ from can_id_master (0x{master:X})")
        return None
    if data_bitrate is not None and bitrate is not None and data_bitrate < bitrate:
        section.log.add(section.where("data_bitrate"), f"must be >= bitrate ({bitrate}), got {data_bitrate}")
        return None
    if None in (interface, channel, bitrate, fd, extended, master, slave, max_dlc_required, padding_value):
        return None
    return CanTransport(
        interface=interface, channel=channel, bitrate=bitrate, fd=fd,  # type: ignore[arg-type]
        data_bitrate=data_bitrate, can_id_master=master, can_id_slave=slave,  # type: ignore[arg-type]
        extended_id=extended, max_dlc_required=max_dlc_required,  # type: ignore[arg-type]
        padding_value=padding_value,  # type: ignore[arg-type]
    )


def read_symbols(ecu: Section) -> tuple[SymbolDef, ...] | None:
    """Validate ``ecu.symbols``: a list of symbol definitions, unique, not overlapping."""
    items = ecu.sequence("symbols", what="symbols ({name: ..., address: ..., ...})")
    if items is None:
        return () if "symbols" not in ecu.mapping else None
    symbols: list[SymbolDef] = []
    first_index: dict[str, int] = {}
    ok = True
    for index, item in enumerate(items):
        section = Section.of(ecu.log, (*ecu.where("symbols"), index), item)
        symbol = _symbol(section) if section else None
        if symbol is None:
            ok = False
            continue
        if symbol.name in first_index:
            ecu.log.add((*ecu.where("symbols"), index, "name"),
                        f"symbol {symbol.name!r} is already defined in symbols[{first_index[symbol.name]}]")
            ok = False
            continue
        first_index[symbol.name] = index
        symbols.append(symbol)
    ok = _check_overlaps(ecu, symbols, first_index) and ok
    return tuple(symbols) if ok else None


def _symbol(section: Section) -> SymbolDef | None:
    name = section.name("name", required=True)
    address = section.get("address", to_int, required=True,
                          check=lambda v: check_range(v, ge=0, le=XCP_ADDRESS_MAX))
    extension = section.integer("extension", default=0, ge=0, le=255)
    dtype = section.string("dtype", required=True, choices=DATA_TYPES)
    kind = section.string("kind", required=True, choices=("calibration", "measurement"))
    factor = section.get("factor", to_float, default=1.0, check=_nonzero)
    offset = section.number("offset", default=0.0)
    unit = section.get("unit", _text_or_empty, default="")
    lower = section.number("lower", nullable=True)
    upper = section.number("upper", nullable=True)
    section.finish()
    if lower is not None and upper is not None and lower > upper:
        section.log.add(section.where("upper"), f"must be >= lower ({lower:g}), got {upper:g}")
        return None
    if None in (name, address, extension, dtype, kind, factor, offset, unit):
        return None
    return SymbolDef(
        name=name, address=address, dtype=dtype, kind=kind, extension=extension,  # type: ignore[arg-type]
        factor=factor, offset=offset, unit=unit, lower=lower, upper=upper,  # type: ignore[arg-type]
    )


def _check_overlaps(ecu: Section, symbols: list[SymbolDef], index_of: dict[str, int]) -> bool:
    ordered = sorted(symbols, key=lambda s: (s.extension, s.address))
    ok = True
    for before, after in zip(ordered, ordered[1:]):
        end = before.address + DTYPE_SIZES[before.dtype]
        if after.extension == before.extension and after.address < end:
            ecu.log.add(
                (*ecu.where("symbols"), index_of[after.name], "address"),
                f"0x{after.address:X} overlaps {before.name!r} "
                f"(0x{before.address:X}..0x{end - 1:X}, {before.dtype})",
            )
            ok = False
    return ok


def read_limits(ecu: Section) -> dict[str, tuple[float, float]] | None:
    """Validate ``ecu.limits``: ``{calibration: [lower, upper]}`` with lower <= upper."""
    section = ecu.section("limits")
    if section is None:
        return {} if "limits" not in ecu.mapping else None
    limits: dict[str, tuple[float, float]] = {}
    ok = True
    for name, value in section.mapping.items():
        section.has(name)
        path = section.where(name)
        if convert_item(ecu.log, path, name, to_name) is None:
            ok = False
            continue
        pair = convert_item(ecu.log, path, value, _limit_pair)
        if pair is None:
            ok = False
            continue
        limits[name] = pair
    return limits if ok else None


def _limit_pair(value: Any) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise Invalid(f"expected [lower, upper], got {describe(value)}")
    lower, upper = (to_float(v) for v in value)
    if lower > upper:
        raise Invalid(f"lower {lower:g} is above upper {upper:g}")
    return (lower, upper)


def _seed_key(value: Any, plan_dir: Path) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        raise Invalid("looks like a literal key: never put a key or password in a plan; "
                      "name a function ('package.module:function') or a library that computes it")
    text = _text(value).strip()
    if _FUNCTION_REF.match(text):
        return text
    if _LIBRARY.search(text):
        path = Path(text).expanduser()
        path = path if path.is_absolute() else plan_dir / path
        if not path.is_file():
            raise Invalid(f"seed & key library not found: {path}")
        return str(path.resolve())
    if _LITERAL_KEY.match(text.replace(" ", "")) or _LITERAL_KEY.match(text):
        raise Invalid("looks like a literal key: never put a key or password in a plan; "
                      "name a function ('package.module:function') or a library that computes it")
    raise Invalid("expected 'package.module:function' or a path to a .so/.dll exporting "
                  "XCP_ComputeKeyFromSeed (never a key or password)")


def _existing_file(ecu: Section, key: str, text: str, plan_dir: Path) -> Path | None:
    path = Path(text).expanduser()
    path = path if path.is_absolute() else plan_dir / path
    if not path.is_file():
        ecu.log.add(ecu.where(key), f"file not found: {path} (relative paths start at the plan's folder)")
        return None
    return path.resolve()


def _text(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise Invalid(f"expected a non-empty string, got {describe(value)}")
    return value


def _text_or_empty(value: Any) -> str:
    if not isinstance(value, str):
        raise Invalid(f"expected a string, got {describe(value)}")
    return value


def _channel(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return _text(value)


def _positive_int(value: Any) -> int:
    number = to_int(value)
    check_range(number, gt=0)
    return number


def _nonzero(value: float) -> None:
    if value == 0:
        raise Invalid("must not be 0 (physical = factor * raw + offset)")


def _can_id_check(extended: bool) -> Callable[[int], None]:
    limit = CAN_ID_MAX_29BIT if extended else CAN_ID_MAX_11BIT

    def check(can_id: int) -> None:
        if can_id & 0x8000_0000:
            raise Invalid(f"0x{can_id:X} carries the 29-bit flag 0x80000000: give the bare id "
                          "and set extended_id: true")
        if not 0 <= can_id <= limit:
            width = "29-bit" if extended else "11-bit (set extended_id: true for 29-bit)"
            raise Invalid(f"0x{can_id:X} is outside the {width} range 0..0x{limit:X}")

    return check
