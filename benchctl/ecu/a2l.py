"""Reading an A2L file with pya2ldb into benchctl's neutral symbol model.

pya2ldb (import name ``pya2l``, GPLv2) is an optional extra, imported lazily and only
when a plan names an A2L file; the A2L is parsed in memory (no ``.a2ldb`` is written).

Supported: scalar ``CHARACTERISTIC`` (type ``VALUE``) and scalar ``MEASUREMENT``
objects with ``COMPU_METHOD`` ``IDENTICAL``, ``LINEAR``, ``RAT_FUNC`` (linear case)
and ``TAB_VERB``; ``EXTENDED_LIMITS``, ``READ_ONLY``, ``CALIBRATION_ACCESS``,
``ECU_ADDRESS_EXTENSION``, ``BYTE_ORDER`` (object and ``MOD_COMMON``); the XCP
``IF_DATA`` ``EVENT`` list and a measurement's ``DAQ_EVENT``. Other objects are listed
in :attr:`A2lDescription.unsupported` with the reason, which name resolution reports.
"""

from __future__ import annotations

import logging
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from benchctl.ecu.a2l_include import IncludeNotFound, prepared_a2l
from benchctl.ecu.conversion import ByteOrder, Conversion, make_conversion
from benchctl.ecu.symbols import EcuSymbol, EventInfo
from benchctl.errors import InputError, SymbolError

#: A2L data type names -> benchctl data type names.
A2L_DATA_TYPES: Mapping[str, str] = MappingProxyType(
    {
        "UBYTE": "U8",
        "SBYTE": "I8",
        "UWORD": "U16",
        "SWORD": "I16",
        "ULONG": "U32",
        "SLONG": "I32",
        "A_UINT64": "U64",
        "A_INT64": "I64",
        "FLOAT32_IEEE": "F32",
        "FLOAT64_IEEE": "F64",
    }
)

#: A2L BYTE_ORDER -> byte order of the value in memory.
A2L_BYTE_ORDERS: Mapping[str, ByteOrder] = MappingProxyType(
    {"MSB_LAST": "little", "LITTLE_ENDIAN": "little", "MSB_FIRST": "big", "BIG_ENDIAN": "big"}
)

#: XCP IF_DATA event time units -> seconds (ASAM XCP ``EVENT`` ``TIME_CYCLE`` unit).
XCP_EVENT_TIME_UNIT_S: Mapping[int, float] = MappingProxyType(
    {0: 1e-9, 1: 1e-8, 2: 1e-7, 3: 1e-6, 4: 1e-5, 5: 1e-4, 6: 1e-3, 7: 1e-2, 8: 1e-1, 9: 1.0,
     10: 1e-12, 11: 1e-11, 12: 1e-10}
)


_LOG = logging.getLogger(__name__)


class A2lError(InputError):
    """The A2L file cannot be read."""


@dataclass(frozen=True)
class A2lDescription:
    """What benchctl uses of one A2L file.

    Attributes
    ----------
    path : Path
    symbols : mapping name -> EcuSymbol
    events : tuple of EventInfo
        From the module's XCP ``IF_DATA``.
    byte_order : {"little", "big"} or None
        ``MOD_COMMON BYTE_ORDER``.
    unsupported : mapping name -> str
        Objects present but not usable, with the reason.
    epk : str or None
        ``MOD_PAR EPK``: the software version the A2L describes (None if it names none).
    """

    path: Path
    symbols: Mapping[str, EcuSymbol]
    events: tuple[EventInfo, ...]
    byte_order: ByteOrder | None
    unsupported: Mapping[str, str]
    epk: str | None = None


# --- XCP IF_DATA, from the raw text (pya2l parses IF_DATA only if the A2L has an A2ML section) ---

_EVENT_RE = re.compile(
    r'/begin\s+EVENT\s+"([^"]*)"\s+"([^"]*)"\s+(\S+)\s+(\w+)\s+(\S+)\s+(\S+)\s+(\S+)', re.S
)
_DAQ_EVENT_RE = re.compile(r"/begin\s+DAQ_EVENT\b.*?\bEVENT\s+(0[xX][0-9a-fA-F]+|\d+)", re.S)


