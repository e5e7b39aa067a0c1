"""The XCP slave's command processor: one request packet in, zero or more packets out.

:meth:`XcpSlave.handle` is the protocol edge: a known failure raises
:class:`~sim.xcp.constants.XcpCommandError` inside a handler and becomes an ERR
packet; any other exception is logged and answered with ERR_GENERIC. The slave never
crashes and, once connected, never stays silent on a command - except inside a
master-block DOWNLOAD, where ASAM XCP has the slave answer only the block's last frame.

Before CONNECT the slave stays silent. Calibration writes go through
``ecu.memory.write`` in one call: a multi-frame DOWNLOAD / DOWNLOAD_NEXT block is
buffered and written once its last frame arrives, so the ECU's tasks (which read their
calibrations at the next task start) never see half of it.

Seed & key (when enabled): CAL/PAG and DAQ are locked after CONNECT; GET_SEED and
UNLOCK with :func:`sim.seedkey.compute_key` unlock them. A wrong key answers
ERR_ACCESS_LOCKED and ends the session (ASAM XCP behaviour).

Compatibility note: pyxcp 0.29's block downloader sends a 7..11-byte write as
``DOWNLOAD(n=total, 6 bytes)`` followed by a second ``DOWNLOAD`` (not DOWNLOAD_NEXT)
for the rest. A DOWNLOAD whose length equals exactly the bytes still missing from an
open block is therefore accepted as that block's last frame.
"""

from __future__ import annotations

import logging
import random
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from sim import seedkey
from sim.memory import MemoryAccessError
from sim.xcp import constants as c
from sim.xcp.constants import Command, ErrorCode, Resource, XcpCommandError
from sim.xcp.daq import DaqEngine
from sim.xcp.options import EcuLike, SlaveOptions

_LOG = logging.getLogger(__name__)

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_SUPPORTED_RESOURCES = Resource.CAL_PAG | Resource.DAQ
MAX_PACKET_BYTES = 64  # the longest CTO/DTO here: one CAN FD frame

_BLOCK_COMMANDS = frozenset((Command.DOWNLOAD, Command.DOWNLOAD_NEXT))  # check their lock themselves
_MEMORY_ERRORS = MappingProxyType({"unmapped": ErrorCode.ERR_OUT_OF_RANGE, "read_only": ErrorCode.ERR_ACCESS_DENIED})


COMMANDS_BY_CODE: dict[int, Command] = {int(c): c for c in Command}
"""The commands this slave implements, by command code."""


@dataclass
class _DownloadBlock:
    """An open master-block DOWNLOAD: bytes collected so far."""

    address: int
    total_bytes: int
    data: bytearray
    error: XcpCommandError | None = None

    @property
    def missing_bytes(self) -> int:
        return self.total_bytes - len(self.data)


@dataclass
class _SeedRequest:
    resource: Resource
    seed: bytes
    sent_bytes: int = 0
    key: bytearray = field(default_factory=bytearray)
    key_total_bytes: int | None = None


def _res(*payload: int) -> bytes:
    return bytes((c.PID_RES, *payload))


def _err(error: XcpCommandError) -> bytes:
    return bytes((c.PID_ERR, int(error.code))) + error.extra


