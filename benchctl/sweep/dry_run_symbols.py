"""The simulated ECU's symbols for a dry run, straight from its memory map.

The simulator writes its A2L from the same memory map (``sim.a2l``; that the two agree
symbol for symbol is tested by ``tests/test_sim_a2l.py``), so the dry run need not
parse it back: importing pya2ldb and the first ``import_a2l`` took about 3 s of a
dry run's start-up (profiled), a tenth of the whole static-waves-2 dry run on CAN FD.
The A2L is still written to the output directory for the user's tools.
"""

from __future__ import annotations

from typing import Any

from benchctl.ecu.config import SymbolDef
from benchctl.ecu.symbols import EventInfo, SymbolTable, symbol_from_def


def simulator_symbols(ecu: Any) -> SymbolTable:
    """A :class:`SymbolTable` of a ``sim.ecu.SimulatedEcu``: every symbol and event channel.

    Parameters
    ----------
    ecu : sim.ecu.SimulatedEcu
        The ECU (``memory.symbols``, ``events``).
    """
    symbols = [
        symbol_from_def(SymbolDef(s.name, s.address, s.dtype, s.kind, factor=s.factor, offset=s.offset,
                                  unit=s.unit, lower=s.lower, upper=s.upper))
        for s in ecu.memory.symbols
    ]
    events = [EventInfo(e.channel, e.name, e.period_s) for e in ecu.events]
    return SymbolTable(symbols, events)
