"""The pyxcp DAQ policy benchctl installs: samples into a buffer, frames watched for losses.

pyxcp's transport hands every slave packet to the policy's ``feed(frame_cat, counter,
timestamp, payload)`` on its listener thread: DAQ frames, responses and events. The
policy here passes them on to pyxcp's C++ decoder (which calls ``on_daq_list`` once per
sample) and, on the way, watches for what the timestamps cannot tell:

- the transport's packet counter (XCP on Ethernet's ``CTR``): a gap is a lost packet;
- ODT overload: the overload bit (MSB) of a DAQ packet's PID when the ECU announces
  that indication (the bit is cleared before decoding); the ``EV_DAQ_OVERLOAD`` event
  is seen by :func:`watch_overload_events` on the transport's event path;
- the first sample's raw ECU timestamp (the stream's time-axis anchor).

When neither the counter nor the PID bit is needed (XCP on CAN without the MSB
indication), frames go straight to pyxcp's decoder once the anchor is taken, with no
Python call per frame. The classes are built at call time, so importing benchctl does
not import pyxcp.
"""

from __future__ import annotations

import threading
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from benchctl.ecu import pyxcp_config
from benchctl.ecu.daq import SampleBuffer

#: XCP event code of EV_DAQ_OVERLOAD (an ``FD 06`` packet).
EV_DAQ_OVERLOAD = 0x06
PID_EVENT = 0xFD
PID_OVERLOAD_BIT = 0x80
CTR_MODULUS = 0x1_0000


@dataclass
class FrameWatch:
    """Counts of the DAQ stream's packet-level indications (listener thread writes).

    Attributes
    ----------
    lost_packets : int
        Packets missing in the transport's counter (XCP on Ethernet only).
    overloads : int
        ODT overload indications (EV_DAQ_OVERLOAD events and PIDs with the overload bit).
    """

    lost_packets: int = 0
    overloads: int = 0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._last_ctr: int | None = None

    def counter(self, ctr: int) -> None:
        """One slave packet's counter value."""
        with self._lock:
            if self._last_ctr is None:
                self._last_ctr = int(ctr)
                return
            step = (int(ctr) - self._last_ctr) % CTR_MODULUS
            if 0 < step < CTR_MODULUS // 2:  # a repeated or older (reordered) counter is no loss
                self.lost_packets += step - 1
                self._last_ctr = int(ctr)

    def overload(self) -> None:
        """One overload indication."""
        with self._lock:
            self.overloads += 1

    def snapshot(self) -> tuple[int, int]:
        """``(lost_packets, overloads)`` so far."""
        with self._lock:
            return self.lost_packets, self.overloads


def watch_overload_events(transport: Any, watch: FrameWatch) -> Callable[[], None]:
    """Count ``EV_DAQ_OVERLOAD`` events of ``transport`` in ``watch``; returns the undo.

    pyxcp's transport hands every event packet (``FD ..``) to its ``process_event_packet``;
    it is wrapped on the instance, so that pyxcp's own handling still runs.
    """
    original = transport.process_event_packet

    def process_event_packet(packet: bytes) -> None:
        if len(packet) >= 2 and packet[1] == EV_DAQ_OVERLOAD:
            watch.overload()
        original(packet)

    transport.process_event_packet = process_event_packet

    def undo() -> None:
        if transport.__dict__.get("process_event_packet") is process_event_packet:
            transport.process_event_packet = original

    return undo


def daq_policy_class(base: type) -> type:
    """A subclass of pyxcp's ``DaqOnlinePolicy`` (passed in as ``base``) filling a buffer."""
    categories = pyxcp_config.import_preserving_hooks("pyxcp.transport.base").FrameCategory
    daq_category = categories.DAQ
    slave_categories = {categories.DAQ, categories.RESPONSE, categories.EVENT, categories.SERV}

    class BufferingPolicy(base):  # type: ignore[misc, valid-type]
        """pyxcp DAQ policy: timestamps and values into a :class:`SampleBuffer`.

        Parameters
        ----------
        daq_lists : list of pyxcp DaqList
        buffer : SampleBuffer
        watch : FrameWatch
        check_counter : bool
            The transport's counter counts the slave's packets (XCP on Ethernet).
        """

        def __init__(self, daq_lists: list[Any], buffer: SampleBuffer, watch: FrameWatch,
                     check_counter: bool) -> None:
            super().__init__(daq_lists)  # not logger=: pyxcp then skips reading its config (pid_off)
            self._append = buffer.append
            self.watch = watch
            self.check_counter = check_counter
            self.overload_msb = False  # set from the DAQ processor info after setup
            self.first_frame: Callable[[bytes], None] | None = None

        def feed(self, frame_cat: Any, counter: int, timestamp: int, payload: bytes) -> None:
            if self.check_counter and frame_cat in slave_categories:
                self.watch.counter(counter)
            if frame_cat == daq_category:
                if self.overload_msb and payload and payload[0] & PID_OVERLOAD_BIT:
                    self.watch.overload()
                    payload = bytes((payload[0] & ~PID_OVERLOAD_BIT,)) + bytes(payload[1:])
                if self.first_frame is not None:
                    self.first_frame(payload)
            super().feed(frame_cat, counter, timestamp, payload)

        def read_properties(self) -> None:
            """Take the overload indication from the DAQ processor info (after setup)."""
            properties = self.daq_info.get("processor", {}).get("properties", {})
            self.overload_msb = bool(properties.get("overloadMsb"))

        def stop_watching_frames(self) -> None:
            """The anchor is taken: no more first-frame parsing, and no Python hop if none is needed."""
            self.first_frame = None
            if not (self.check_counter or self.overload_msb):
                self.feed = types.MethodType(base.feed, self)  # type: ignore[method-assign, attr-defined]

        def on_daq_list(self, daq_list: int, ts0: int, ts1: int, values: list[Any]) -> None:
            self._append(ts1, values)

    return BufferingPolicy


def first_frame_reader(policy: Any, stream: Any, byte_order: str) -> Callable[[bytes], None]:
    """A callback that takes the first sample's raw ECU timestamp from its first frame."""
    daq_id_field_size = pyxcp_config.import_preserving_hooks("pyxcp.daq_stim").DAQ_ID_FIELD_SIZE
    id_field = policy.daq_info["processor"]["keyByte"]["identificationField"]
    header_bytes = daq_id_field_size[id_field]
    absolute = id_field == "IDF_ABS_ODT_NUMBER"
    first_pid = policy.first_pids()[0]
    ts_bytes, scale = int(policy.ts_size), float(policy.ts_scale_factor)

    def read(payload: bytes) -> None:
        if len(payload) < header_bytes + ts_bytes or payload[0] != (first_pid if absolute else 0):
            return
        raw = int.from_bytes(payload[header_bytes:header_bytes + ts_bytes], byte_order)  # type: ignore[arg-type]
        stream.anchor(round(raw * scale))
        policy.stop_watching_frames()

    return read
