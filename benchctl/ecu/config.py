"""Typed configuration of the ECU link (the plan's ``ecu:`` section, once validated).

The plan loader (:mod:`benchctl.plan`) builds these from YAML; the ECU session
(:mod:`benchctl.ecu.session`) consumes them. Nothing here imports pyxcp.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

DataType = Literal["U8", "I8", "U16", "I16", "U32", "I32", "U64", "I64", "F32", "F64"]
DATA_TYPES: tuple[str, ...] = ("U8", "I8", "U16", "I16", "U32", "I32", "U64", "I64", "F32", "F64")


@dataclass(frozen=True)
class CanTransport:
    """XCP on CAN through python-can.

    Attributes
    ----------
    interface : str
        python-can interface name (``virtual``, ``vector``, ``kvaser``, ``pcan``, ...).
    channel : str
        python-can channel (``0``, ``PCAN_USBBUS1``, a virtual channel name).
    bitrate : int
        Nominal bit rate in bit/s.
    fd : bool
        CAN FD.
    data_bitrate : int or None
        CAN FD data-phase bit rate in bit/s.
    can_id_master : int
        CAN identifier of master -> slave frames (commands), without the 29-bit flag.
    can_id_slave : int
        CAN identifier of slave -> master frames (responses, DAQ).
    extended_id : bool
        29-bit identifiers.
    max_dlc_required : bool
        The ECU wants every master -> slave frame padded to its MAX_DLC (the A2L's
        ``MAX_DLC_REQUIRED``): pyxcp then pads classic frames to 8 bytes; CAN FD frames
        are always padded to the next discrete FD length (12, 16, 20, 24, 32, 48, 64).
    padding_value : int
        The fill byte of padded frames (0..255).
    """

    interface: str
    channel: str
    bitrate: int = 500_000
    fd: bool = False
    data_bitrate: int | None = None
    can_id_master: int = 0x7E0
    can_id_slave: int = 0x7E1
    extended_id: bool = False
    max_dlc_required: bool = False
    padding_value: int = 0x00

    kind: Literal["can"] = "can"


@dataclass(frozen=True)
class EthTransport:
    """XCP on Ethernet (TCP or UDP)."""

    protocol: Literal["tcp", "udp"]
    host: str
    port: int = 5555

    kind: Literal["eth"] = "eth"


@dataclass(frozen=True)
class SymbolDef:
    """One ECU object for an ECU without an A2L file (or to override one).

    ``physical = factor * raw + offset`` (an A2L ``LINEAR`` COMPU_METHOD).
    ``lower``/``upper`` are physical limits; ``None`` means the data type's range.
    """

    name: str
    address: int
    dtype: DataType
    kind: Literal["calibration", "measurement"]
    extension: int = 0
    factor: float = 1.0
    offset: float = 0.0
    unit: str = ""
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class EcuConfig:
    """Everything needed to open an XCP session and resolve names.

    Attributes
    ----------
    transport : CanTransport or EthTransport
    timeout_s : float
        XCP response timeout for one command.
    connect_retries : int
        Extra CONNECT attempts before giving up.
    retries : int
        Repeats of a command after a timeout (each after a SYNCH) or a stale answer.
    safe_state_timeout_s : float
        How long the sweep's safe state keeps trying (reconnecting if it must), s.
    a2l_include_path : tuple of Path
        Directories searched for an A2L's ``/include`` files (after the A2L's own).
    seed_key : str or None
        ``"package.module:function"`` computing ``key = f(resource: int, seed: bytes)``,
        or a path to a shared library exporting ``XCP_ComputeKeyFromSeed``. Never a secret.
    a2l : Path or None
        A2L file to resolve names from.
    symbols : tuple of SymbolDef
        Explicit symbols; take precedence over the A2L for the same name.
    limits : mapping name -> (lower, upper)
        The plan's own physical limits, enforced on top of the A2L's.
    """

    transport: CanTransport | EthTransport
    timeout_s: float = 2.0
    connect_retries: int = 2
    retries: int = 2
    safe_state_timeout_s: float = 60.0
    a2l_include_path: tuple[Path, ...] = ()
    seed_key: str | None = None
    a2l: Path | None = None
    symbols: tuple[SymbolDef, ...] = ()
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)
