"""An XCP 1.x slave (classic CAN framing) for the simulated ECU.

* :mod:`sim.xcp.constants` - command codes, error codes and texts, resource bits (data);
* :mod:`sim.xcp.daq` - dynamic DAQ lists, ODTs, sampling into DTO frames;
* :mod:`sim.xcp.slave` - the command processor (one request in, zero or more frames out);
* :mod:`sim.xcp.can_transport` - XCP on CAN framing on any python-can bus.

The slave never touches threads: its owner (:class:`sim.bench.SimulatedBench`) calls
:meth:`~sim.xcp.slave.XcpSlave.handle` and :meth:`~sim.xcp.slave.XcpSlave.sample`
from the one thread that also steps the ECU.
"""

from sim.xcp.constants import Command, ErrorCode, Resource, XcpCommandError
from sim.xcp.options import SlaveOptions
from sim.xcp.slave import XcpSlave

__all__ = ["Command", "ErrorCode", "Resource", "SlaveOptions", "XcpCommandError", "XcpSlave"]
