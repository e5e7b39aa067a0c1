"""Byte layouts of the MDF 4.10 blocks the streaming recorder writes.

Pure packing functions, no I/O. Each returns the block's bytes, padded to a multiple
of 8 so that the next block starts 8-byte aligned, as ASAM MDF 4 requires. The
``struct`` formats follow asammdf's own definitions (``asammdf/blocks/v4_constants.py``:
``FMT_IDENTIFICATION_BLOCK``, ``FMT_HEADER_BLOCK``, ``FMT_FILE_HISTORY``,
``FMT_DATA_GROUP``, ``FMT_CHANNEL_GROUP``, ``FMT_SIMPLE_CHANNEL``, ``FMT_TEXT_BLOCK``,
``FMT_DATA_BLOCK``), so that what asammdf, CANape and INCA read is exactly what is
written here. The offsets of the fields the recorder patches in place after each
flush are named constants of this module.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from xml.sax.saxutils import escape

MDF_VERSION_STR = b"4.10    "
MDF_VERSION_NUMBER = 410
PROGRAM_ID = b"benchctl"

FILE_ID_FINALISED = b"MDF     "
FILE_ID_UNFINALISED = b"UnFinMF "

#: ``id_unfin_flags`` bits (MDF 4.10, section 5.2): what a reader has to repair.
UNFIN_UPDATE_CG_COUNTER = 0x1
UNFIN_UPDATE_LAST_DT_LENGTH = 0x4

ID_BLOCK_SIZE = 64
HD_BLOCK_ADDRESS = 0x40
HD_BLOCK_SIZE = 104
FH_BLOCK_SIZE = 56
DG_BLOCK_SIZE = 64
CG_BLOCK_SIZE = 104
CN_BLOCK_SIZE = 160
DT_HEADER_SIZE = 24

#: Offset of ``cg_cycle_count`` (uint64) inside a CG block.
CG_CYCLE_COUNT_OFFSET = 80
#: Offset of the block length (uint64) inside any block header (used for the DT block).
BLOCK_LEN_OFFSET = 8

CHANNEL_TYPE_VALUE = 0
CHANNEL_TYPE_MASTER = 2
SYNC_TYPE_NONE = 0
SYNC_TYPE_TIME = 1

DATA_TYPE_UNSIGNED_INTEL = 0
DATA_TYPE_SIGNED_INTEL = 2
DATA_TYPE_REAL_INTEL = 4
DATA_TYPE_STRING_UTF_8 = 7

HD_TIME_OFFSET_VALID = 2

_ID = struct.Struct("<8s8s8s4sH30s2H")
_HD = struct.Struct("<4sI9Q2h4B2d")
_FH = struct.Struct("<4sI5Q2hB3s")
_DG = struct.Struct("<4sI6QB7s")
_CG = struct.Struct("<4sI10Q2H3I")
_CN = struct.Struct("<4sI10Q4B4I2BH6d")
_COMMON = struct.Struct("<4sI2Q")


def align8(size: int) -> int:
    """Round ``size`` up to the next multiple of 8."""
    return (size + 7) & ~7


def identification_block(*, finalised: bool) -> bytes:
    """The 64-byte ID block at file offset 0.

    Parameters
    ----------
    finalised : bool
        ``True``: ``"MDF     "`` with no unfinalised flags. ``False``: ``"UnFinMF "``
        with the flags that tell a reader to recount the CG cycle counters and the
        length of the last DT block (what the recorder is updating at that moment).

    Returns
    -------
    bytes
        The block.
    """
    file_id = FILE_ID_FINALISED if finalised else FILE_ID_UNFINALISED
    flags = 0 if finalised else UNFIN_UPDATE_CG_COUNTER | UNFIN_UPDATE_LAST_DT_LENGTH
    return _ID.pack(
        file_id, MDF_VERSION_STR, PROGRAM_ID, b"\0" * 4, MDF_VERSION_NUMBER, b"\0" * 30, flags, 0
    )


def header_block(
    *,
    first_dg_addr: int,
    file_history_addr: int,
    comment_addr: int,
    start_time_ns: int,
    tz_offset_min: int,
    dst_offset_min: int,
) -> bytes:
    """The HD block (always at 0x40).

    Parameters
    ----------
    first_dg_addr, file_history_addr, comment_addr : int
        Links to the first DG, the first FH and the HD comment (MD block, or 0).
    start_time_ns : int
        Start of the recording, nanoseconds since 1970-01-01 UTC.
    tz_offset_min, dst_offset_min : int
        Local time-zone and daylight-saving offsets in minutes.

    Returns
    -------
    bytes
        The block.
    """
    return _HD.pack(
        b"##HD", 0, HD_BLOCK_SIZE, 6,
        first_dg_addr, file_history_addr, 0, 0, 0, comment_addr,
        start_time_ns, tz_offset_min, dst_offset_min, HD_TIME_OFFSET_VALID, 0, 0, 0, 0.0, 0.0,
    )  # fmt: skip


def file_history_block(
    *, comment_addr: int, time_ns: int, tz_offset_min: int, dst_offset_min: int
) -> bytes:
    """The FH block (one entry: the file was created by benchctl).

    Parameters
    ----------
    comment_addr : int
        Link to the MD block holding the ``<FHcomment>`` (required by the standard).
    time_ns, tz_offset_min, dst_offset_min : int
        When, as in :func:`header_block`.

    Returns
    -------
    bytes
        The block.
    """
    return _FH.pack(
        b"##FH", 0, FH_BLOCK_SIZE, 2, 0, comment_addr,
        time_ns, tz_offset_min, dst_offset_min, HD_TIME_OFFSET_VALID, b"\0" * 3,
    )  # fmt: skip


def data_group_block(*, first_cg_addr: int, data_block_addr: int, record_id_len: int) -> bytes:
    """The DG block: one data group holding every channel group, unsorted.

    Parameters
    ----------
    first_cg_addr, data_block_addr : int
        Links to the first CG and to the (single, growing) DT block.
    record_id_len : int
        Bytes of record id in front of each record (1 here).

    Returns
    -------
    bytes
        The block.
    """
    return _DG.pack(b"##DG", 0, DG_BLOCK_SIZE, 4, 0, first_cg_addr, data_block_addr, 0,
                    record_id_len, b"\0" * 7)  # fmt: skip


def channel_group_block(
    *,
    next_cg_addr: int,
    first_cn_addr: int,
    acq_name_addr: int,
    comment_addr: int,
    record_id: int,
    cycle_count: int,
    samples_byte_nr: int,
) -> bytes:
    """A CG block (no invalidation bytes, no flags).

    Parameters
    ----------
    next_cg_addr, first_cn_addr, acq_name_addr, comment_addr : int
        Links: next CG, first CN, acquisition name (TX), comment (TX or 0).
    record_id : int
        The record id that marks this group's records in the unsorted DT block.
    cycle_count : int
        Records of this group in the file (patched after every flush).
    samples_byte_nr : int
        Bytes of one record, record id excluded.

    Returns
    -------
    bytes
        The block.
    """
    return _CG.pack(
        b"##CG", 0, CG_BLOCK_SIZE, 6,
        next_cg_addr, first_cn_addr, acq_name_addr, 0, 0, comment_addr,
        record_id, cycle_count, 0, 0, 0, samples_byte_nr, 0,
    )  # fmt: skip


@dataclass(frozen=True)
class ChannelLayout:
    """Where and how one channel lies in a record.

    Attributes
    ----------
    name : str
        Channel name.
    data_type : int
        MDF ``cn_data_type`` (``DATA_TYPE_*``).
    byte_offset : int
        Offset in the record, record id excluded, in bytes.
    byte_count : int
        Size of the value in bytes.
    channel_type : int
        ``CHANNEL_TYPE_MASTER`` or ``CHANNEL_TYPE_VALUE``.
    sync_type : int
        ``SYNC_TYPE_TIME`` for the master, else ``SYNC_TYPE_NONE``.
    unit : str
        Physical unit ("" for none).
    comment : str
        Description ("" for none).
    """

    name: str
    data_type: int
    byte_offset: int
    byte_count: int
    channel_type: int = CHANNEL_TYPE_VALUE
    sync_type: int = SYNC_TYPE_NONE
    unit: str = ""
    comment: str = ""


def channel_block(
    layout: ChannelLayout, *, next_cn_addr: int, name_addr: int, unit_addr: int, comment_addr: int
) -> bytes:
    """A CN block without conversion (the values are physical as stored).

    Parameters
    ----------
    layout : ChannelLayout
        The channel.
    next_cn_addr, name_addr, unit_addr, comment_addr : int
        Links: next CN, name (TX), unit (TX or 0), comment (TX or 0).

    Returns
    -------
    bytes
        The block.
    """
    return _CN.pack(
        b"##CN", 0, CN_BLOCK_SIZE, 8,
        next_cn_addr, 0, name_addr, 0, 0, 0, unit_addr, comment_addr,
        layout.channel_type, layout.sync_type, layout.data_type, 0,
        layout.byte_offset, layout.byte_count * 8, 0, 0,
        0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def text_block(text: str, *, xml: bool = False) -> bytes:
    """A TX block (plain text) or MD block (XML), zero-terminated and padded.

    Parameters
    ----------
    text : str
        The text, encoded as UTF-8.
    xml : bool
        Write an MD block instead of a TX block.

    Returns
    -------
    bytes
        The block.
    """
    payload = text.encode("utf-8") + b"\0"
    payload += b"\0" * (align8(len(payload)) - len(payload))
    block_id = b"##MD" if xml else b"##TX"
    return _COMMON.pack(block_id, 0, DT_HEADER_SIZE + len(payload), 0) + payload


def data_block_header(data_length: int) -> bytes:
    """The 24-byte header of a DT block holding ``data_length`` bytes of records."""
    return _COMMON.pack(b"##DT", 0, DT_HEADER_SIZE + data_length, 0)


def file_history_comment(*, tool_version: str, text: str) -> str:
    """The ``<FHcomment>`` XML the FH block links to (tool id, vendor, version)."""
    return (
        "<FHcomment xmlns='http://www.asam.net/mdf/v4'>"
        f"<TX>{escape(text)}</TX>"
        "<tool_id>benchctl</tool_id>"
        "<tool_vendor>benchctl</tool_vendor>"
        f"<tool_version>{escape(tool_version)}</tool_version>"
        "</FHcomment>"
    )


def header_comment(*, description: str, properties: dict[str, str]) -> str:
    """The ``<HDcomment>`` XML: a description and ``common_properties`` (key -> text)."""
    elements = "".join(
        f"<e name={_quote_attr(key)}>{escape(value)}</e>" for key, value in properties.items()
    )
    return (
        "<HDcomment xmlns='http://www.asam.net/mdf/v4'>"
        f"<TX>{escape(description)}</TX>"
        f"<common_properties>{elements}</common_properties>"
        "</HDcomment>"
    )


def _quote_attr(value: str) -> str:
    return '"' + escape(value, {'"': "&quot;"}) + '"'
