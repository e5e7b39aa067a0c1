"""The three record kinds of the raw recording, and checking what goes into them.

Each kind is one channel group of the MDF file (see :mod:`benchctl.recording.mdf_layout`):

========================  ====  ===================================================
group (acquisition name)  id    record (after the 1-byte record id)
========================  ====  ===================================================
``DAQ``                   1     ``time`` f64, then each DAQ signal in its own type
``calibration_writes``    2     ``time`` f64, ``calibration_name`` UTF-8[64],
                                ``calibration_raw`` f64, ``calibration_physical`` f64
``sweep_events``          3     ``time`` f64, ``event_text`` UTF-8[256]
========================  ====  ===================================================

Everything a record needs is validated before a single byte of it is produced, so a bad
call leaves the recording exactly as it was.
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from benchctl.ecu.config import DataType
from benchctl.errors import RecordingWriteError, where
from benchctl.recording import mdf_blocks as blk
from benchctl.recording.mdf_layout import GroupLayout

DAQ_RECORD_ID = 1
CAL_RECORD_ID = 2
EVENT_RECORD_ID = 3

DAQ_GROUP = "DAQ"
CAL_GROUP = "calibration_writes"
EVENT_GROUP = "sweep_events"

MASTER_NAME = "time"
CAL_NAME_CHANNEL = "calibration_name"
CAL_RAW_CHANNEL = "calibration_raw"
CAL_PHYSICAL_CHANNEL = "calibration_physical"
EVENT_TEXT_CHANNEL = "event_text"

#: Channel names the recorder uses itself; a DAQ signal may not take one.
RESERVED_NAMES = frozenset(
    {MASTER_NAME, CAL_NAME_CHANNEL, CAL_RAW_CHANNEL, CAL_PHYSICAL_CHANNEL, EVENT_TEXT_CHANNEL}
)

CAL_NAME_BYTES = 64
EVENT_TEXT_BYTES = 256

#: benchctl type -> (numpy little-endian type, MDF cn_data_type).
DTYPES: Mapping[str, tuple[str, int]] = {
    "U8": ("<u1", blk.DATA_TYPE_UNSIGNED_INTEL),
    "I8": ("<i1", blk.DATA_TYPE_SIGNED_INTEL),
    "U16": ("<u2", blk.DATA_TYPE_UNSIGNED_INTEL),
    "I16": ("<i2", blk.DATA_TYPE_SIGNED_INTEL),
    "U32": ("<u4", blk.DATA_TYPE_UNSIGNED_INTEL),
    "I32": ("<i4", blk.DATA_TYPE_SIGNED_INTEL),
    "U64": ("<u8", blk.DATA_TYPE_UNSIGNED_INTEL),
    "I64": ("<i8", blk.DATA_TYPE_SIGNED_INTEL),
    "F32": ("<f4", blk.DATA_TYPE_REAL_INTEL),
    "F64": ("<f8", blk.DATA_TYPE_REAL_INTEL),
}

_CAL_RECORD = struct.Struct(f"<Bd{CAL_NAME_BYTES}sdd")
_EVENT_RECORD = struct.Struct(f"<Bd{EVENT_TEXT_BYTES}s")
_EXACT_INT_LIMIT = 2**53


class RecordingInputError(RecordingWriteError, ValueError):
    """A call to the recorder was given data it cannot record; nothing was written.

    Parameters
    ----------
    message : str
        What is wrong.
    key : str, optional
        The signal, calibration or group it is about; rendered as a ``key:`` prefix.
    """

    def __init__(self, message: str, *, key: str | None = None) -> None:
        self.message = message
        self.key = key
        super().__init__(where(key=key) + message)


class RecordingTruncationWarning(UserWarning):
    """A calibration name or event text was longer than its fixed-size channel."""


@dataclass(frozen=True)
class SignalSpec:
    """One DAQ signal of the recording (its physical value).

    Attributes
    ----------
    name : str
        Channel name, what ``MDF(path).get(name)`` finds it by.
    unit : str
        Physical unit ("" for none).
    dtype : str
        Storage type: ``"U8"``, ``"I8"``, ``"U16"``, ``"I16"``, ``"U32"``, ``"I32"``,
        ``"U64"``, ``"I64"``, ``"F32"`` or ``"F64"``.
    comment : str
        Description.
    """

    name: str
    unit: str
    dtype: DataType
    comment: str = ""


def _layout(
    name: str, dtype: str, offset: int, unit: str = "", comment: str = ""
) -> blk.ChannelLayout:
    np_type, data_type = DTYPES[dtype]
    return blk.ChannelLayout(
        name=name,
        data_type=data_type,
        byte_offset=offset,
        byte_count=np.dtype(np_type).itemsize,
        unit=unit,
        comment=comment,
    )


def _master() -> blk.ChannelLayout:
    return blk.ChannelLayout(
        name=MASTER_NAME,
        data_type=blk.DATA_TYPE_REAL_INTEL,
        byte_offset=0,
        byte_count=8,
        channel_type=blk.CHANNEL_TYPE_MASTER,
        sync_type=blk.SYNC_TYPE_TIME,
        unit="s",
        comment="ECU time",
    )


def _string(name: str, offset: int, size: int, comment: str) -> blk.ChannelLayout:
    return blk.ChannelLayout(
        name=name,
        data_type=blk.DATA_TYPE_STRING_UTF_8,
        byte_offset=offset,
        byte_count=size,
        comment=comment,
    )


def check_specs(signals: Sequence[SignalSpec]) -> tuple[SignalSpec, ...]:
    """Validate the DAQ signal list: non-empty, unique names, known types, no reserved name.

    Parameters
    ----------
    signals : sequence of SignalSpec
        The signals.

    Returns
    -------
    tuple of SignalSpec
        The same signals.

    Raises
    ------
    RecordingInputError
        Naming the offending signal.
    """
    specs = tuple(signals)
    if not specs:
        raise RecordingInputError("a recording needs at least one DAQ signal")
    seen: set[str] = set()
    for spec in specs:
        if not isinstance(spec, SignalSpec):
            raise RecordingInputError(f"expected a SignalSpec, got {type(spec).__name__}")
        if not spec.name or not isinstance(spec.name, str):
            raise RecordingInputError("a signal name must be a non-empty string")
        if spec.name in RESERVED_NAMES:
            raise RecordingInputError("this name is used by the recording itself", key=spec.name)
        if spec.name in seen:
            raise RecordingInputError("signal listed twice", key=spec.name)
        if spec.dtype not in DTYPES:
            known = ", ".join(DTYPES)
            raise RecordingInputError(
                f"unknown dtype {spec.dtype!r}, expected one of {known}", key=spec.name
            )
        seen.add(spec.name)
    return specs


def group_layouts(specs: Sequence[SignalSpec]) -> tuple[GroupLayout, ...]:
    """The three channel groups for these DAQ signals (DAQ, calibration writes, events)."""
    daq = [_master()]
    offset = 8
    for spec in specs:
        daq.append(_layout(spec.name, spec.dtype, offset, spec.unit, spec.comment))
        offset += daq[-1].byte_count
    cal = (
        _master(),
        _string(CAL_NAME_CHANNEL, 8, CAL_NAME_BYTES, "calibration written (UTF-8)"),
        _layout(CAL_RAW_CHANNEL, "F64", 8 + CAL_NAME_BYTES, comment="raw value written"),
        _layout(CAL_PHYSICAL_CHANNEL, "F64", 16 + CAL_NAME_BYTES, comment="physical value"),
    )
    events = (_master(), _string(EVENT_TEXT_CHANNEL, 8, EVENT_TEXT_BYTES, "sweep event (UTF-8)"))
    return (
        GroupLayout(DAQ_GROUP, DAQ_RECORD_ID, tuple(daq), "DAQ samples, physical values"),
        GroupLayout(CAL_GROUP, CAL_RECORD_ID, cal, "calibration writes"),
        GroupLayout(EVENT_GROUP, EVENT_RECORD_ID, events, "sweep events"),
    )


def check_times(ecu_time_s: np.ndarray, last_s: float, what: str) -> None:
    """Raise unless the times are finite, non-decreasing and not before ``last_s``.

    Parameters
    ----------
    ecu_time_s : numpy.ndarray
        1-D float64 times, s.
    last_s : float
        The last time already recorded in this group (``-inf`` if none).
    what : str
        Group name, for the message.

    Raises
    ------
    RecordingInputError
        On NaN/inf, a step back inside the block, or a block starting before ``last_s``.
    """
    if ecu_time_s.size == 0:
        return
    if not np.isfinite(ecu_time_s).all():
        raise RecordingInputError("ECU time contains NaN or inf", key=what)
    back = ecu_time_s[1:] < ecu_time_s[:-1]
    if back.any():
        index = int(np.argmax(back))
        raise RecordingInputError(
            f"ECU time goes back at index {index + 1}: "
            f"{ecu_time_s[index]!r} -> {ecu_time_s[index + 1]!r} s",
            key=what,
        )
    if ecu_time_s[0] < last_s:
        raise RecordingInputError(
            f"ECU time {ecu_time_s[0]!r} s is before the last one recorded, {last_s!r} s", key=what
        )


def _as_column(name: str, spec: SignalSpec, value: object, n: int) -> np.ndarray:
    np_type = np.dtype(DTYPES[spec.dtype][0])
    try:
        column = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise RecordingInputError(f"values are not an array: {exc}", key=name) from exc
    if column.ndim != 1 or column.shape[0] != n:
        raise RecordingInputError(
            f"expected {n} values (1-D, like the time), got shape {column.shape}", key=name
        )
    kind = column.dtype.kind
    if np_type.kind == "f":
        if kind not in "biuf":
            raise RecordingInputError(f"values of type {column.dtype} are not numbers", key=name)
        return column
    info = np.iinfo(np_type)
    if kind == "b":
        return column
    if kind == "f":
        if not np.isfinite(column).all() or (column != np.trunc(column)).any():
            raise RecordingInputError(f"{spec.dtype} signal given non-integer values", key=name)
    elif kind not in "iu":
        raise RecordingInputError(f"values of type {column.dtype} are not numbers", key=name)
    if n and (column.min() < info.min or column.max() > info.max):
        raise RecordingInputError(f"values outside the range of {spec.dtype}", key=name)
    return column


class DaqEncoder:
    """Turns a block of DAQ samples into unsorted MDF records (record id 1 in front).

    Parameters
    ----------
    specs : sequence of SignalSpec
        The validated DAQ signals, in record order.
    """

    def __init__(self, specs: Sequence[SignalSpec]) -> None:
        self._specs = {spec.name: spec for spec in specs}
        names = ["record_id", MASTER_NAME, *self._specs]
        formats = ["u1", "<f8", *(DTYPES[s.dtype][0] for s in specs)]
        self._dtype = np.dtype({"names": names, "formats": formats})  # packed, no padding

    @property
    def record_size(self) -> int:
        """Bytes of one record, record id included."""
        return self._dtype.itemsize

    def encode(self, ecu_time_s: np.ndarray, values: Mapping[str, object]) -> bytes:
        """Validate one block and return its records.

        Parameters
        ----------
        ecu_time_s : numpy.ndarray
            1-D float64 ECU times, s (already checked by :func:`check_times`).
        values : Mapping of str to array_like
            One 1-D array per DAQ signal, each as long as ``ecu_time_s``.

        Returns
        -------
        bytes
            ``len(ecu_time_s)`` records.

        Raises
        ------
        RecordingInputError
            Unknown or missing signal, wrong length, or values the signal's type
            cannot hold (integers out of range, non-integers for an integer type).
        """
        unknown = sorted(set(values) - set(self._specs), key=str)
        if unknown:
            known = ", ".join(self._specs)
            raise RecordingInputError(
                f"not a signal of this recording (signals: {known})", key=str(unknown[0])
            )
        missing = [name for name in self._specs if name not in values]
        if missing:
            raise RecordingInputError("no values given for this signal", key=missing[0])
        n = ecu_time_s.shape[0]
        columns = {
            name: _as_column(name, spec, values[name], n) for name, spec in self._specs.items()
        }
        records = np.empty(n, dtype=self._dtype)
        records["record_id"] = DAQ_RECORD_ID
        records[MASTER_NAME] = ecu_time_s
        with np.errstate(over="ignore", invalid="ignore"):  # F64 -> F32 overflow gives inf
            for name, column in columns.items():
                records[name] = column
        return records.tobytes()


def fixed_utf8(text: str, size: int, what: str) -> bytes:
    """Encode ``text`` as UTF-8 in at most ``size`` bytes, cut at a character boundary.

    Parameters
    ----------
    text : str
        The text.
    size : int
        The channel's size in bytes.
    what : str
        What the text is, for the warning.

    Returns
    -------
    bytes
        At most ``size`` bytes (struct pads with zeros).

    Warns
    -----
    RecordingTruncationWarning
        When the text had to be cut.
    """
    if not isinstance(text, str):
        raise RecordingInputError(f"{what} must be a string, got {type(text).__name__}")
    encoded = text.encode("utf-8")
    if len(encoded) <= size:
        return encoded
    cut = encoded[:size].decode("utf-8", errors="ignore").encode("utf-8")
    warnings.warn(
        f"{what} {text[:40]!r}... is {len(encoded)} bytes of UTF-8, "
        f"recorded truncated to {len(cut)}",
        RecordingTruncationWarning,
        stacklevel=4,
    )
    return cut


def _finite_time(ecu_time_s: float, last_s: float, what: str) -> float:
    try:
        value = float(ecu_time_s)
    except (TypeError, ValueError) as exc:
        raise RecordingInputError(f"ECU time is not a number: {ecu_time_s!r}", key=what) from exc
    check_times(np.array([value]), last_s, what)
    return value


def encode_calibration(
    ecu_time_s: float, name: str, raw: int | float, physical: float, last_s: float
) -> tuple[float, bytes]:
    """Validate one calibration write and return ``(time_s, record)``.

    Parameters
    ----------
    ecu_time_s : float
        ECU time of the write, s.
    name : str
        Calibration name (cut to 64 bytes of UTF-8 with a warning).
    raw : int or float
        Raw value written; stored as float64 (exact for integers up to 2**53; larger
        ones are stored rounded, with a warning).
    physical : float
        Physical value.
    last_s : float
        Time of the previous calibration write.

    Returns
    -------
    tuple of (float, bytes)
        The time as recorded and the record, id included.
    """
    time_s = _finite_time(ecu_time_s, last_s, CAL_GROUP)
    if isinstance(raw, bool) or not isinstance(raw, int | float | np.integer | np.floating):
        raise RecordingInputError(f"raw value must be a number, got {raw!r}", key=str(name))
    try:
        physical_f = float(physical)
        raw_f = float(raw)
    except (TypeError, ValueError, OverflowError) as exc:
        raise RecordingInputError(f"value is not a float64: {exc}", key=str(name)) from exc
    name_bytes = fixed_utf8(name, CAL_NAME_BYTES, "calibration name")
    if isinstance(raw, int | np.integer) and abs(int(raw)) > _EXACT_INT_LIMIT:
        warnings.warn(
            f"{name}: raw value {raw} is stored as float64 and rounded",
            RecordingTruncationWarning,
            stacklevel=3,
        )
    return time_s, _CAL_RECORD.pack(CAL_RECORD_ID, time_s, name_bytes, raw_f, physical_f)


def encode_event(ecu_time_s: float, text: str, last_s: float) -> tuple[float, bytes]:
    """Validate one sweep event and return ``(time_s, record)`` (text cut to 256 bytes)."""
    time_s = _finite_time(ecu_time_s, last_s, EVENT_GROUP)
    text_bytes = fixed_utf8(text, EVENT_TEXT_BYTES, "event text")
    return time_s, _EVENT_RECORD.pack(EVENT_RECORD_ID, time_s, text_bytes)
