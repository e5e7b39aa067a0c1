"""What the XCP slave needs of the ECU (structural types) and how it is configured."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from sim import seedkey
from sim.xcp.daq import DaqLimits


class EcuMemoryLike(Protocol):
    """What the slave needs of :class:`sim.memory.EcuMemory`."""

    def read(self, address: int, length: int) -> bytes: ...

    def write(self, address: int, data: bytes) -> None: ...


class EcuEventLike(Protocol):
    """What the slave needs of :class:`sim.ecu.EcuEvent`."""

    @property
    def channel(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def period_s(self) -> float: ...


class EcuLike(Protocol):
    """What the slave needs of :class:`sim.ecu.SimulatedEcu`."""

    @property
    def memory(self) -> EcuMemoryLike: ...
    @property
    def events(self) -> tuple[EcuEventLike, ...]: ...
    @property
    def timestamp_us(self) -> int: ...


@dataclass(frozen=True)
class SlaveOptions:
    """Behaviour of one slave.

    Attributes
    ----------
    seed_key_required : bool
        Lock CAL/PAG and DAQ at CONNECT until unlocked by seed & key.
    identification : str
        GET_ID type 0 (ASCII identification).
    a2l_name : str
        GET_ID type 1 (ASAM-MC2 file name without path and extension).
    key_function : callable (resource, seed) -> key
        The key the slave expects.
    rng_seed : int or None
        Seeds the generator of GET_SEED seeds (None: fresh randomness).
    clock_offset_us : int
        Added to ``ecu.timestamp_us`` for DAQ timestamps and GET_DAQ_CLOCK (test hook:
        start the 4-byte clock just before its wrap).
    daq_limits : DaqLimits
        DAQ memory capacity.
    """

    seed_key_required: bool = False
    identification: str = "benchctl simulated ECU"
    a2l_name: str = "benchctl_sim"
    key_function: Callable[[int, bytes], bytes] = seedkey.compute_key
    rng_seed: int | None = None
    clock_offset_us: int = 0
    daq_limits: DaqLimits = field(default_factory=DaqLimits)
