"""Helpers for the benchctl.ecu integration tests against the simulated bench."""

from __future__ import annotations

from collections.abc import Callable

import can

from benchctl.ecu.config import CanTransport, EcuConfig, SymbolDef

# Names in the simulator's A2L (sim/ecu.py).
HW = "sVcAesHw_X_ThrTar"
CH = "sVcAesCh_X_ThrPosnTar"
OSC = "sVcAesCo_Z_Oscr"
PERIOD = "rVcAesCo_t_OscrPerd"
AMPLITUDE = "cVcAesCo_X_OscrAmp"
PERIOD_CAL = "cVcAesCo_t_OscrPerd"
ENABLE = "cVcAesCo_B_OscrEna"
KP = "tVcAesCt_fac_ThrCtrlPCmp"
LOOP_SIGNALS = (HW, CH, OSC, PERIOD)


def table_symbols(bench) -> tuple[SymbolDef, ...]:
    """The simulated ECU's memory map as a plan symbol table (no A2L)."""
    return tuple(
        SymbolDef(s.name, s.address, s.dtype, s.kind, factor=s.factor, offset=s.offset, unit=s.unit,
                  lower=s.lower, upper=s.upper)
        for s in bench.ecu.memory.symbols
    )


def sim_config(bench, channel: str, **options) -> EcuConfig:
    """An EcuConfig for ``bench`` on ``channel`` (virtual), symbols from its memory map."""
    options.setdefault("timeout_s", 1.0)
    options.setdefault("symbols", table_symbols(bench))
    return EcuConfig(transport=CanTransport(interface="virtual", channel=channel), **options)


class FilterBus(can.BusABC):
    """A virtual bus whose frames pass through ``on_send`` / ``on_recv`` (None drops a frame).

    Parameters
    ----------
    channel : str
    on_send, on_recv : callable, optional
        ``message -> message or None``.
    """

    def __init__(self, channel: str, *,
                 on_send: Callable[[can.Message], can.Message | None] | None = None,
                 on_recv: Callable[[can.Message], can.Message | None] | None = None) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self._on_send = on_send
        self._on_recv = on_recv
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        message = self._on_send(msg) if self._on_send else msg
        if message is not None:
            self._inner.send(message, timeout)

    def _recv_internal(self, timeout: float | None):
        message = self._inner.recv(timeout)
        if message is not None and self._on_recv is not None:
            message = self._on_recv(message)
        return message, False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()
