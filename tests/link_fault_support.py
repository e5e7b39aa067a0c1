"""A virtual bus for fault injection between pyxcp and the in-process simulator.

:class:`FaultBus` is python-can ``virtual`` with hooks: ``on_send`` / ``on_recv`` may
change or drop (return None) a frame; :meth:`FaultBus.inject` puts a frame in front of
the master's receive queue now or later (a late or stale answer); :meth:`FaultBus.silence`
drops everything both ways for a while (a loose connector); :meth:`FaultBus.hold` keeps
the slave's frames back for a while and then delivers them in order (a slave busy for
that long: its answers come late, in order).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import can

# XCP command codes seen by on_send.
CMD_SHORT_UPLOAD = 0xF4
CMD_SET_MTA = 0xF6
CMD_DOWNLOAD = 0xF0
CMD_SYNCH = 0xFC
CMD_CONNECT = 0xFF
PID_RES = 0xFF


class FaultBus(can.BusABC):
    """A virtual bus whose traffic the test can drop, change, delay and inject.

    Parameters
    ----------
    channel : str
    on_send, on_recv : callable, optional
        ``message -> message or None``; ``on_recv`` also sees the last command code sent.
    """

    def __init__(self, channel: str, *,
                 on_send: Callable[[can.Message], can.Message | None] | None = None,
                 on_recv: Callable[[can.Message, int | None], can.Message | None] | None = None) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self._on_send = on_send
        self._on_recv = on_recv
        self._injected: queue.Queue[can.Message] = queue.Queue()
        self._timers: list[threading.Timer] = []
        self._silent_until = 0.0
        self._hold_until = 0.0
        self._held: list[can.Message] = []
        self.last_command: int | None = None
        self.sent_commands: list[int] = []
        super().__init__(channel=channel)

    def silence(self, duration_s: float) -> None:
        """Drop every frame, both ways, for ``duration_s`` of wall time from now."""
        self._silent_until = time.monotonic() + duration_s

    def hold(self, duration_s: float) -> None:
        """Keep every frame from the slave back for ``duration_s``, then deliver them in order."""
        self._hold_until = time.monotonic() + duration_s

    @property
    def silent(self) -> bool:
        return time.monotonic() < self._silent_until

    def inject(self, message: can.Message, delay_s: float = 0.0) -> None:
        """Deliver ``message`` to the master (after ``delay_s``), ahead of what is on the bus."""
        if delay_s <= 0:
            self._injected.put(message)
            return
        timer = threading.Timer(delay_s, self._injected.put, (message,))
        timer.daemon = True
        self._timers.append(timer)
        timer.start()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.silent:
            return
        message = self._on_send(msg) if self._on_send else msg
        if message is None:
            return
        if message.data:
            self.last_command = message.data[0]
            self.sent_commands.append(message.data[0])
        self._inner.send(message, timeout)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._held and time.monotonic() >= self._hold_until:
                held, self._held = self._held, []
                for message in held:
                    self._injected.put(message)
            try:
                return self._injected.get_nowait(), False
            except queue.Empty:
                pass
            message = self._inner.recv(0.0)  # injected frames first: poll, never block on the bus
            if message is None:
                try:
                    return self._injected.get(timeout=0.001), False
                except queue.Empty:
                    pass
            if message is not None and time.monotonic() < self._hold_until:
                self._held.append(message)
                message = None
            if message is not None and not self.silent:
                if self._on_recv is not None:
                    message = self._on_recv(message, self.last_command)
                if message is not None:
                    return message, False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def shutdown(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._inner.shutdown()
        super().shutdown()


def response(data: bytes, can_id: int = 0x7E1) -> can.Message:
    """A slave -> master frame."""
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
