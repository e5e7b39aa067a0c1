"""The raw recording: every DAQ sample and calibration write, streamed to an MDF4 file.

Why our own writer: asammdf (8.x) writes MDF4 only as a whole, ``MDF.append`` then
``MDF.save``, which rewrites the entire file each time; it has no streaming or
append-to-file mode (asammdf issue #11, "Streaming/Appending support?", was answered
with "a new MDFRecorder class" that was never built). Periodic flushes through it would
cost O(n^2) and leave the file invalid while it is rewritten. So this module writes
MDF 4.10 itself, the way bus loggers do, and asammdf is used only to read it back.

The file (see :mod:`benchctl.recording.mdf_layout`) is one data group with three
channel groups as *unsorted* records behind a 1-byte record id: ``DAQ`` (master
``time`` = ECU time in s, then every DAQ signal), ``calibration_writes`` and
``sweep_events``. All metadata lies before a single DT block at the end of the file,
and that block grows. A flush

1. appends the new records after the end of the DT block, fsync (the file is still a
   valid, complete MDF4: the new bytes are not referenced yet);
2. marks the file unfinalised (ID block ``UnFinMF``, flags "update CG counters" and
   "update length of last DT block"), fsync;
3. patches the DT block's length and the CG cycle counters in place, fsync;
4. marks the file finalised again (``MDF``, flags 0); made durable by the next
   flush's first fsync or by :meth:`~MdfRecorder.close`.

So after every flush the file is a finalised, complete MDF4 that asammdf, CANape and
INCA open; if the process dies (``kill -9``) in the middle of a flush, the file is an
unfinalised MDF4 whose flags tell the reader exactly what to recount, and asammdf
recovers every record written by step 1. The fsyncs order the steps on disk, so the
same holds for a power cut (on a file system that honours fsync). Between flushes,
what was appended since the last flush is lost in a crash, nothing else: with
``flush_interval_s`` = 0.5 s, at most that plus one block.

Flushes happen on :meth:`MdfRecorder.flush`, on :meth:`~MdfRecorder.close`, and
whenever an append finds ``flush_interval_s`` passed since the last flush (there is no
timer thread: a caller that may go quiet calls :meth:`~MdfRecorder.flush_if_due`).
"""

from __future__ import annotations

import io
import math
import os
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType

import numpy as np

from benchctl.errors import RecordingWriteError
from benchctl.recording import mdf_blocks as blk
from benchctl.recording import mdf_records as rec
from benchctl.recording.mdf_layout import FileInfo, FileLayout, build_layout
from benchctl.recording.mdf_records import (
    RecordingInputError,
    RecordingTruncationWarning,
    SignalSpec,
)

__all__ = [
    "MdfRecorder",
    "RecordedCounts",
    "RecordingInputError",
    "RecordingTruncationWarning",
    "SignalSpec",
]

_U64 = struct.Struct("<Q")
_GROUPS = (rec.DAQ_RECORD_ID, rec.CAL_RECORD_ID, rec.EVENT_RECORD_ID)


@dataclass(frozen=True)
class RecordedCounts:
    """Records of each kind that are on disk (as of the last successful flush).

    Attributes
    ----------
    daq_samples : int
        DAQ samples (one per time stamp, all signals).
    calibration_writes : int
        Calibration writes logged.
    events : int
        Sweep events logged.
    last_daq_time_s : float
        ECU time of the last DAQ sample on disk, s (NaN if none).
    """

    daq_samples: int
    calibration_writes: int
    events: int
    last_daq_time_s: float


def _package_version() -> str:
    try:
        return version("benchctl")
    except PackageNotFoundError:
        return "unknown"


