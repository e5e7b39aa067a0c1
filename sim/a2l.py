"""Write the A2L (ASAM MCD-2 MC, ASAP2 1.6.1) that describes the simulated ECU.

The file is generated from the ECU's own memory map (``ecu.memory.symbols``) and event
channels (``ecu.events``), so the A2L and the simulator can never disagree:

* one MEASUREMENT per measurement symbol, one CHARACTERISTIC (``VALUE``) per
  calibration, with address, data type, physical limits, unit and a COMPU_METHOD
  (``IDENTICAL`` for factor 1 / offset 0, else ``LINEAR`` with ``COEFFS_LINEAR factor
  offset``, i.e. physical = factor * raw + offset);
* one RECORD_LAYOUT per calibration data type;
* MEMORY_SEGMENTs for calibration and measurement RAM;
* the XCP IF_DATA (protocol layer, dynamic DAQ with 4-byte 1 us timestamps, one EVENT
  per ECU event channel, XCP_ON_CAN with the CAN ids and, on CAN FD, a ``CAN_FD``
  block: ``MAX_DLC``, ``CAN_FD_DATA_TRANSFER_BAUDRATE`` and ``MAX_DLC_REQUIRED`` if
  set - or XCP_ON_UDP_IP / XCP_ON_TCP_IP with port and address for a slave on
  Ethernet), preceded by the A2ML that declares it, so parsers (pya2ldb, INCA, CANape)
  can read it. PROTOCOL_LAYER announces the session's MAX_CTO / MAX_DTO (8 on classic
  CAN, up to 64 on CAN FD) and DAQ's MAX_ODT_ENTRY_SIZE follows MAX_DTO.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

from sim.xcp import constants as c
from sim.xcp.can_transport import CAN_EXTENDED_FLAG, CLASSIC_CAN, CanFrameFormat, CanIds
from sim.xcp.eth_transport import EthEndpoint

A2L_DATATYPES: Mapping[str, str] = MappingProxyType(
    {
        "U8": "UBYTE",
        "I8": "SBYTE",
        "U16": "UWORD",
        "I16": "SWORD",
        "U32": "ULONG",
        "I32": "SLONG",
        "F32": "FLOAT32_IEEE",
        "F64": "FLOAT64_IEEE",
    }
)
_INTEGER_DTYPES = frozenset(("U8", "I8", "U16", "I16", "U32", "I32"))
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")
_TIMEOUT_MS = 1000  # T1..T7 announced in PROTOCOL_LAYER
_SHORT_NAME_CHARS = 8

_A2ML = """\
    /begin A2ML
      struct Protocol_Layer {
        uint; uint; uint; uint; uint; uint; uint; uint;
        uchar;
        uint;
        enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
        enum { "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 };
        taggedstruct {
          ("OPTIONAL_CMD" enum {
            "GET_COMM_MODE_INFO" = 0xFB, "GET_ID" = 0xFA, "GET_SEED" = 0xF8, "UNLOCK" = 0xF7,
            "SET_MTA" = 0xF6, "UPLOAD" = 0xF5, "SHORT_UPLOAD" = 0xF4, "DOWNLOAD" = 0xF0,
            "DOWNLOAD_NEXT" = 0xEF, "SET_DAQ_PTR" = 0xE2, "WRITE_DAQ" = 0xE1, "SET_DAQ_LIST_MODE" = 0xE0,
            "START_STOP_DAQ_LIST" = 0xDE, "START_STOP_SYNCH" = 0xDD, "GET_DAQ_CLOCK" = 0xDC,
            "GET_DAQ_PROCESSOR_INFO" = 0xDA, "GET_DAQ_RESOLUTION_INFO" = 0xD9, "GET_DAQ_EVENT_INFO" = 0xD7,
            "FREE_DAQ" = 0xD6, "ALLOC_DAQ" = 0xD5, "ALLOC_ODT" = 0xD4, "ALLOC_ODT_ENTRY" = 0xD3
          })*;
          "COMMUNICATION_MODE_SUPPORTED" taggedunion {
            "BLOCK" taggedstruct { "SLAVE"; "MASTER" struct { uchar; uchar; }; };
            "INTERLEAVED" uchar;
          };
          "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
        };
      };
      struct Daq {
        enum { "STATIC" = 0, "DYNAMIC" = 1 };
        uint; uint; uchar;
        enum { "OPTIMISATION_TYPE_DEFAULT" = 0 };
        enum { "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3 };
        enum { "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0 };
        enum { "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1 };
        uchar;
        enum { "NO_OVERLOAD_INDICATION" = 0 };
        taggedstruct {
          "PRESCALER_SUPPORTED";
          block "TIMESTAMP_SUPPORTED" struct {
            uint;
            enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
            enum { "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3, "UNIT_10US" = 4,
                   "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7, "UNIT_100MS" = 8, "UNIT_1S" = 9 };
            taggedstruct { "TIMESTAMP_FIXED"; };
          };
          (block "EVENT" struct {
            char[101]; char[9]; uint;
            enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
            uchar; uchar; uchar; uchar;
          })*;
        };
      };
      taggedunion Daq_Event {
        "FIXED_EVENT_LIST" taggedstruct { ("EVENT" uint)*; };
      };
      struct CAN_Parameters {
        uint;
        taggedstruct {
          "CAN_ID_BROADCAST" ulong;
          "CAN_ID_MASTER" ulong;
          "CAN_ID_SLAVE" ulong;
          "BAUDRATE" ulong;
          "SAMPLE_POINT" uchar;
          "MAX_DLC_REQUIRED";
          block "CAN_FD" struct {
            taggedstruct {
              "MAX_DLC" uint;
              "CAN_FD_DATA_TRANSFER_BAUDRATE" ulong;
              "SAMPLE_POINT" uchar;
              "BTL_CYCLES" uchar;
              "SJW" uchar;
              "SYNC_EDGE" enum { "SINGLE" = 1, "DUAL" = 2 };
              "MAX_DLC_REQUIRED";
              "SECONDARY_SAMPLE_POINT" uchar;
              "TRANSCEIVER_DELAY_COMPENSATION" enum { "OFF" = 0, "ON" = 1 };
            };
          };
        };
      };
      struct Eth_Parameters {
        uint;
        uint;
        taggedunion { "HOST_NAME" char[256]; "ADDRESS" char[15]; };
      };
      taggedstruct Common_Parameters {
        block "PROTOCOL_LAYER" struct Protocol_Layer;
        block "DAQ" struct Daq;
        block "DAQ_EVENT" taggedunion Daq_Event;
      };
      block "IF_DATA" taggedunion if_data {
        "XCP" struct {
          taggedstruct Common_Parameters;
          taggedstruct {
            block "XCP_ON_CAN" struct {
              struct CAN_Parameters;
              taggedstruct Common_Parameters;
            };
            block "XCP_ON_UDP_IP" struct {
              struct Eth_Parameters;
              taggedstruct Common_Parameters;
            };
            block "XCP_ON_TCP_IP" struct {
              struct Eth_Parameters;
              taggedstruct Common_Parameters;
            };
          };
        };
      };
    /end A2ML
"""


class _SymbolLike(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def address(self) -> int: ...
    @property
    def dtype(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def unit(self) -> str: ...
    @property
    def lower(self) -> float: ...
    @property
    def upper(self) -> float: ...
    @property
    def factor(self) -> float: ...
    @property
    def offset(self) -> float: ...
    @property
    def description(self) -> str: ...
    @property
    def event(self) -> str | None: ...


class _EventLike(Protocol):
    @property
    def channel(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def period_s(self) -> float: ...


class _MemoryLike(Protocol):
    @property
    def symbols(self) -> tuple[_SymbolLike, ...]: ...
    @property
    def calibration_range(self) -> tuple[int, int]: ...
    @property
    def measurement_range(self) -> tuple[int, int]: ...


class _EcuLike(Protocol):
    @property
    def memory(self) -> _MemoryLike: ...
    @property
    def events(self) -> tuple[_EventLike, ...]: ...


def _string(text: str) -> str:
    """An A2L string literal (no quotes or line breaks inside)."""
    return '"' + " ".join(str(text).replace('"', "'").split()) + '"'


def _number(value: float) -> str:
    if not math.isfinite(value):
        raise ValueError(f"A2L limits must be finite, not {value}")
    return repr(float(value))


def _identifier(name: str) -> str:
    if not _IDENTIFIER.match(name):
        raise ValueError(f"{name!r} is not a valid A2L identifier")
    return name


def _compu_method(symbol: _SymbolLike) -> str:
    name = f"CM_{symbol.name}"
    if symbol.factor == 1.0 and symbol.offset == 0.0:
        display = '"%10.0"' if symbol.dtype in _INTEGER_DTYPES else '"%12.6"'
        body = f"IDENTICAL {display} {_string(symbol.unit)}"
    else:
        body = (
            f'LINEAR "%12.6" {_string(symbol.unit)}\n'
            f"      COEFFS_LINEAR {_number(symbol.factor)} {_number(symbol.offset)}"
        )
    return f'    /begin COMPU_METHOD {name} {_string("conversion of " + symbol.name)}\n      {body}\n    /end COMPU_METHOD\n'


def _measurement(symbol: _SymbolLike, channels: dict[str, int]) -> str:
    lines = [
        f"    /begin MEASUREMENT {_identifier(symbol.name)} {_string(symbol.description or symbol.name)}",
        f"      {A2L_DATATYPES[symbol.dtype]} CM_{symbol.name} 0 0 {_number(symbol.lower)} {_number(symbol.upper)}",
        f"      ECU_ADDRESS 0x{symbol.address:08X}",
        f"      PHYS_UNIT {_string(symbol.unit)}",
    ]
    channel = channels.get(symbol.event) if symbol.event is not None else None
    if channel is not None:
        lines += [
            "      /begin IF_DATA XCP",
            f"        /begin DAQ_EVENT FIXED_EVENT_LIST EVENT {channel} /end DAQ_EVENT",
            "      /end IF_DATA",
        ]
    lines.append("    /end MEASUREMENT")
    return "\n".join(lines) + "\n"


def _characteristic(symbol: _SymbolLike) -> str:
    return (
        f"    /begin CHARACTERISTIC {_identifier(symbol.name)} {_string(symbol.description or symbol.name)}\n"
        f"      VALUE 0x{symbol.address:08X} RL_{symbol.dtype} 0 CM_{symbol.name} "
        f"{_number(symbol.lower)} {_number(symbol.upper)}\n"
        f"      PHYS_UNIT {_string(symbol.unit)}\n"
        "    /end CHARACTERISTIC\n"
    )


def _record_layouts(dtypes: Iterable[str]) -> str:
    return "".join(
        f"    /begin RECORD_LAYOUT RL_{dtype}\n      FNC_VALUES 1 {A2L_DATATYPES[dtype]} ROW_DIR DIRECT\n"
        "    /end RECORD_LAYOUT\n"
        for dtype in sorted(set(dtypes))
    )


def _memory_segments(memory: _MemoryLike) -> str:
    segments = (
        ("CALRAM", "Calibration RAM", "DATA", memory.calibration_range),
        ("MEARAM", "Measurement RAM", "VARIABLES", memory.measurement_range),
    )
    body = "".join(
        f"      /begin MEMORY_SEGMENT {name} {_string(text)} {kind} RAM INTERN 0x{start:08X} 0x{end - start:X}"
        " -1 -1 -1 -1 -1\n      /end MEMORY_SEGMENT\n"
        for name, text, kind, (start, end) in segments
    )
    return f'    /begin MOD_PAR ""\n{body}    /end MOD_PAR\n'


def _can_id(value: int, extended: bool) -> str:
    return f"0x{(value | CAN_EXTENDED_FLAG) if extended else value:X}"


def _eth_block(endpoint: EthEndpoint) -> str:
    block = "XCP_ON_UDP_IP" if endpoint.protocol == "udp" else "XCP_ON_TCP_IP"
    return f"      /begin {block} 0x0100 {endpoint.port} ADDRESS {_string(endpoint.host)}\n      /end {block}\n"


def _can_fd_block(frame_format: CanFrameFormat) -> str:
    if not frame_format.fd:
        return "        MAX_DLC_REQUIRED\n" if frame_format.max_dlc_required else ""
    return (
        "        /begin CAN_FD\n"
        f"          MAX_DLC {frame_format.max_dlc}\n"
        f"          CAN_FD_DATA_TRANSFER_BAUDRATE {frame_format.data_bitrate}\n"
        + ("          MAX_DLC_REQUIRED\n" if frame_format.max_dlc_required else "")
        + "        /end CAN_FD\n"
    )


def _if_data(events: Sequence[_EventLike], can_ids: CanIds, bitrate: int, frame_format: CanFrameFormat,
             max_cto: int, max_dto: int, eth: EthEndpoint | None = None) -> str:
    commands = " ".join(f"OPTIONAL_CMD {command.name}" for command in c.Command if command.value not in (0xFF, 0xFE, 0xFD, 0xFC))
    event_blocks = "".join(
        f"        /begin EVENT {_string(event.name)} {_string(event.name[:_SHORT_NAME_CHARS])} {event.channel} DAQ 0xFF "
        f"{max(1, min(255, round(event.period_s * 1000.0)))} {c.EVENT_TIME_UNIT_1MS} 0\n        /end EVENT\n"
        for event in events
    )
    timeouts = " ".join([str(_TIMEOUT_MS)] * 7)
    return (
        "    /begin IF_DATA XCP\n"
        f"      /begin PROTOCOL_LAYER 0x0100 {timeouts} {max_cto} {max_dto}"
        " BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE\n"
        f"        {commands}\n"
        f"        COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE MASTER {c.MAX_BS} {c.MIN_ST_100US}\n"
        "      /end PROTOCOL_LAYER\n"
        f"      /begin DAQ DYNAMIC 16 {len(events)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE"
        f" IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {max_dto - 1}"
        " NO_OVERLOAD_INDICATION\n"
        "        PRESCALER_SUPPORTED\n"
        f"        /begin TIMESTAMP_SUPPORTED {c.TIMESTAMP_TICKS} SIZE_DWORD UNIT_1US\n        /end TIMESTAMP_SUPPORTED\n"
        f"{event_blocks}"
        "      /end DAQ\n"
        + (_eth_block(eth) if eth is not None else
        f"      /begin XCP_ON_CAN 0x0100\n"
        f"        CAN_ID_MASTER {_can_id(can_ids.master, can_ids.extended)}\n"
        f"        CAN_ID_SLAVE {_can_id(can_ids.slave, can_ids.extended)}\n"
        f"        BAUDRATE {bitrate}\n"
        f"{_can_fd_block(frame_format)}"
        "      /end XCP_ON_CAN\n")
        + "    /end IF_DATA\n"
    )  # fmt: skip


def render_a2l(
    ecu: _EcuLike,
    *,
    can_ids: CanIds | None = None,
    bitrate: int = 500_000,
    project_name: str = "benchctl_sim",
    module_name: str = "SIM_ECU",
    frame_format: CanFrameFormat = CLASSIC_CAN,
    max_cto: int = c.MAX_CTO,
    max_dto: int = c.MAX_DTO,
    eth: EthEndpoint | None = None,
) -> str:
    """Render the A2L text of an ECU.

    Parameters
    ----------
    ecu : SimulatedEcu
        The ECU (its ``memory`` and ``events`` are described).
    can_ids : CanIds or None
        XCP-on-CAN identifiers (default 0x7E0 / 0x7E1, 11-bit).
    bitrate : int
        Announced CAN bit rate in bit/s.
    project_name, module_name : str
        A2L PROJECT and MODULE names.
    frame_format : CanFrameFormat
        Classic CAN (default) or CAN FD: the ``CAN_FD`` block of XCP_ON_CAN.
    max_cto, max_dto : int
        MAX_CTO / MAX_DTO of PROTOCOL_LAYER (the slave's; 8 on classic CAN).
    eth : EthEndpoint or None
        A slave on Ethernet: XCP_ON_UDP_IP / XCP_ON_TCP_IP instead of XCP_ON_CAN.

    Returns
    -------
    str
        The A2L file contents.

    Raises
    ------
    ValueError
        If a symbol name is not an A2L identifier or a limit is not finite.
    """
    ids = can_ids or CanIds()
    memory = ecu.memory
    channels = {event.name: event.channel for event in ecu.events}
    measurements = [s for s in memory.symbols if s.kind == "measurement"]
    calibrations = [s for s in memory.symbols if s.kind == "calibration"]
    parts = [
        "ASAP2_VERSION 1 61\n",
        f"/begin PROJECT {_identifier(project_name)} {_string('benchctl simulated engine ECU')}\n",
        f'  /begin HEADER {_string("generated by sim.a2l from the simulator memory map")}\n'
        '    VERSION "1.0"\n  /end HEADER\n',
        f"  /begin MODULE {_identifier(module_name)} {_string('simulated ECU: loop task, oscillator, P controller')}\n",
        _A2ML,
        '    /begin MOD_COMMON ""\n      BYTE_ORDER MSB_LAST\n      ALIGNMENT_BYTE 1\n      ALIGNMENT_WORD 2\n'
        "      ALIGNMENT_LONG 4\n      ALIGNMENT_FLOAT32_IEEE 4\n      ALIGNMENT_FLOAT64_IEEE 8\n    /end MOD_COMMON\n",
        _memory_segments(memory),
        _if_data(ecu.events, ids, bitrate, frame_format, max_cto, max_dto, eth),
        *(_compu_method(s) for s in memory.symbols),
        _record_layouts(s.dtype for s in calibrations),
        *(_measurement(s, channels) for s in measurements),
        *(_characteristic(s) for s in calibrations),
        "  /end MODULE\n",
        "/end PROJECT\n",
    ]
    return "".join(parts)


def write_a2l(
    ecu: _EcuLike,
    path: str | Path,
    *,
    can_ids: CanIds | None = None,
    bitrate: int = 500_000,
    project_name: str = "benchctl_sim",
    module_name: str = "SIM_ECU",
    frame_format: CanFrameFormat = CLASSIC_CAN,
    max_cto: int = c.MAX_CTO,
    max_dto: int = c.MAX_DTO,
    eth: EthEndpoint | None = None,
) -> Path:
    """Write :func:`render_a2l` output to ``path`` (latin-1, as A2L tools expect).

    Parameters
    ----------
    ecu : SimulatedEcu
        The ECU to describe.
    path : str or Path
        Output file.
    can_ids, bitrate, project_name, module_name, frame_format, max_cto, max_dto, eth
        As for :func:`render_a2l`.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    target = Path(path)
    text = render_a2l(ecu, can_ids=can_ids, bitrate=bitrate, project_name=project_name, module_name=module_name,
                      frame_format=frame_format, max_cto=max_cto, max_dto=max_dto, eth=eth)
    target.write_text(text, encoding="latin-1", errors="replace")
    return target
