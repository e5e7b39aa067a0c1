"""XCP errors as benchctl reports them: pyxcp's and python-can's exceptions, translated.

:func:`translate_errors` turns what pyxcp and python-can raise for one command into
benchctl's errors (:mod:`benchctl.errors`), naming the command; the XCP error codes get
a text for a bench user (:data:`XCP_ERROR_TEXTS`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can

from benchctl.ecu import pyxcp_config
from benchctl.errors import BenchError, EcuError, EcuResponseError, EcuTimeoutError, XcpErrorResponse

#: XCP error names -> what they mean for a bench user.
XCP_ERROR_TEXTS = {
    "ERR_CMD_BUSY": "the ECU is busy",
    "ERR_DAQ_ACTIVE": "rejected because DAQ is running",
    "ERR_CMD_UNKNOWN": "the ECU does not implement this command",
    "ERR_CMD_SYNTAX": "malformed command",
    "ERR_OUT_OF_RANGE": "address or parameter out of range",
    "ERR_WRITE_PROTECTED": "the memory is write-protected",
    "ERR_ACCESS_DENIED": "access denied (read-only or unmapped memory)",
    "ERR_ACCESS_LOCKED": "resource locked: seed & key required",
    "ERR_PAGE_NOT_VALID": "calibration page not valid",
    "ERR_SEQUENCE": "command out of sequence",
    "ERR_MEMORY_OVERFLOW": "the ECU ran out of memory (too many DAQ entries?)",
    "ERR_GENERIC": "generic ECU error",
}


def xcp_types() -> Any:
    """``pyxcp.types`` (imported lazily, hooks preserved)."""
    return pyxcp_config.import_preserving_hooks("pyxcp.types")


@contextmanager
def translate_errors(
    command: str, timeout_s: float, rejected: type[XcpErrorResponse] = XcpErrorResponse
) -> Iterator[None]:
    """Turn pyxcp's and python-can's exceptions of ``command`` into benchctl errors.

    Parameters
    ----------
    command : str
        Named in the message.
    timeout_s : float
        Named in a timeout's message.
    rejected : type
        Raised for an XCP error packet (with its name, e.g. ``ERR_ACCESS_LOCKED``).
    """
    types = xcp_types()
    try:
        yield
    except types.XcpResponseError as exc:
        name = str(exc.get_error_code())
        text = XCP_ERROR_TEXTS.get(name, "")
        message = f"{command}: ECU answered {name}" + (f" ({text})" if text else "")
        raise rejected(message, command=command, error_name=name) from exc
    except types.XcpTimeoutError as exc:
        raise EcuTimeoutError(f"{command}: no answer from the ECU within {timeout_s:g} s") from exc
    except can.CanError as exc:
        raise EcuError(f"{command}: CAN error: {exc}") from exc
    except BenchError:
        raise
    except Exception as exc:  # pyxcp's parsers fail with assorted types on a bad answer
        raise EcuResponseError(
            f"{command}: malformed answer from the ECU ({type(exc).__name__}: {exc})"
        ) from exc
