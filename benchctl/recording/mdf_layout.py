"""Layout of a streaming MDF 4.10 file: all metadata first, one growing DT block last.

::

    0x00  ID   (patched: finalised / unfinalised around each header update)
    0x40  HD -> FH -> MD(FHcomment); HD -> MD(HDcomment)
          DG (record id 1 byte) -> CG "DAQ" -> CG "calibration_writes" -> CG "sweep_events"
                                   each CG -> CN master "time" -> CN ... (-> TX names, units)
          DT   (last block; its length and every CG's cycle count are patched in place)
          records of all groups, interleaved in arrival order, each behind its record id

Only the metadata is laid out here (pure, no I/O); :mod:`benchctl.recording.mdf_writer`
writes it once and then appends records.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from benchctl.recording import mdf_blocks as blk


@dataclass(frozen=True)
class GroupLayout:
    """One channel group of the data group.

    Attributes
    ----------
    acq_name : str
        The group's acquisition name (what asammdf shows as the group name).
    record_id : int
        1..255, the byte in front of each of its records.
    channels : tuple of ChannelLayout
        Master first; offsets relative to the record, record id excluded.
    comment : str
        Group comment.
    """

    acq_name: str
    record_id: int
    channels: tuple[blk.ChannelLayout, ...]
    comment: str = ""

    @property
    def record_size(self) -> int:
        """Bytes of one record, record id excluded."""
        return max(ch.byte_offset + ch.byte_count for ch in self.channels)


@dataclass(frozen=True)
class FileLayout:
    """The metadata of a streaming file and where its patchable fields lie.

    Attributes
    ----------
    metadata : bytes
        Everything from offset 0 to the DT block header included (empty DT).
    cg_addresses : tuple of int
        File offset of each group's CG block, in the order of the groups.
    dt_address : int
        File offset of the DT block.
    """

    metadata: bytes
    cg_addresses: tuple[int, ...]
    dt_address: int

    @property
    def data_start(self) -> int:
        """File offset of the first record byte."""
        return self.dt_address + blk.DT_HEADER_SIZE


@dataclass(frozen=True)
class FileInfo:
    """File-level texts and times of a recording.

    Attributes
    ----------
    start_time_ns : int
        Recording start, ns since 1970-01-01 UTC.
    tz_offset_min, dst_offset_min : int
        Local time-zone and daylight-saving offsets in minutes.
    description : str
        HD comment text.
    properties : Mapping of str to str
        HD ``common_properties`` (metadata of the run).
    tool_version : str
        benchctl's version, for the FH block.
    """

    start_time_ns: int
    tz_offset_min: int
    dst_offset_min: int
    description: str
    properties: Mapping[str, str]
    tool_version: str


class _Builder:
    """Appends 8-aligned blocks to a buffer; texts are deduplicated."""

    def __init__(self, start: int) -> None:
        self._start = start
        self._buf = bytearray()
        self._texts: dict[tuple[str, bool], int] = {}

    @property
    def end(self) -> int:
        return self._start + len(self._buf)

    def reserve(self, size: int) -> int:
        address = self.end
        self._buf += b"\0" * blk.align8(size)
        return address

    def put(self, address: int, block: bytes) -> None:
        offset = address - self._start
        self._buf[offset : offset + len(block)] = block

    def add(self, block: bytes) -> int:
        address = self.reserve(len(block))
        self.put(address, block)
        return address

    def text(self, text: str, *, xml: bool = False) -> int:
        if not text:
            return 0
        key = (text, xml)
        if key not in self._texts:
            self._texts[key] = self.add(blk.text_block(text, xml=xml))
        return self._texts[key]

    def data(self) -> bytes:
        return bytes(self._buf)


def build_layout(groups: Sequence[GroupLayout], info: FileInfo) -> FileLayout:
    """Lay out ID, HD, FH, DG, the CGs with their CNs and texts, and an empty DT block.

    Parameters
    ----------
    groups : sequence of GroupLayout
        The channel groups, in file order; record ids must be distinct.
    info : FileInfo
        File-level texts and times.

    Returns
    -------
    FileLayout
        The metadata bytes and the addresses the writer patches.
    """
    b = _Builder(blk.HD_BLOCK_ADDRESS + blk.HD_BLOCK_SIZE)
    fh_comment = b.text(
        blk.file_history_comment(tool_version=info.tool_version, text="recorded by benchctl"),
        xml=True,
    )
    fh_addr = b.add(
        blk.file_history_block(
            comment_addr=fh_comment,
            time_ns=info.start_time_ns,
            tz_offset_min=info.tz_offset_min,
            dst_offset_min=info.dst_offset_min,
        )
    )
    hd_comment = b.text(
        blk.header_comment(description=info.description, properties=dict(info.properties)),
        xml=True,
    )
    dg_addr = b.reserve(blk.DG_BLOCK_SIZE)
    cg_addrs = [b.reserve(blk.CG_BLOCK_SIZE) for _ in groups]
    for index, group in enumerate(groups):
        cn_addrs = [b.reserve(blk.CN_BLOCK_SIZE) for _ in group.channels]
        for cn_index, channel in enumerate(group.channels):
            next_cn = cn_addrs[cn_index + 1] if cn_index + 1 < len(cn_addrs) else 0
            block = blk.channel_block(
                channel,
                next_cn_addr=next_cn,
                name_addr=b.text(channel.name),
                unit_addr=b.text(channel.unit),
                comment_addr=b.text(channel.comment),
            )
            b.put(cn_addrs[cn_index], block)
        next_cg = cg_addrs[index + 1] if index + 1 < len(cg_addrs) else 0
        cg_block = blk.channel_group_block(
            next_cg_addr=next_cg,
            first_cn_addr=cn_addrs[0],
            acq_name_addr=b.text(group.acq_name),
            comment_addr=b.text(group.comment),
            record_id=group.record_id,
            cycle_count=0,
            samples_byte_nr=group.record_size,
        )
        b.put(cg_addrs[index], cg_block)
    dt_addr = b.add(blk.data_block_header(0))
    dg_block = blk.data_group_block(
        first_cg_addr=cg_addrs[0], data_block_addr=dt_addr, record_id_len=1
    )
    b.put(dg_addr, dg_block)
    head = blk.identification_block(finalised=True) + blk.header_block(
        first_dg_addr=dg_addr,
        file_history_addr=fh_addr,
        comment_addr=hd_comment,
        start_time_ns=info.start_time_ns,
        tz_offset_min=info.tz_offset_min,
        dst_offset_min=info.dst_offset_min,
    )
    return FileLayout(metadata=head + b.data(), cg_addresses=tuple(cg_addrs), dt_address=dt_addr)