def _file_info(metadata: Mapping[str, object] | None) -> FileInfo:
    now = datetime.now().astimezone()
    utc_offset = now.utcoffset()
    dst = now.dst()
    dst_min = int(dst.total_seconds() // 60) if dst is not None else 0
    offset_min = int(utc_offset.total_seconds() // 60) - dst_min if utc_offset is not None else 0
    properties = {str(key): str(value) for key, value in (metadata or {}).items()}
    return FileInfo(
        start_time_ns=time.time_ns(),
        tz_offset_min=offset_min,
        dst_offset_min=dst_min,
        description="benchctl raw recording: DAQ samples, calibration writes, sweep events",
        properties=properties,
        tool_version=_package_version(),
    )


class MdfRecorder:
    """Streams DAQ samples, calibration writes and sweep events to an MDF 4.10 file.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mf4`` file to create. It must not exist unless ``overwrite``.
    signals : sequence of SignalSpec
        The DAQ signals: one channel each in the ``DAQ`` group, in this order.
    flush_interval_s : float
        Flush when an append finds this much time passed since the last flush, s.
        A crash loses at most this plus one block.
    metadata : dict, optional
        Run metadata (plan name, ECU, operator ...), written as the HD comment's
        ``common_properties`` (values as ``str``).
    overwrite : bool
        Replace an existing file instead of refusing.
    clock : callable, optional
        Monotonic clock in s for the flush interval (default :func:`time.monotonic`).

    Raises
    ------
    RecordingInputError
        Invalid signal list or flush interval.
    RecordingWriteError
        The file cannot be created (exists, permission, disk).

    Notes
    -----
    Meant to be fed from one consumer thread; every public method takes an internal
    lock, so :meth:`close` from another thread is safe. Times must not decrease within
    each group (DAQ, calibration writes, events), each checked on its own.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        signals: Sequence[SignalSpec],
        *,
        flush_interval_s: float = 0.5,
        metadata: Mapping[str, object] | None = None,
        overwrite: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        specs = rec.check_specs(signals)
        interval_s = float(flush_interval_s) if isinstance(flush_interval_s, int | float) else 0.0
        if not (math.isfinite(interval_s) and interval_s > 0):
            raise RecordingInputError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self._path = Path(path)
        self._specs = specs
        self._flush_interval_s = interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._encoder = rec.DaqEncoder(specs)
        self._layout: FileLayout = build_layout(rec.group_layouts(specs), _file_info(metadata))
        self._pending = bytearray()
        self._pending_counts = dict.fromkeys(_GROUPS, 0)
        self._flushed_counts = dict.fromkeys(_GROUPS, 0)
        self._last_time_s = dict.fromkeys(_GROUPS, float("-inf"))
        self._flushed_last_daq_s = float("nan")
        self._closed = False
        self._file = self._create(overwrite)
        self._data_end = self._layout.data_start
        self._last_flush_s = clock()

    # -- file -------------------------------------------------------------------------

    def _create(self, overwrite: bool) -> io.FileIO:
        try:
            handle = io.FileIO(self._path, "w+" if overwrite else "x+")
        except OSError as exc:
            raise RecordingWriteError(f"{self._path}: cannot create the recording: {exc}") from exc
        try:
            self._write_at(handle, 0, self._layout.metadata)
            os.fsync(handle.fileno())
            _fsync_directory(self._path.parent)
        except OSError as exc:
            handle.close()
            self._path.unlink(missing_ok=True)  # a partial header is no recording
            raise RecordingWriteError(f"{self._path}: cannot write the recording: {exc}") from exc
        return handle

    @staticmethod
    def _write_at(handle: io.FileIO, offset: int, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        handle.seek(offset)
        while view:
            written = handle.write(view)
            if not written:
                raise OSError("write returned 0 bytes")
            view = view[written:]

    def _sync(self) -> None:
        os.fsync(self._file.fileno())

    # -- public API --------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The recording's file."""
        return self._path

    @property
    def signals(self) -> tuple[SignalSpec, ...]:
        """The DAQ signals, in record order."""
        return self._specs

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    @property
    def flushed(self) -> RecordedCounts:
        """What is on disk, as of the last successful flush."""
        with self._lock:
            return RecordedCounts(
                daq_samples=self._flushed_counts[rec.DAQ_RECORD_ID],
                calibration_writes=self._flushed_counts[rec.CAL_RECORD_ID],
                events=self._flushed_counts[rec.EVENT_RECORD_ID],
                last_daq_time_s=self._flushed_last_daq_s,
            )

    def append_samples(self, ecu_time_s: np.ndarray, values: Mapping[str, np.ndarray]) -> None:
        """Record a block of DAQ samples.

        Parameters
        ----------
        ecu_time_s : numpy.ndarray
            1-D ECU times of the samples, s; finite, non-decreasing, not before the
            previous block's last sample.
        values : Mapping of str to numpy.ndarray
            For every DAQ signal, its physical values, as long as ``ecu_time_s``;
            stored in the signal's dtype (bit for bit when already of that type).

        Raises
        ------
        RecordingInputError
            Unknown or missing signal, length mismatch, bad time, or values the
            signal's type cannot hold; nothing of the block is recorded.
        RecordingWriteError
            The recorder is closed, or the flush this append triggered failed (the
            block is kept and goes out with the next flush).
        """
        try:
            times = np.asarray(ecu_time_s, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise RecordingInputError(
                f"ECU time is not an array of numbers: {exc}", key=rec.DAQ_GROUP
            ) from exc
        if times.ndim != 1:
            raise RecordingInputError(
                f"ECU time must be 1-D, got shape {times.shape}", key=rec.DAQ_GROUP
            )
        with self._lock:
            self._check_open()
            rec.check_times(times, self._last_time_s[rec.DAQ_RECORD_ID], rec.DAQ_GROUP)
            records = self._encoder.encode(times, values)
            if times.size:
                self._queue(rec.DAQ_RECORD_ID, records, times.size, float(times[-1]))
            self._flush_if_due_locked()

    def log_write(self, ecu_time_s: float, name: str, raw: int | float, physical: float) -> None:
        """Record one calibration write (group ``calibration_writes``).

        Parameters
        ----------
        ecu_time_s : float
            ECU time of the write, s; not before the previous write's.
        name : str
            Calibration name; longer than 64 bytes of UTF-8 is cut, with a
            :class:`RecordingTruncationWarning`.
        raw : int or float
            Raw value written (stored as float64).
        physical : float
            Physical value written.

        Raises
        ------
        RecordingInputError
            Bad time or value; nothing recorded.
        RecordingWriteError
            Closed, or the flush this call triggered failed.
        """
        with self._lock:
            self._check_open()
            time_s, record = rec.encode_calibration(
                ecu_time_s, name, raw, physical, self._last_time_s[rec.CAL_RECORD_ID]
            )
            self._queue(rec.CAL_RECORD_ID, record, 1, time_s)
            self._flush_if_due_locked()

    def log_event(self, ecu_time_s: float, text: str) -> None:
        """Record one sweep event (group ``sweep_events``; text cut to 256 bytes).

        Parameters
        ----------
        ecu_time_s : float
            ECU time of the event, s; not before the previous event's.
        text : str
            What happened (``"point 3 start"``, ``"stop: gain margin < 3 dB"``).

        Raises
        ------
        RecordingInputError
            Bad time or text; nothing recorded.
        RecordingWriteError
            Closed, or the flush this call triggered failed.
        """
        with self._lock:
            self._check_open()
            last_s = self._last_time_s[rec.EVENT_RECORD_ID]
            time_s, record = rec.encode_event(ecu_time_s, text, last_s)
            self._queue(rec.EVENT_RECORD_ID, record, 1, time_s)
            self._flush_if_due_locked()

    def flush_if_due(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush.

        Returns
        -------
        bool
            Whether a flush happened.
        """
        with self._lock:
            self._check_open()
            return self._flush_if_due_locked()

    def flush(self) -> None:
        """Write everything recorded so far; afterwards the file is a complete MDF4.

        Raises
        ------
        RecordingWriteError
            The write failed; the records are kept for the next attempt and the
            file on disk still holds everything up to the previous flush.
        """
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Flush and close the file. Idempotent.

        Raises
        ------
        RecordingWriteError
            The final flush failed (the file is closed anyway and holds everything up
            to the previous flush).
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._flush_locked()
                self._sync()
            except OSError as exc:
                raise self._write_error(exc) from exc
            finally:
                self._file.close()

    def __enter__(self) -> MdfRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"MdfRecorder({str(self._path)!r}, {len(self._specs)} signals, {state})"

    # -- internals (lock held) ---------------------------------------------------------

    def _write_error(self, exc: OSError) -> RecordingWriteError:
        return RecordingWriteError(f"{self._path}: cannot write the recording: {exc}")

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingWriteError(f"{self._path}: the recording is closed")

    def _queue(self, record_id: int, records: bytes, count: int, last_time_s: float) -> None:
        self._pending += records
        self._pending_counts[record_id] += count
        self._last_time_s[record_id] = last_time_s

    def _flush_if_due_locked(self) -> bool:
        if self._clock() - self._last_flush_s < self._flush_interval_s:
            return False
        self._flush_locked()
        return True

    def _flush_locked(self) -> None:
        if not self._pending:
            self._last_flush_s = self._clock()
            return
        new_end = self._data_end + len(self._pending)
        counts = {rid: self._flushed_counts[rid] + self._pending_counts[rid] for rid in _GROUPS}
        try:
            self._append_records()
            self._sync()
            self._write_at(self._file, 0, blk.identification_block(finalised=False))
            self._sync()
            self._patch_headers(new_end, counts)
            self._sync()
            self._write_at(self._file, 0, blk.identification_block(finalised=True))
        except OSError as exc:
            raise self._write_error(exc) from exc
        self._data_end = new_end
        self._flushed_counts = counts
        if self._pending_counts[rec.DAQ_RECORD_ID]:
            self._flushed_last_daq_s = self._last_time_s[rec.DAQ_RECORD_ID]
        self._pending = bytearray()
        self._pending_counts = dict.fromkeys(_GROUPS, 0)
        self._last_flush_s = self._clock()

    def _append_records(self) -> None:
        """Step 1 of a flush: the records go after the DT block's current end."""
        self._write_at(self._file, self._data_end, self._pending)

    def _patch_headers(self, new_end: int, counts: Mapping[int, int]) -> None:
        """Step 3 of a flush: DT length and cycle counters, in place."""
        layout = self._layout
        dt_length = new_end - layout.dt_address
        self._write_at(self._file, layout.dt_address + blk.BLOCK_LEN_OFFSET, _U64.pack(dt_length))
        for record_id, cg_address in zip(_GROUPS, layout.cg_addresses, strict=True):
            if counts[record_id] != self._flushed_counts[record_id]:
                offset = cg_address + blk.CG_CYCLE_COUNT_OFFSET
                self._write_at(self._file, offset, _U64.pack(counts[record_id]))


def _fsync_directory(directory: Path) -> None:
    """Make the new file's directory entry durable (POSIX; a no-op where unsupported)."""
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
