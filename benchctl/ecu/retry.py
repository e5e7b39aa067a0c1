"""XCP error recovery as the ASAM XCP error matrix prescribes, as data and counters.

What benchctl does when a command fails (:data:`RECOVERY_MATRIX`), the link's counters
(:class:`LinkStats`) with their event hook (:class:`LinkMonitor`), and the guard that
keeps a late answer from being taken for another command's (:class:`ResponseGuard`).
:class:`benchctl.ecu.link.XcpLink` applies them; nothing here imports pyxcp.

The matrix (ASAM MCD-1 XCP, part 2, error handling), for the commands benchctl sends:

========================  ==============  ======================================
condition                 pre-action      action
========================  ==============  ======================================
timeout (no answer)       SYNCH           repeat ``ecu.retries`` times (2)
ERR_CMD_BUSY              wait t7         repeat until ``(retries + 1) * timeout``
answer that cannot be     SYNCH           repeat ``ecu.retries`` times
this command's (stale)
any other XCP error       none            report it (one line, named)
========================  ==============  ======================================

A SYNCH is answered ERR_CMD_SYNCH. A slave answers in order, so once that answer is in,
every answer to an earlier command has been received (and dropped): the session is
resynchronised. An ERR_CMD_SYNCH that arrives while another command waits answers an
earlier SYNCH that timed out; :class:`ResponseGuard` drops it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any

_LOG = logging.getLogger(__name__)

#: XCP packet identifiers and error codes the guard looks at.
PID_ERR = 0xFE
ERR_CMD_SYNCH = 0x00

#: Pre-action wait after ERR_CMD_BUSY (the matrix's t7), s.
BUSY_WAIT_S = 0.02


class PreAction(Enum):
    """What is done before a command is repeated."""

    NONE = "none"
    SYNCH = "SYNCH"
    WAIT = "wait t7"


class Repeat(Enum):
    """How often a command is repeated."""

    NEVER = "never"
    RETRIES = "ecu.retries times"
    WHILE_BUSY = "until (retries + 1) x timeout has passed"


@dataclass(frozen=True)
class Recovery:
    """One row of the error matrix."""

    pre_action: PreAction
    repeat: Repeat


#: Failure condition -> recovery (the keys are the conditions :class:`XcpLink` reports).
RECOVERY_MATRIX: dict[str, Recovery] = {
    "timeout": Recovery(PreAction.SYNCH, Repeat.RETRIES),
    "ERR_CMD_BUSY": Recovery(PreAction.WAIT, Repeat.WHILE_BUSY),
    "stale answer": Recovery(PreAction.SYNCH, Repeat.RETRIES),
}

#: Everything not in the matrix (an XCP error such as ERR_ACCESS_DENIED).
NO_RECOVERY = Recovery(PreAction.NONE, Repeat.NEVER)


def recovery_for(condition: str) -> Recovery:
    """The matrix row for ``condition`` (``timeout``, an XCP error name, ``stale answer``)."""
    return RECOVERY_MATRIX.get(condition, NO_RECOVERY)


@dataclass
class LinkStats:
    """What the link survived, counted since the session was created.

    Attributes
    ----------
    timeouts : int
        Commands (SYNCH included) that got no answer within ``timeout_s``.
    repeats : int
        Commands sent again after a timeout, ERR_CMD_BUSY or a stale answer.
    resyncs : int
        SYNCH exchanges that resynchronised the session.
    reconnects : int
        Successful :meth:`EcuSession.reconnect` calls.
    """

    timeouts: int = 0
    repeats: int = 0
    resyncs: int = 0
    reconnects: int = 0

    def to_dict(self) -> dict[str, int]:
        """``{"timeouts": ..., "repeats": ..., "resyncs": ..., "reconnects": ...}``."""
        return asdict(self)


LinkEventHook = Callable[[str], None]


class LinkMonitor:
    """Counts link events and tells a hook about each, one line of text per event.

    Parameters
    ----------
    on_event : callable, optional
        Called with each line (the sweep records it as an event). An exception from it
        is logged and otherwise ignored: bookkeeping never stops a command.
    """

    def __init__(self, on_event: LinkEventHook | None = None) -> None:
        self.stats = LinkStats()
        self.on_event = on_event
        self._lock = threading.Lock()

    def _emit(self, counter: str, text: str) -> None:
        with self._lock:
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        _LOG.info("%s", text)
        hook = self.on_event
        if hook is not None:
            try:
                hook(text)
            except Exception as exc:  # noqa: BLE001 - a failing recorder must not stop the link
                _LOG.warning("link event hook failed (%s): %s", type(exc).__name__, exc)

    def timeout(self, command: str, timeout_s: float) -> None:
        """A command got no answer."""
        self._emit("timeouts", f"link: {command} timed out after {timeout_s:g} s")

    def repeat(self, command: str, attempt: int, why: str) -> None:
        """A command is sent again (``attempt`` counts from 2)."""
        self._emit("repeats", f"link: {command} repeated (attempt {attempt}, after {why})")

    def resync(self, dropped: int) -> None:
        """SYNCH was answered: the session is in step again."""
        late = f", {dropped} late answer(s) dropped" if dropped else ""
        self._emit("resyncs", f"link: resynchronised by SYNCH{late}")

    def reconnect(self, attempts: int, elapsed_s: float, reset: bool) -> None:
        """The session was re-established."""
        what = "ECU reset detected" if reset else "no ECU reset"
        self._emit("reconnects", f"link: reconnected after {attempts} attempt(s), {elapsed_s:.2f} s ({what})")


class ResponseGuard:
    """Filters what pyxcp's transport hands to a waiting command.

    Installed on a transport by replacing its ``get`` (pyxcp's ``request`` calls
    ``self.get()``). While a SYNCH waits, every answer that is not ERR_CMD_SYNCH is a
    late answer to an earlier command and is dropped. While any other command waits,
    an ERR_CMD_SYNCH answers an earlier SYNCH that timed out, and is dropped.

    Parameters
    ----------
    transport : pyxcp transport
    """

    def __init__(self, transport: Any) -> None:
        self._transport = transport
        self._get = transport.get
        self.dropped = 0
        transport.get = self.get

    @staticmethod
    def is_synch_answer(pdu: bytes) -> bool:
        """``FE 00``: ERR_CMD_SYNCH, the answer to SYNCH."""
        return len(pdu) >= 2 and pdu[0] == PID_ERR and pdu[1] == ERR_CMD_SYNCH

    def get(self) -> bytes:
        """The next answer for the waiting command (pyxcp's ``get``, filtered)."""
        while True:
            pdu = bytes(self._get())
            command = self._transport.last_command_sent
            waiting_synch = getattr(command, "name", None) == "SYNCH"
            if waiting_synch == self.is_synch_answer(pdu):
                return pdu
            self.dropped += 1
            _LOG.info("dropped a late XCP answer %s while %s waited", pdu[:8].hex(" "),
                      getattr(command, "name", "?"))

    def drain(self) -> int:
        """Drop every answer queued now (none can be for a command not yet sent)."""
        queue = self._transport.resQueue
        with self._transport.resQueue_condition:
            count = len(queue)
            queue.clear()
        self.dropped += count
        return count
