"""Dynamic DAQ: DAQ lists, ODTs and ODT entries, and sampling them into DTO frames.

The allocation sequence is the one ASAM XCP prescribes for dynamic DAQ
configuration::

    FREE_DAQ -> ALLOC_DAQ -> ALLOC_ODT (per list) -> ALLOC_ODT_ENTRY (per ODT)
             -> SET_DAQ_PTR / WRITE_DAQ ... -> SET_DAQ_LIST_MODE
             -> START_STOP_DAQ_LIST (select) -> START_STOP_SYNCH (start selected)

A step out of order is ERR_SEQUENCE; asking for more lists, ODTs or entries than
:class:`DaqLimits` allows is ERR_MEMORY_OVERFLOW; starting a list that cannot be
sent (no event channel, an entry never written, an ODT too big for one DTO of
``max_dto`` bytes: 8 on classic CAN, up to 64 on CAN FD) is ERR_DAQ_CONFIG. Changing a running list is ERR_DAQ_ACTIVE.

Identification field: absolute ODT numbers. Each DAQ list's FIRST_PID is the number
of ODTs of all lists before it, so PIDs are unique over the whole configuration. A
DTO frame is ``[PID][timestamp, first ODT of a list with timestamps][data]``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from enum import Enum

from sim.xcp.constants import (
    DAQ_MODE_ALTERNATING,
    DAQ_MODE_DIRECTION_STIM,
    DAQ_MODE_PID_OFF,
    DAQ_MODE_TIMESTAMP,
    MAX_DAQ_PID,
    MAX_DTO,
    TIMESTAMP_MODULUS,
    TIMESTAMP_SIZE_BYTES,
    ErrorCode,
    XcpCommandError,
)

_TIMESTAMP = struct.Struct("<I")
NO_BIT_OFFSET = 0xFF


@dataclass(frozen=True)
class DaqLimits:
    """Capacity of the DAQ memory.

    Attributes
    ----------
    max_daq_lists : int
        DAQ lists that may be allocated (MAX_DAQ).
    max_odts_total : int
        ODTs over all lists; at most 252 so PIDs stay below 0xFC.
    max_entries_total : int
        ODT entries over all ODTs.
    """

    max_daq_lists: int = 16
    max_odts_total: int = MAX_DAQ_PID + 1
    max_entries_total: int = 1024


class AllocationStep(Enum):
    """Where the dynamic allocation sequence stands."""

    FREED = "freed"
    DAQ_ALLOCATED = "daq_allocated"
    ODT_ALLOCATED = "odt_allocated"
    ENTRIES_ALLOCATED = "entries_allocated"


@dataclass
class OdtEntry:
    """One element of an ODT: ``size_bytes`` at ``address`` (0 until written)."""

    address: int = 0
    size_bytes: int = 0


@dataclass
class Odt:
    """An Object Descriptor Table: the entries that make up one DTO frame."""

    entries: list[OdtEntry] = field(default_factory=list)

    @property
    def payload_bytes(self) -> int:
        """Bytes of data the ODT carries."""
        return sum(entry.size_bytes for entry in self.entries)


@dataclass
class DaqList:
    """One dynamic DAQ list and its mode."""

    odts: list[Odt] = field(default_factory=list)
    event_channel: int | None = None
    prescaler: int = 1
    priority: int = 0
    timestamp: bool = False
    selected: bool = False
    running: bool = False
    first_pid: int = 0


@dataclass(frozen=True)
class _CompiledList:
    """A running list, precompiled for sampling."""

    list_number: int
    event_channel: int
    prescaler: int
    frames: tuple[tuple[bytes, bool, tuple[tuple[int, int], ...]], ...]  # (pid byte, timestamp?, entries)
    slices: tuple[tuple[tuple[bytearray, int, int], ...] | None, ...] = ()
    """Per frame, its entries as (memory buffer, start, end), or None to ``read`` them."""


@dataclass
class DaqPointer:
    """SET_DAQ_PTR's target; WRITE_DAQ post-increments ``entry``."""

    daq_list: int
    odt: int
    entry: int