def _int(text: str) -> int:
    return int(text, 0)


def parse_xcp_events(if_data_text: str) -> tuple[EventInfo, ...]:
    """The ``EVENT`` list of an XCP ``IF_DATA`` block, in order.

    Parameters
    ----------
    if_data_text : str
        Raw ``/begin IF_DATA XCP ... /end IF_DATA`` text.

    Returns
    -------
    tuple of EventInfo
        One per ``/begin EVENT "name" "short" channel type max_lists cycle unit ...``.
    """
    events = []
    for match in _EVENT_RE.finditer(if_data_text):
        name, _short, channel, _type, _max_lists, cycle, unit = match.groups()
        try:
            cycle_count, unit_code = _int(cycle), _int(unit)
            channel_number = _int(channel)
        except ValueError:
            continue
        unit_s = XCP_EVENT_TIME_UNIT_S.get(unit_code)
        cycle_s = cycle_count * unit_s if (unit_s is not None and cycle_count > 0) else None
        events.append(EventInfo(channel_number, name, cycle_s))
    return tuple(events)


def parse_daq_event(if_data_text: str) -> int | None:
    """The first event channel of a measurement's XCP ``DAQ_EVENT`` list, if any."""
    match = _DAQ_EVENT_RE.search(if_data_text)
    return _int(match.group(1)) if match else None


# --- pya2l model -> EcuSymbol ---


#: pya2l's loggers (``pya2l.<name>``); each gets a do-nothing handler in advance, so that
#: pya2l does not attach its own (rich) console handler to it.
PYA2L_LOGGERS = ("pya2l", "pya2l.A2LDB", "pya2l.IF_DATA", "pya2l.Preprocessor", "pya2l.ifdata",
                 "pya2l.functions")


def _quiet_pya2l() -> None:
    """Nothing pya2l logs reaches a console: every A2L problem becomes one A2lError line.

    pya2l's ``Logger`` adds a rich console handler to its logger unless that logger (or
    the root logger) has a handler, and logs a failed parse with its traceback. Its
    loggers get a NullHandler, the handlers it added are removed, and ``pya2l`` stops
    propagation.
    """
    names = set(PYA2L_LOGGERS) | {n for n in logging.root.manager.loggerDict if n.startswith("pya2l.")}
    for name in names:
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            if not isinstance(handler, logging.NullHandler):
                logger.removeHandler(handler)
        if not logger.handlers:
            logger.addHandler(logging.NullHandler())
    logging.getLogger("pya2l").propagate = False


def _import_pya2l() -> tuple[Any, Any]:
    from benchctl.ecu.pyxcp_config import import_preserving_hooks

    try:
        pya2l = import_preserving_hooks("pya2l")
        model = import_preserving_hooks("pya2l.model")
        _quiet_pya2l()
    except ImportError as exc:
        raise A2lError(
            "reading an A2L file needs pya2ldb: pip install 'benchctl[a2l]' "
            "(or describe the symbols in the plan's ecu.symbols table)"
        ) from exc
    return pya2l, model


def load_a2l(path: str | Path, include_path: Sequence[str | Path] = ()) -> A2lDescription:
    """Read an A2L file (in memory; no ``.a2ldb`` is written next to it).

    Parameters
    ----------
    path : str or Path
    include_path : sequence of str or Path
        Folders searched for ``/include`` files after the A2L's own (``ecu.a2l_include_path``).

    Raises
    ------
    A2lError
        The file or an included one is missing, pya2ldb is not installed, or the file
        cannot be parsed: one line naming the file (and the line when known). pya2l
        itself logs nothing.
    """
    a2l_path = Path(path)
    if not a2l_path.is_file():
        raise A2lError("A2L file not found", file=str(a2l_path))
    pya2l, model = _import_pya2l()
    try:
        with prepared_a2l(a2l_path, [Path(p) for p in include_path]) as parsed:
            _quiet_pya2l()
            with _native_stderr_to_log():
                session = pya2l.import_a2l(str(parsed), in_memory=True, progress_bar=False, loglevel="CRITICAL")
    except IncludeNotFound as exc:
        raise A2lError(str(exc), file=str(a2l_path), line=exc.line) from exc
    except Exception as exc:  # pya2l raises assorted types (OSError, RuntimeError, ...)
        raise A2lError(f"cannot parse A2L: {_one_line(exc)}", file=str(a2l_path)) from exc
    finally:
        _quiet_pya2l()  # loggers pya2l created while parsing
    try:
        return _describe(session, model, a2l_path)
    finally:
        session.close()


