"""XCP protocol constants as data: commands, error codes, resources, packet ids.

Each table is one enum whose members carry their attributes, so a code, its name, its
text and its properties are defined in exactly one place (like pyxcp's
``errormatrix.py``):

* :class:`Command` - command code, minimum request length in bytes (the command byte
  included) and the resource that protects it;
* :class:`ErrorCode` - error code, text (after ASAM MCD-1 XCP, Part 2, "Error codes")
  and severity.

All multi-byte fields on the wire are Intel (little-endian): the slave announces
byte order 0 at CONNECT.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class Resource(IntFlag):
    """Resource bits of CONNECT's RESOURCE and the protection status bytes."""

    NONE = 0x00
    CAL_PAG = 0x01
    DAQ = 0x04
    STIM = 0x08
    PGM = 0x10


class Command(IntEnum):
    """Commands this slave implements.

    Each member's value is the command code; ``min_length`` is the shortest valid
    request in bytes (shorter ones get ERR_CMD_SYNTAX), ``resource`` the resource
    that must be unlocked to use it (ERR_ACCESS_LOCKED otherwise).
    """

    min_length: int
    resource: Resource

    def __new__(cls, code: int, min_length: int, resource: Resource = Resource.NONE) -> Command:
        member = int.__new__(cls, code)
        member._value_ = code
        member.min_length = min_length
        member.resource = resource
        return member

    # standard
    CONNECT = (0xFF, 2)
    DISCONNECT = (0xFE, 1)
    GET_STATUS = (0xFD, 1)
    SYNCH = (0xFC, 1)
    GET_COMM_MODE_INFO = (0xFB, 1)
    GET_ID = (0xFA, 2)
    GET_SEED = (0xF8, 3)
    UNLOCK = (0xF7, 3)
    SET_MTA = (0xF6, 8)
    UPLOAD = (0xF5, 2)
    SHORT_UPLOAD = (0xF4, 8)
    # calibration
    DOWNLOAD = (0xF0, 3, Resource.CAL_PAG)
    DOWNLOAD_NEXT = (0xEF, 3, Resource.CAL_PAG)
    # data acquisition
    SET_DAQ_PTR = (0xE2, 6, Resource.DAQ)
    WRITE_DAQ = (0xE1, 8, Resource.DAQ)
    SET_DAQ_LIST_MODE = (0xE0, 8, Resource.DAQ)
    START_STOP_DAQ_LIST = (0xDE, 4, Resource.DAQ)
    START_STOP_SYNCH = (0xDD, 2, Resource.DAQ)
    GET_DAQ_CLOCK = (0xDC, 1)
    GET_DAQ_PROCESSOR_INFO = (0xDA, 1)
    GET_DAQ_RESOLUTION_INFO = (0xD9, 1)
    GET_DAQ_EVENT_INFO = (0xD7, 4)
    FREE_DAQ = (0xD6, 1, Resource.DAQ)
    ALLOC_DAQ = (0xD5, 4, Resource.DAQ)
    ALLOC_ODT = (0xD4, 5, Resource.DAQ)
    ALLOC_ODT_ENTRY = (0xD3, 6, Resource.DAQ)


class ErrorCode(IntEnum):
    """XCP error codes with their texts and severities."""

    text: str
    severity: str

    def __new__(cls, code: int, text: str, severity: str) -> ErrorCode:
        member = int.__new__(cls, code)
        member._value_ = code
        member.text = text
        member.severity = severity
        return member

    ERR_CMD_SYNCH = (0x00, "Command processor synchronisation", "S0")
    ERR_CMD_BUSY = (0x10, "Command was not executed", "S2")
    ERR_DAQ_ACTIVE = (0x11, "Command rejected because DAQ is running", "S2")
    ERR_PGM_ACTIVE = (0x12, "Command rejected because PGM is running", "S2")
    ERR_CMD_UNKNOWN = (0x20, "Unknown command or not implemented optional command", "S2")
    ERR_CMD_SYNTAX = (0x21, "Command syntax invalid", "S2")
    ERR_OUT_OF_RANGE = (0x22, "Command syntax valid but command parameter(s) out of range", "S2")
    ERR_WRITE_PROTECTED = (0x23, "The memory location is write protected", "S2")
    ERR_ACCESS_DENIED = (0x24, "The memory location is not accessible", "S2")
    ERR_ACCESS_LOCKED = (0x25, "Access denied, Seed & Key is required", "S2")
    ERR_PAGE_NOT_VALID = (0x26, "Selected page not available", "S2")
    ERR_MODE_NOT_VALID = (0x27, "Selected page mode not available", "S2")
    ERR_SEGMENT_NOT_VALID = (0x28, "Selected segment not valid", "S2")
    ERR_SEQUENCE = (0x29, "Sequence error", "S2")
    ERR_DAQ_CONFIG = (0x2A, "DAQ configuration not valid", "S2")
    ERR_MEMORY_OVERFLOW = (0x30, "Memory overflow error", "S2")
    ERR_GENERIC = (0x31, "Generic error", "S2")
    ERR_VERIFY = (0x32, "The slave internal program verify routine detects an error", "S3")
    ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE = (0x33, "Access to the requested resource is temporarily not possible", "S3")