class XcpSlave:
    """XCP protocol state machine of one simulated ECU.

    Parameters
    ----------
    ecu : EcuLike
        The ECU: its memory, event channels and clock.
    options : SlaveOptions
        Behaviour (seed & key, identification, test hooks).
    max_cto, max_dto : int
        MAX_CTO and MAX_DTO announced at CONNECT (8..64; classic CAN: 8). Command
        payloads, UPLOAD/DOWNLOAD/GET_SEED parts and ODT sizes follow them. A received
        command may be longer than MAX_CTO (padding to a CAN FD frame length); the
        bytes past ``max_request_bytes`` are refused.
    max_request_bytes : int or None
        Longest command frame accepted (default ``max_cto``: the transport pads to
        at most the next frame length, so give the frame length of MAX_CTO there).

    Raises
    ------
    ValueError
        If ``max_cto`` or ``max_dto`` is outside 8..64.
    """

    def __init__(self, ecu: EcuLike, options: SlaveOptions | None = None, *,
                 max_cto: int = c.MAX_CTO, max_dto: int = c.MAX_DTO,
                 max_request_bytes: int | None = None) -> None:
        for name, value in (("max_cto", max_cto), ("max_dto", max_dto)):
            if not c.MAX_CTO <= value <= MAX_PACKET_BYTES:
                raise ValueError(f"{name} must be in {c.MAX_CTO}..{MAX_PACKET_BYTES}, not {value}")
        self.ecu = ecu
        self.options = options or SlaveOptions()
        self.max_cto = max_cto
        self.max_dto = max_dto
        self.max_request_bytes = max(max_cto, max_request_bytes or max_cto)
        self._download_part_bytes = max_cto - 2
        self._upload_part_bytes = max_cto - 1
        self._max_block_bytes = min(c.MAX_BS * self._download_part_bytes, 255)
        self.connected = False
        self.protection = Resource.NONE
        self._rng = random.Random(self.options.rng_seed)
        self._mta_address = 0
        self._mta_buffer: bytes | None = None  # GET_ID / event names are uploaded from here
        self._block: _DownloadBlock | None = None
        self._seed_request: _SeedRequest | None = None
        self._events = {event.channel: event for event in ecu.events}
        self.clock_offset_us = self.options.clock_offset_us  # added to the ECU clock; reset() may move it
        self.daq = DaqEngine(
            event_channels=tuple(self._events),
            is_readable=self._is_readable,
            read=ecu.memory.read,
            limits=self.options.daq_limits,
            max_dto=max_dto,
            locate=getattr(ecu.memory, "locate", None),
            prepare=getattr(ecu.memory, "write_pending", None),
        )
        self._handlers: dict[Command, Callable[[bytes], list[bytes]]] = {
            Command.CONNECT: self._connect,
            Command.DISCONNECT: self._disconnect,
            Command.GET_STATUS: self._get_status,
            Command.SYNCH: self._synch,
            Command.GET_COMM_MODE_INFO: self._get_comm_mode_info,
            Command.GET_ID: self._get_id,
            Command.GET_SEED: self._get_seed,
            Command.UNLOCK: self._unlock,
            Command.SET_MTA: self._set_mta,
            Command.UPLOAD: self._upload,
            Command.SHORT_UPLOAD: self._short_upload,
            Command.DOWNLOAD: self._download,
            Command.DOWNLOAD_NEXT: self._download_next,
            Command.SET_DAQ_PTR: self._set_daq_ptr,
            Command.WRITE_DAQ: self._write_daq,
            Command.SET_DAQ_LIST_MODE: self._set_daq_list_mode,
            Command.START_STOP_DAQ_LIST: self._start_stop_daq_list,
            Command.START_STOP_SYNCH: self._start_stop_synch,
            Command.GET_DAQ_CLOCK: self._get_daq_clock,
            Command.GET_DAQ_PROCESSOR_INFO: self._get_daq_processor_info,
            Command.GET_DAQ_RESOLUTION_INFO: self._get_daq_resolution_info,
            Command.GET_DAQ_EVENT_INFO: self._get_daq_event_info,
            Command.FREE_DAQ: self._free_daq,
            Command.ALLOC_DAQ: self._alloc_daq,
            Command.ALLOC_ODT: self._alloc_odt,
            Command.ALLOC_ODT_ENTRY: self._alloc_odt_entry,
        }

    # -- the edge -------------------------------------------------------------------
    def handle(self, request: bytes) -> list[bytes]:
        """Process one command packet.

        Parameters
        ----------
        request : bytes
            The CTO as received (may be padded: to 8 bytes, or to a CAN FD frame length).

        Returns
        -------
        list of bytes
            Packets to send, in order: usually one RES or ERR; none before CONNECT or
            inside a master-block download; several for a slave-block UPLOAD.
        """
        if not request:
            return [_err(XcpCommandError(ErrorCode.ERR_CMD_SYNTAX, "empty frame"))] if self.connected else []
        code = request[0]
        was_connected = self.connected
        if not was_connected and code != Command.CONNECT:
            return []
        command = COMMANDS_BY_CODE.get(code)
        if command is None:
            self._block = None
            return [_err(XcpCommandError(ErrorCode.ERR_CMD_UNKNOWN, f"0x{code:02X}"))]
        if command is not Command.DOWNLOAD_NEXT and not (command is Command.DOWNLOAD and self._block is not None):
            self._block = None  # any other command abandons an open download block
        try:
            if not command.min_length <= len(request) <= self.max_request_bytes:
                raise XcpCommandError(
                    ErrorCode.ERR_CMD_SYNTAX,
                    f"{command.name}: {len(request)} bytes, not {command.min_length}..{self.max_request_bytes}",
                )
            if command.resource & self.protection and command not in _BLOCK_COMMANDS:
                raise XcpCommandError(ErrorCode.ERR_ACCESS_LOCKED, f"{command.name} needs {command.resource!r} unlocked")
            return self._handlers[command](request)
        except XcpCommandError as exc:
            _LOG.debug("XCP %s -> %s", command.name, exc)
            return [_err(exc)] if was_connected else []  # a bad CONNECT gets no answer
        except Exception:  # noqa: BLE001 - the protocol edge: never crash, answer ERR_GENERIC
            _LOG.exception("XCP slave: %s (%s) failed", command.name, request.hex(" "))
            return [_err(XcpCommandError(ErrorCode.ERR_GENERIC))]

    def sample(self, event_channels: Sequence[int]) -> list[bytes]:
        """DAQ frames for the event channels that fired in the last ECU step."""
        if not self.connected:
            return []
        timestamp_us = self.ecu.timestamp_us + self.clock_offset_us
        frames: list[bytes] = []
        for channel in event_channels:
            frames.extend(self.daq.sample(channel, timestamp_us))
        return frames

    def reset(self, *, restart_clock: bool = True) -> None:
        """The ECU rebooted: DAQ lists freed, session ended (silent until CONNECT), protection locked again.

        Parameters
        ----------
        restart_clock : bool
            The XCP clock (DAQ timestamps, GET_DAQ_CLOCK) restarts from 0, as a real ECU's does.
        """
        self._end_session()
        self._mta_buffer = None
        self._mta_address = 0
        if restart_clock:
            self.clock_offset_us = -self.ecu.timestamp_us

    @property
    def daq_running(self) -> bool:
        """True while a DAQ list runs."""
        return self.daq.running

    # -- helpers --------------------------------------------------------------------
    def _is_readable(self, address: int, length: int) -> bool:
        try:
            self.ecu.memory.read(address, length)
        except MemoryAccessError:
            return False
        return True

    def _read_memory(self, address: int, length: int) -> bytes:
        try:
            return self.ecu.memory.read(address, length)
        except MemoryAccessError as exc:
            raise XcpCommandError(_MEMORY_ERRORS.get(exc.reason, ErrorCode.ERR_ACCESS_DENIED), str(exc)) from exc

    def _read_at_mta(self, length: int) -> bytes:
        if self._mta_buffer is not None:
            data = self._mta_buffer[self._mta_address : self._mta_address + length]
            if len(data) < length:
                raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, "upload beyond the identification")
        else:
            data = self._read_memory(self._mta_address, length)
        self._mta_address += length
        return data

    def _set_mta_buffer(self, buffer: bytes) -> None:
        self._mta_buffer = buffer
        self._mta_address = 0

    def _write_memory(self, address: int, data: bytes) -> None:
        try:
            self.ecu.memory.write(address, bytes(data))
        except MemoryAccessError as exc:
            raise XcpCommandError(_MEMORY_ERRORS.get(exc.reason, ErrorCode.ERR_ACCESS_DENIED), str(exc)) from exc

    def _session_status(self) -> int:
        return c.SESSION_STATUS_DAQ_RUNNING if self.daq.running else 0

    # -- standard commands ----------------------------------------------------------
    def _connect(self, request: bytes) -> list[bytes]:
        if request[1] not in (0, 1):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"CONNECT mode {request[1]}")
        if not self.connected:
            self.connected = True
            self.protection = _SUPPORTED_RESOURCES if self.options.seed_key_required else Resource.NONE
            self._seed_request = None
            self._mta_buffer = None
            self._mta_address = 0
        return [
            _res(int(_SUPPORTED_RESOURCES), c.COMM_MODE_BASIC, self.max_cto, *_U16.pack(self.max_dto),
                 c.PROTOCOL_LAYER_VERSION, c.TRANSPORT_LAYER_VERSION)
        ]  # fmt: skip

    def _end_session(self) -> None:
        self.daq.free()
        self.connected = False
        self.protection = _SUPPORTED_RESOURCES if self.options.seed_key_required else Resource.NONE
        self._seed_request = None
        self._block = None

    def _disconnect(self, request: bytes) -> list[bytes]:
        self._end_session()
        return [_res()]

    def _get_status(self, request: bytes) -> list[bytes]:
        return [_res(self._session_status(), int(self.protection), 0, *_U16.pack(0))]

    def _synch(self, request: bytes) -> list[bytes]:
        return [_err(XcpCommandError(ErrorCode.ERR_CMD_SYNCH))]

    def _get_comm_mode_info(self, request: bytes) -> list[bytes]:
        return [_res(0, c.COMM_MODE_OPTIONAL, 0, c.MAX_BS, c.MIN_ST_100US, c.QUEUE_SIZE, c.XCP_DRIVER_VERSION)]

    def _get_id(self, request: bytes) -> list[bytes]:
        id_type = request[1]
        if id_type == c.ID_TYPE_ASCII:
            text = self.options.identification
        elif id_type == c.ID_TYPE_ASAM_MC2_NAME:
            text = self.options.a2l_name
        else:
            text = ""
        data = text.encode("ascii", "replace")
        self._set_mta_buffer(data)
        return [_res(0, 0, 0, *_U32.pack(len(data)))]

    def _get_seed(self, request: bytes) -> list[bytes]:
        mode, resource_bits = request[1], request[2]
        if mode == 0:
            try:
                resource = Resource(resource_bits)
            except ValueError:
                resource = Resource.NONE
            if resource not in (Resource.CAL_PAG, Resource.DAQ, Resource.STIM, Resource.PGM):
                raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED resource 0x{resource_bits:02X}")
            if not resource & self.protection:
                self._seed_request = None
                return [_res(0)]
            self._seed_request = _SeedRequest(resource, seedkey.make_seed(self._rng))
        elif mode == 1:
            if self._seed_request is None:
                raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "GET_SEED remaining part without a first part")
        else:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED mode {mode}")
        pending = self._seed_request
        remaining = pending.seed[pending.sent_bytes :]
        part = remaining[: self._download_part_bytes]
        pending.sent_bytes += len(part)
        return [_res(len(remaining), *part)]

    def _unlock(self, request: bytes) -> list[bytes]:
        pending = self._seed_request
        if pending is None:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "UNLOCK without GET_SEED")
        remaining = request[1]
        if pending.key_total_bytes is None:
            pending.key_total_bytes = remaining
        expected_remaining = pending.key_total_bytes - len(pending.key)
        if remaining != expected_remaining or remaining == 0:
            self._seed_request = None
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, f"UNLOCK length {remaining}, expected {expected_remaining}")
        pending.key += request[2 : 2 + min(remaining, self._download_part_bytes)]
        if len(pending.key) < pending.key_total_bytes:
            return [_res(int(self.protection))]
        self._seed_request = None
        if bytes(pending.key) != bytes(self.options.key_function(int(pending.resource), pending.seed)):
            self._end_session()
            raise XcpCommandError(ErrorCode.ERR_ACCESS_LOCKED, f"wrong key for {pending.resource!r}")
        self.protection &= ~pending.resource
        return [_res(int(self.protection))]

    def _set_mta(self, request: bytes) -> list[bytes]:
        extension = request[3]
        if extension != 0:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"address extension {extension}")
        self._mta_buffer = None
        (self._mta_address,) = _U32.unpack_from(request, 4)
        return [_res()]

    def _upload(self, request: bytes) -> list[bytes]:
        length = request[1]
        if length == 0:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, "UPLOAD of 0 bytes")
        data = self._read_at_mta(length)
        step = self._upload_part_bytes
        return [bytes((c.PID_RES,)) + data[i : i + step] for i in range(0, length, step)]  # slave block mode

    def _short_upload(self, request: bytes) -> list[bytes]:
        length, extension = request[1], request[3]
        if not 1 <= length <= self._upload_part_bytes:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_UPLOAD of {length} bytes")
        if extension != 0:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"address extension {extension}")
        (address,) = _U32.unpack_from(request, 4)
        data = self._read_memory(address, length)
        self._mta_buffer = None
        self._mta_address = address + length
        return [_res(*data)]

    # -- calibration ----------------------------------------------------------------
    def _download(self, request: bytes) -> list[bytes]:
        length = request[1]
        block = self._block
        if block is not None and length == block.missing_bytes and length <= self._download_part_bytes:
            return self._continue_block(block, request)  # pyxcp 0.29 compatibility, see module docstring
        self._block = None
        error = self._download_error(length)
        if length <= self._download_part_bytes:
            if error is not None:
                raise error
            if len(request) < 2 + length:
                raise XcpCommandError(ErrorCode.ERR_CMD_SYNTAX, f"DOWNLOAD of {length} bytes in a {len(request)}-byte frame")
            self._write_memory(self._mta_address, request[2 : 2 + length])
            self._mta_address += length
            return [_res()]
        if error is None and len(request) < self.max_cto:
            error = XcpCommandError(ErrorCode.ERR_CMD_SYNTAX, "first frame of a DOWNLOAD block must be full")
        # Master block mode: one answer, after the block's last frame - also for an error,
        # so a master that does not read between block frames stays in step.
        block = _DownloadBlock(self._mta_address, length, bytearray(), error)
        return self._continue_block(block, request)

    def _download_error(self, length: int) -> XcpCommandError | None:
        if Resource.CAL_PAG & self.protection:
            return XcpCommandError(ErrorCode.ERR_ACCESS_LOCKED, "DOWNLOAD needs CAL/PAG unlocked")
        if length == 0 or length > self._max_block_bytes:
            return XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"DOWNLOAD of {length} bytes")
        if self._mta_buffer is not None:
            return XcpCommandError(ErrorCode.ERR_ACCESS_DENIED, "MTA points at an identification, not memory")
        return None

    def _download_next(self, request: bytes) -> list[bytes]:
        block = self._block
        if block is None:
            if Resource.CAL_PAG & self.protection:
                raise XcpCommandError(ErrorCode.ERR_ACCESS_LOCKED, "DOWNLOAD_NEXT needs CAL/PAG unlocked")
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "DOWNLOAD_NEXT without DOWNLOAD")
        if request[1] != block.missing_bytes:
            self._block = None
            raise XcpCommandError(
                ErrorCode.ERR_SEQUENCE,
                f"DOWNLOAD_NEXT says {request[1]} bytes remain, expected {block.missing_bytes}",
                extra=bytes((block.missing_bytes,)),
            )
        return self._continue_block(block, request)

    def _continue_block(self, block: _DownloadBlock, request: bytes) -> list[bytes]:
        part_bytes = min(block.missing_bytes, self._download_part_bytes)
        if len(request) < 2 + part_bytes and block.error is None:
            block.error = XcpCommandError(ErrorCode.ERR_CMD_SYNTAX, f"block frame carries {len(request) - 2} bytes")
        block.data += request[2 : 2 + part_bytes].ljust(part_bytes, b"\0")
        if block.missing_bytes > 0:
            self._block = block
            return []
        self._block = None
        if block.error is not None:
            raise block.error
        self._write_memory(block.address, bytes(block.data))
        self._mta_address = block.address + block.total_bytes
        return [_res()]

    # -- DAQ ------------------------------------------------------------------------
    def _get_daq_processor_info(self, request: bytes) -> list[bytes]:
        properties = c.DAQ_PROPERTY_DYNAMIC | c.DAQ_PROPERTY_PRESCALER | c.DAQ_PROPERTY_TIMESTAMP
        limits = self.daq.limits
        return [_res(properties, *_U16.pack(limits.max_daq_lists), *_U16.pack(len(self._events)), 0, c.DAQ_KEY_BYTE)]

    def _get_daq_resolution_info(self, request: bytes) -> list[bytes]:
        return [
            _res(c.GRANULARITY_ODT_ENTRY_SIZE, self.daq.max_odt_entry_bytes, c.GRANULARITY_ODT_ENTRY_SIZE, 0,
                 c.TIMESTAMP_MODE, *_U16.pack(c.TIMESTAMP_TICKS))
        ]  # fmt: skip

    def _get_daq_event_info(self, request: bytes) -> list[bytes]:
        (channel,) = _U16.unpack_from(request, 2)
        event = self._events.get(channel)
        if event is None:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"no event channel {channel}")
        name = event.name.encode("ascii", "replace")
        cycle_ms = max(1, min(255, round(event.period_s * 1000.0)))
        self._set_mta_buffer(name)
        return [_res(c.EVENT_PROPERTY_DAQ, 0xFF, len(name), cycle_ms, c.EVENT_TIME_UNIT_1MS, 0)]

    def _get_daq_clock(self, request: bytes) -> list[bytes]:
        timestamp_us = (self.ecu.timestamp_us + self.clock_offset_us) % c.TIMESTAMP_MODULUS
        return [_res(0, 0, 0, *_U32.pack(timestamp_us))]

    def _free_daq(self, request: bytes) -> list[bytes]:
        self.daq.free()
        return [_res()]

    def _alloc_daq(self, request: bytes) -> list[bytes]:
        self.daq.alloc_daq(_U16.unpack_from(request, 2)[0])
        return [_res()]

    def _alloc_odt(self, request: bytes) -> list[bytes]:
        self.daq.alloc_odt(_U16.unpack_from(request, 2)[0], request[4])
        return [_res()]

    def _alloc_odt_entry(self, request: bytes) -> list[bytes]:
        self.daq.alloc_odt_entry(_U16.unpack_from(request, 2)[0], request[4], request[5])
        return [_res()]

    def _set_daq_ptr(self, request: bytes) -> list[bytes]:
        self.daq.set_pointer(_U16.unpack_from(request, 2)[0], request[4], request[5])
        return [_res()]

    def _write_daq(self, request: bytes) -> list[bytes]:
        self.daq.write_entry(request[1], request[2], request[3], _U32.unpack_from(request, 4)[0])
        return [_res()]

    def _set_daq_list_mode(self, request: bytes) -> list[bytes]:
        list_number, channel = _U16.unpack_from(request, 2)[0], _U16.unpack_from(request, 4)[0]
        self.daq.set_list_mode(list_number, request[1], channel, request[6], request[7])
        return [_res()]

    def _start_stop_daq_list(self, request: bytes) -> list[bytes]:
        first_pid = self.daq.start_stop_list(request[1], _U16.unpack_from(request, 2)[0])
        return [_res(first_pid)]

    def _start_stop_synch(self, request: bytes) -> list[bytes]:
        self.daq.start_stop_synch(request[1])
        return [_res()]