class DaqEngine:
    """Dynamic DAQ configuration and sampling of one XCP session.

    Parameters
    ----------
    event_channels : collection of int
        Event channel numbers the ECU fires.
    is_readable : callable (address, length) -> bool
        Whether a memory range may be measured (checked at WRITE_DAQ).
    read : callable (address, length) -> bytes
        Memory read used when sampling.
    locate : callable (address, length) -> (bytearray, int), optional
        Where a range lives in memory (buffer, offset): sampling then slices the
        buffers directly instead of calling ``read`` per entry.
    prepare : callable, optional
        Called before each sample that slices the buffers (what ``read`` would do
        first: write the measurements published lazily).
    limits : DaqLimits
        DAQ memory capacity.
    max_dto : int
        MAX_DTO of the session: the longest DTO frame (PID + timestamp + data).
    """

    def __init__(
        self,
        *,
        event_channels: Collection[int],
        is_readable: Callable[[int, int], bool],
        read: Callable[[int, int], bytes],
        limits: DaqLimits | None = None,
        max_dto: int = MAX_DTO,
        locate: Callable[[int, int], tuple[bytearray, int]] | None = None,
        prepare: Callable[[], None] | None = None,
    ) -> None:
        self.max_dto = max_dto
        self.max_odt_entry_bytes = min(max_dto - 1, 0xFF)  # MAX_ODT_ENTRY_SIZE_DAQ
        self._event_channels = frozenset(event_channels)
        self._is_readable = is_readable
        self._read = read
        self._locate = locate
        self._prepare = prepare
        self.limits = limits or DaqLimits()
        self.lists: list[DaqList] = []
        self.step = AllocationStep.FREED
        self._pointer: DaqPointer | None = None
        self._compiled: dict[int, list[_CompiledList]] = {}
        self._prescale_counters: dict[int, int] = {}

    # -- state ------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """True while at least one DAQ list runs (kept by ``_recompile``: asked every tick)."""
        return bool(self._compiled)

    def samples_channel(self, event_channel: int) -> bool:
        """True while a running list is bound to ``event_channel`` (its event must be sampled)."""
        return event_channel in self._compiled

    def _list(self, number: int) -> DaqList:
        if not 0 <= number < len(self.lists):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"no DAQ list {number}")
        return self.lists[number]

    def _require_not_running(self, number: int) -> None:
        if self.lists[number].running:
            raise XcpCommandError(ErrorCode.ERR_DAQ_ACTIVE, f"DAQ list {number} is running")

    # -- allocation ---------------------------------------------------------------
    def free(self) -> None:
        """FREE_DAQ: stop and delete every DAQ list."""
        self.lists = []
        self.step = AllocationStep.FREED
        self._pointer = None
        self._recompile()

    def alloc_daq(self, count: int) -> None:
        """ALLOC_DAQ: allocate ``count`` empty DAQ lists (only right after FREE_DAQ)."""
        if self.step is not AllocationStep.FREED or self.lists:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "ALLOC_DAQ must follow FREE_DAQ")
        if count > self.limits.max_daq_lists:
            raise XcpCommandError(ErrorCode.ERR_MEMORY_OVERFLOW, f"{count} DAQ lists > {self.limits.max_daq_lists}")
        self.lists = [DaqList() for _ in range(count)]
        self.step = AllocationStep.DAQ_ALLOCATED

    def alloc_odt(self, list_number: int, count: int) -> None:
        """ALLOC_ODT: give DAQ list ``list_number`` ``count`` empty ODTs."""
        if self.step not in (AllocationStep.DAQ_ALLOCATED, AllocationStep.ODT_ALLOCATED):
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, f"ALLOC_ODT not allowed after {self.step.value}")
        daq_list = self._list(list_number)
        if daq_list.odts:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, f"DAQ list {list_number} already has ODTs")
        total = sum(len(other.odts) for other in self.lists) + count
        if total > self.limits.max_odts_total:
            raise XcpCommandError(ErrorCode.ERR_MEMORY_OVERFLOW, f"{total} ODTs > {self.limits.max_odts_total}")
        daq_list.odts = [Odt() for _ in range(count)]
        self.step = AllocationStep.ODT_ALLOCATED

    def alloc_odt_entry(self, list_number: int, odt_number: int, count: int) -> None:
        """ALLOC_ODT_ENTRY: give one ODT ``count`` unwritten entries."""
        if self.step not in (AllocationStep.ODT_ALLOCATED, AllocationStep.ENTRIES_ALLOCATED):
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, f"ALLOC_ODT_ENTRY not allowed after {self.step.value}")
        odts = self._list(list_number).odts
        if not 0 <= odt_number < len(odts):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"no ODT {odt_number} in DAQ list {list_number}")
        odt = odts[odt_number]
        if odt.entries:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, f"ODT {odt_number} of DAQ list {list_number} already has entries")
        total = sum(len(o.entries) for dl in self.lists for o in dl.odts) + count
        if total > self.limits.max_entries_total:
            raise XcpCommandError(ErrorCode.ERR_MEMORY_OVERFLOW, f"{total} ODT entries > {self.limits.max_entries_total}")
        odt.entries = [OdtEntry() for _ in range(count)]
        self.step = AllocationStep.ENTRIES_ALLOCATED

    # -- configuration ------------------------------------------------------------
    def set_pointer(self, list_number: int, odt_number: int, entry_number: int) -> None:
        """SET_DAQ_PTR: address one ODT entry for WRITE_DAQ."""
        if self.step is not AllocationStep.ENTRIES_ALLOCATED:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "SET_DAQ_PTR before ALLOC_ODT_ENTRY")
        daq_list = self._list(list_number)
        if not 0 <= odt_number < len(daq_list.odts) or not 0 <= entry_number < len(daq_list.odts[odt_number].entries):
            raise XcpCommandError(
                ErrorCode.ERR_OUT_OF_RANGE, f"no entry {entry_number} in ODT {odt_number} of DAQ list {list_number}"
            )
        self._require_not_running(list_number)
        self._pointer = DaqPointer(list_number, odt_number, entry_number)

    def write_entry(self, bit_offset: int, size_bytes: int, address_extension: int, address: int) -> None:
        """WRITE_DAQ: fill the addressed entry and advance the pointer."""
        pointer = self._pointer
        if pointer is None:
            raise XcpCommandError(ErrorCode.ERR_SEQUENCE, "WRITE_DAQ without SET_DAQ_PTR")
        self._require_not_running(pointer.daq_list)
        odt = self.lists[pointer.daq_list].odts[pointer.odt]
        if pointer.entry >= len(odt.entries):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"ODT {pointer.odt} has only {len(odt.entries)} entries")
        if bit_offset != NO_BIT_OFFSET:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"bit offset {bit_offset} not supported")
        if address_extension != 0:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"address extension {address_extension}")
        if not 1 <= size_bytes <= self.max_odt_entry_bytes:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"entry size {size_bytes} bytes")
        if not self._is_readable(address, size_bytes):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"{size_bytes} bytes at 0x{address:08X} not mapped")
        entry = odt.entries[pointer.entry]
        previous = entry.size_bytes
        entry.address, entry.size_bytes = address, size_bytes
        if odt.payload_bytes > self.max_dto - 1:
            entry.size_bytes = previous
            raise XcpCommandError(ErrorCode.ERR_DAQ_CONFIG, f"ODT {pointer.odt} would exceed {self.max_dto - 1} bytes")
        pointer.entry += 1

    def set_list_mode(self, list_number: int, mode: int, event_channel: int, prescaler: int, priority: int) -> None:
        """SET_DAQ_LIST_MODE: bind a list to an event channel, prescaler and timestamp mode."""
        daq_list = self._list(list_number)
        self._require_not_running(list_number)
        if mode & (DAQ_MODE_ALTERNATING | DAQ_MODE_DIRECTION_STIM | DAQ_MODE_PID_OFF):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"mode 0x{mode:02X}: only TIMESTAMP is supported")
        if event_channel not in self._event_channels:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"no event channel {event_channel}")
        if prescaler < 1:
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"prescaler {prescaler}")
        daq_list.event_channel = event_channel
        daq_list.prescaler = prescaler
        daq_list.priority = priority
        daq_list.timestamp = bool(mode & DAQ_MODE_TIMESTAMP)

    def _first_pid(self, list_number: int) -> int:
        return sum(len(daq_list.odts) for daq_list in self.lists[:list_number])

    def _check_sendable(self, list_number: int) -> None:
        daq_list = self.lists[list_number]
        if daq_list.event_channel is None:
            raise XcpCommandError(ErrorCode.ERR_DAQ_CONFIG, f"DAQ list {list_number} has no event channel")
        if not daq_list.odts:
            raise XcpCommandError(ErrorCode.ERR_DAQ_CONFIG, f"DAQ list {list_number} has no ODT")
        for odt_number, odt in enumerate(daq_list.odts):
            if any(entry.size_bytes == 0 for entry in odt.entries):
                raise XcpCommandError(ErrorCode.ERR_DAQ_CONFIG, f"ODT {odt_number} of list {list_number} not written")
            frame_bytes = 1 + odt.payload_bytes + (TIMESTAMP_SIZE_BYTES if daq_list.timestamp and odt_number == 0 else 0)
            if frame_bytes > self.max_dto:
                raise XcpCommandError(ErrorCode.ERR_DAQ_CONFIG, f"ODT {odt_number} of list {list_number}: {frame_bytes} bytes")

    def start_stop_list(self, mode: int, list_number: int) -> int:
        """START_STOP_DAQ_LIST: 0 stop, 1 start, 2 select.

        Returns
        -------
        int
            FIRST_PID of the list.
        """
        daq_list = self._list(list_number)
        if mode not in (0, 1, 2):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"START_STOP_DAQ_LIST mode {mode}")
        if mode == 0:
            daq_list.running = False
        else:
            self._check_sendable(list_number)
            daq_list.first_pid = self._first_pid(list_number)
            if mode == 1:
                daq_list.running = True
            else:
                daq_list.selected = True
        self._recompile()
        return daq_list.first_pid

    def start_stop_synch(self, mode: int) -> None:
        """START_STOP_SYNCH: 0 stop all, 1 start selected, 2 stop selected."""
        if mode not in (0, 1, 2):
            raise XcpCommandError(ErrorCode.ERR_OUT_OF_RANGE, f"START_STOP_SYNCH mode {mode}")
        for daq_list in self.lists:
            if mode == 0:
                daq_list.running = False
            elif daq_list.selected:
                daq_list.running = mode == 1
            if mode != 0:
                daq_list.selected = False
        self._recompile()

    def stop_all(self) -> None:
        """Stop every list (DISCONNECT)."""
        self.start_stop_synch(0)

    # -- sampling -----------------------------------------------------------------
    def _recompile(self) -> None:
        compiled: dict[int, list[_CompiledList]] = {}
        for number, daq_list in enumerate(self.lists):
            if not daq_list.running or daq_list.event_channel is None:
                continue
            frames = tuple(
                (
                    bytes((daq_list.first_pid + odt_number,)),
                    daq_list.timestamp and odt_number == 0,
                    tuple((entry.address, entry.size_bytes) for entry in odt.entries),
                )
                for odt_number, odt in enumerate(daq_list.odts)
            )
            compiled.setdefault(daq_list.event_channel, []).append(
                _CompiledList(number, daq_list.event_channel, daq_list.prescaler, frames,
                              tuple(self._slices(entries) for _, _, entries in frames))
            )
        self._compiled = compiled
        self._prescale_counters = {c.list_number: 0 for lists in compiled.values() for c in lists}

    def _slices(self, entries: tuple[tuple[int, int], ...]) -> tuple[tuple[bytearray, int, int], ...] | None:
        if self._locate is None:
            return None
        slices = []
        for address, size in entries:
            try:
                buffer, start = self._locate(address, size)
            except Exception:  # noqa: BLE001 - not one buffer: sampled through read, which reports it
                return None
            slices.append((buffer, start, start + size))
        return tuple(slices)

    def sample(self, event_channel: int, timestamp_us: int) -> list[bytes]:
        """Sample every running list bound to ``event_channel``.

        Parameters
        ----------
        event_channel : int
            The event that just fired.
        timestamp_us : int
            ECU clock in microseconds (truncated to the 4-byte DAQ timestamp here).

        Returns
        -------
        list of bytes
            DTO frames in send order.
        """
        lists = self._compiled.get(event_channel)
        if not lists:
            return []
        read = self._read
        stamp = _TIMESTAMP.pack(timestamp_us % TIMESTAMP_MODULUS)
        out: list[bytes] = []
        if self._prepare is not None:
            self._prepare()
        for compiled in lists:
            if compiled.prescaler > 1:
                count = self._prescale_counters[compiled.list_number]
                self._prescale_counters[compiled.list_number] = (count + 1) % compiled.prescaler
                if count:
                    continue
            for (pid, with_timestamp, entries), slices in zip(compiled.frames, compiled.slices or
                                                              (None,) * len(compiled.frames)):
                parts: list[bytes | bytearray] = [pid, stamp] if with_timestamp else [pid]
                if slices is not None:
                    parts.extend(buffer[start:end] for buffer, start, end in slices)
                else:
                    parts.extend(read(address, size) for address, size in entries)
                out.append(b"".join(parts))
        return out