@contextmanager
def _native_stderr_to_log() -> Iterator[None]:
    """pya2l's C++ parser writes warnings to the process's stderr: log them (DEBUG) instead.

    File descriptor 2 points at a temporary file while pya2l parses; lines pya2l wrote
    (``[WARNING (pya2l.AMLParser)] ...``) go to this module's logger, anything else is
    written back to stderr afterwards.
    """
    try:
        saved = os.dup(2)
    except OSError:  # no usable stderr: nothing to protect
        yield
        return
    with tempfile.TemporaryFile() as capture:
        sys.stderr.flush()
        os.dup2(capture.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            text = capture.read().decode("utf-8", "replace")
    other = []
    for line in text.splitlines():
        if "(pya2l." in line:
            _LOG.debug("pya2l: %s", line)
        elif line.strip():
            other.append(line)
    if other:
        sys.stderr.write("\n".join(other) + "\n")


def _one_line(exc: BaseException) -> str:
    """An exception's text on one line, without pya2l's ``[ERROR (pya2l.X)]`` prefixes."""
    text = re.sub(r"\[(?:ERROR|CRITICAL|WARNING) \(pya2l[.\w]*\)\]:?\s*", "", str(exc))
    return " ".join(text.split()) or type(exc).__name__


def _byte_order_of(item: Any) -> ByteOrder | None:
    element = getattr(item, "byte_order", None)
    if element is None:
        return None
    try:
        return A2L_BYTE_ORDERS[str(element.byteOrder)]
    except KeyError as exc:
        raise SymbolError(f"BYTE_ORDER {element.byteOrder} is not supported") from exc


def _conversion_of(session: Any, model: Any, name: str) -> tuple[Conversion, str]:
    if name == "NO_COMPU_METHOD":
        return make_conversion("IDENTICAL"), ""
    method = session.query(model.CompuMethod).filter_by(name=name).first()
    if method is None:
        raise SymbolError(f"COMPU_METHOD {name} is not defined")
    unit = method.unit or ""
    kind = str(method.conversionType)
    if kind == "LINEAR":
        coeffs = method.coeffs_linear
        if coeffs is None:
            raise SymbolError(f"COMPU_METHOD {name}: LINEAR without COEFFS_LINEAR")
        return make_conversion("LINEAR", factor=coeffs.a, offset=coeffs.b), unit
    if kind == "RAT_FUNC":
        c = method.coeffs
        if c is None:
            raise SymbolError(f"COMPU_METHOD {name}: RAT_FUNC without COEFFS")
        return make_conversion("RAT_FUNC", coefficients=(c.a, c.b, c.c, c.d, c.e, c.f)), unit
    if kind == "TAB_VERB":
        ref = method.compu_tab_ref
        vtab = (
            session.query(model.CompuVtab).filter_by(name=ref.conversionTable).first()
            if ref is not None
            else None
        )
        if vtab is None:
            raise SymbolError(f"COMPU_METHOD {name}: TAB_VERB without a COMPU_VTAB")
        table = {int(p.inVal): str(p.outVal) for p in vtab.pairs}
        default = vtab.default_value.display_string if vtab.default_value is not None else None
        return make_conversion("TAB_VERB", table=table, default_text=default), unit
    return make_conversion(kind), unit


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _characteristic(session: Any, model: Any, item: Any, module_order: ByteOrder | None) -> EcuSymbol:
    if str(item.type) != "VALUE":
        raise SymbolError(f"is a {item.type} CHARACTERISTIC; only scalar VALUE objects are supported")
    layout = session.query(model.RecordLayout).filter_by(name=item.deposit).first()
    if layout is None or layout.fnc_values is None:
        raise SymbolError(f"RECORD_LAYOUT {item.deposit} is missing or has no FNC_VALUES")
    a2l_type = str(layout.fnc_values.datatype)
    if a2l_type not in A2L_DATA_TYPES:
        raise SymbolError(f"data type {a2l_type} is not supported")
    conversion, unit = _conversion_of(session, model, item.conversion)
    access = getattr(item, "calibration_access", None)
    no_write = access is not None and str(access.type) in ("NO_CALIBRATION", "NOT_IN_MCD_SYSTEM", "OFFLINE_CALIBRATION")
    extended = item.extended_limits
    extension = item.ecu_address_extension
    return EcuSymbol(
        name=item.name,
        address=int(item.address),
        extension=int(extension.extension) if extension is not None else 0,
        dtype=A2L_DATA_TYPES[a2l_type],
        kind="calibration",
        conversion=conversion,
        unit=unit,
        lower=_finite_or_none(item.lowerLimit),
        upper=_finite_or_none(item.upperLimit),
        extended_lower=_finite_or_none(extended.lowerLimit) if extended is not None else None,
        extended_upper=_finite_or_none(extended.upperLimit) if extended is not None else None,
        read_only=bool(item.read_only) or no_write,
        byte_order=_byte_order_of(item) or module_order,
        source="a2l",
        description=item.longIdentifier or "",
    )


def _measurement(session: Any, model: Any, item: Any, module_order: ByteOrder | None) -> EcuSymbol:
    a2l_type = str(item.datatype)
    if a2l_type not in A2L_DATA_TYPES:
        raise SymbolError(f"data type {a2l_type} is not supported")
    if item.array_size is not None or item.matrix_dim is not None:
        raise SymbolError("is an array MEASUREMENT; only scalars are supported")
    if item.ecu_address is None:
        raise SymbolError("MEASUREMENT has no ECU_ADDRESS")
    conversion, unit = _conversion_of(session, model, item.conversion)
    extension = item.ecu_address_extension
    event_channel = None
    for section in item.if_data or ():
        event_channel = parse_daq_event(section.raw or "")
        if event_channel is not None:
            break
    return EcuSymbol(
        name=item.name,
        address=int(item.ecu_address.address),
        extension=int(extension.extension) if extension is not None else 0,
        dtype=A2L_DATA_TYPES[a2l_type],
        kind="measurement",
        conversion=conversion,
        unit=unit,
        lower=_finite_or_none(item.lowerLimit),
        upper=_finite_or_none(item.upperLimit),
        read_only=not bool(item.read_write),
        byte_order=_byte_order_of(item) or module_order,
        event_channel=event_channel,
        source="a2l",
        description=item.longIdentifier or "",
    )


def _describe(session: Any, model: Any, path: Path) -> A2lDescription:
    module = session.query(model.Module).first()
    if module is None:
        raise A2lError("no MODULE in the A2L", file=str(path))
    module_order = None
    if module.mod_common is not None and module.mod_common.byte_order is not None:
        module_order = A2L_BYTE_ORDERS.get(str(module.mod_common.byte_order.byteOrder))
    events: list[EventInfo] = []
    for section in module.if_data or ():
        events.extend(parse_xcp_events(section.raw or ""))
    symbols: dict[str, EcuSymbol] = {}
    unsupported: dict[str, str] = {}
    for query, build in (
        (model.Characteristic, _characteristic),
        (model.Measurement, _measurement),
    ):
        for item in session.query(query).all():
            try:
                symbols[item.name] = build(session, model, item, module_order)
            except SymbolError as exc:
                unsupported[item.name] = f"{exc} (in {path.name})"
    mod_par = module.mod_par
    epk_entry = mod_par.epk if mod_par is not None else None
    epk = str(epk_entry.identifier) if epk_entry is not None and epk_entry.identifier else None
    return A2lDescription(
        path=path,
        symbols=MappingProxyType(symbols),
        events=tuple(events),
        byte_order=module_order,
        unsupported=MappingProxyType(unsupported),
        epk=epk,
    )