class XcpCommandError(Exception):
    """A command failed; the slave answers with an ERR packet.

    Parameters
    ----------
    code : ErrorCode
        The error code sent to the master.
    detail : str
        Why, for the log (not sent).
    extra : bytes
        Optional bytes after the error code (e.g. the expected count on ERR_SEQUENCE
        during DOWNLOAD_NEXT).
    """

    def __init__(self, code: ErrorCode, detail: str = "", extra: bytes = b"") -> None:
        self.code = code
        self.detail = detail
        self.extra = extra
        super().__init__(f"{code.name}: {detail or code.text}")


# Packet identifiers (first byte of a slave -> master frame).
PID_RES = 0xFF
PID_ERR = 0xFE
PID_EV = 0xFD
PID_SERV = 0xFC
MAX_DAQ_PID = 0xFB  # DAQ packets use PIDs 0x00..0xFB (absolute ODT numbers)

# Session parameters announced at CONNECT (classic CAN).
MAX_CTO = 8
MAX_DTO = 8
PROTOCOL_LAYER_VERSION = 0x01
TRANSPORT_LAYER_VERSION = 0x01
COMM_MODE_BASIC = 0xC0  # b0 Intel byte order, b1-2 granularity BYTE, b6 slave block mode, b7 optional info

# GET_COMM_MODE_INFO: master block mode with MAX_BS frames of MAX_CTO - 2 bytes.
COMM_MODE_OPTIONAL = 0x01  # b0 MASTER_BLOCK_MODE, b1 INTERLEAVED_MODE (not supported)
MAX_BS = 42  # 42 * 6 = 252 bytes per DOWNLOAD block (the length field is one byte)
MIN_ST_100US = 0
QUEUE_SIZE = 0
XCP_DRIVER_VERSION = 0x10

# Session status bits (GET_STATUS).
SESSION_STATUS_DAQ_RUNNING = 0x40

# DAQ processor properties (GET_DAQ_PROCESSOR_INFO) and key byte.
DAQ_PROPERTY_DYNAMIC = 0x01
DAQ_PROPERTY_PRESCALER = 0x02
DAQ_PROPERTY_TIMESTAMP = 0x10
DAQ_KEY_BYTE = 0x00  # absolute ODT numbers, address extension free, default optimisation

# DAQ resolution (GET_DAQ_RESOLUTION_INFO).
GRANULARITY_ODT_ENTRY_SIZE = 1
MAX_ODT_ENTRY_SIZE = MAX_DTO - 1
TIMESTAMP_SIZE_BYTES = 4
TIMESTAMP_UNIT_1US = 0x3
TIMESTAMP_MODE = (TIMESTAMP_UNIT_1US << 4) | TIMESTAMP_SIZE_BYTES  # not fixed: selectable per DAQ list
TIMESTAMP_TICKS = 1
TIMESTAMP_MODULUS = 1 << (8 * TIMESTAMP_SIZE_BYTES)

# SET_DAQ_LIST_MODE mode bits.
DAQ_MODE_ALTERNATING = 0x01
DAQ_MODE_DIRECTION_STIM = 0x02
DAQ_MODE_TIMESTAMP = 0x10
DAQ_MODE_PID_OFF = 0x20

# GET_DAQ_EVENT_INFO.
EVENT_PROPERTY_DAQ = 0x04
EVENT_TIME_UNIT_1MS = 6

# GET_ID identification types.
ID_TYPE_ASCII = 0
ID_TYPE_ASAM_MC2_NAME = 1
