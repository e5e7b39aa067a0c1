"""The pyxcp application configuration, built in code from :class:`EcuConfig`.

pyxcp would otherwise build its own application: parse ``sys.argv`` and silently load
any ``pyxcp_conf.py`` it finds (working directory, script directory, ``~/.pyxcp/``,
``$PYXCP_CONFIG``). Building it here keeps a bench run reproducible from the plan
alone. Importing pyxcp or pya2l replaces ``sys.excepthook`` (and pyxcp
``sys.displayhook``); :func:`import_preserving_hooks` puts them back.
"""

from __future__ import annotations

import importlib
import logging
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from benchctl.ecu.config import CanTransport, EcuConfig, EthTransport

SeedKeyFunction = Callable[[int, bytes], bytes]

#: Bit pyxcp ORs into a CAN identifier to mark it 29-bit.
CAN_EXTENDED_FLAG = 0x8000_0000

#: Loggers pyxcp's application setup equips with its own (rich) handlers.
_PYXCP_LOGGERS = ("pyxcp", "PyXCP")


def import_preserving_hooks(name: str) -> ModuleType:
    """Import a module and undo what it does to ``sys.excepthook``/``sys.displayhook``.

    pyxcp and pya2l install rich's traceback handler (which prints locals) on import;
    benchctl's CLI wants its own one-line error messages.
    """
    excepthook, displayhook = sys.excepthook, sys.displayhook
    try:
        return importlib.import_module(name)
    finally:
        sys.excepthook, sys.displayhook = excepthook, displayhook


@contextmanager
def _logging_preserved(names: tuple[str, ...] = _PYXCP_LOGGERS) -> Iterator[None]:
    """Restore handlers, level and propagation of ``names`` afterwards.

    pyxcp's application setup adds rich console handlers; benchctl leaves the choice of
    handlers to whoever configures logging (the CLI), so pyxcp's records propagate.
    """
    loggers = [logging.getLogger(n) for n in names]
    saved = [(lg, list(lg.handlers), lg.level, lg.propagate) for lg in loggers]
    try:
        yield
    finally:
        for logger, handlers, level, propagate in saved:
            logger.handlers[:] = handlers
            logger.setLevel(level)
            logger.propagate = propagate


@dataclass(frozen=True)
class PyxcpSettings:
    """The pyxcp settings benchctl chooses, as plain data.

    Attributes
    ----------
    layer : {"CAN", "ETH"}
        pyxcp transport layer name.
    transport_name : {"can", "eth"}
        First argument of ``pyxcp.master.Master``.
    timeout_s : float
        ``Transport.timeout``: response timeout of one command.
    config : dict
        Mapping for ``pyxcp.config.create_application_from_config``.
    """

    layer: str
    transport_name: str
    timeout_s: float
    config: dict[str, Any]


def can_identifier(can_id: int, extended: bool) -> int:
    """A CAN identifier as pyxcp wants it (29-bit ids carry bit 31)."""
    return (can_id | CAN_EXTENDED_FLAG) if extended else can_id


def build_pyxcp_settings(config: EcuConfig, seed_key: SeedKeyFunction | None = None) -> PyxcpSettings:
    """The pyxcp configuration for a plan's ECU link (pure: imports nothing).

    Parameters
    ----------
    config : EcuConfig
    seed_key : callable, optional
        ``key = f(resource, seed)``, installed as ``General.seed_n_key_function``.

    Returns
    -------
    PyxcpSettings

    Notes
    -----
    pyxcp's own error handling (retries, interactive pre-actions) is disabled, so that
    negative responses arrive as plain ``XcpResponseError``/``XcpTimeoutError`` and
    benchctl applies the XCP error matrix itself (:mod:`benchctl.ecu.retry`): SYNCH and
    a repeat after a timeout, a wait and a repeat on ERR_CMD_BUSY, CONNECT retried.
    """
    general: dict[str, Any] = {"disable_error_handling": True, "connect_retries": 0}
    if seed_key is not None:
        general["seed_n_key_function"] = seed_key
    transport = config.transport
    if isinstance(transport, CanTransport):
        can: dict[str, Any] = {
            "interface": transport.interface,
            "channel": transport.channel,
            "bitrate": int(transport.bitrate),
            "fd": bool(transport.fd),
            "can_id_master": can_identifier(transport.can_id_master, transport.extended_id),
            "can_id_slave": can_identifier(transport.can_id_slave, transport.extended_id),
        }
        if transport.fd and transport.data_bitrate is not None:
            can["data_bitrate"] = int(transport.data_bitrate)
        if transport.max_dlc_required:
            can["max_dlc_required"] = True
        if transport.padding_value:
            can["padding_value"] = int(transport.padding_value)
        return PyxcpSettings("CAN", "can", float(config.timeout_s), {"Transport": {"CAN": can}, "General": general})
    if isinstance(transport, EthTransport):
        eth = {"host": transport.host, "port": int(transport.port), "protocol": transport.protocol.upper()}
        return PyxcpSettings("ETH", "eth", float(config.timeout_s), {"Transport": {"Eth": eth}, "General": general})
    raise TypeError(f"unsupported transport {transport!r}")


def create_pyxcp_application(settings: PyxcpSettings) -> Any:
    """Create the pyxcp application from :class:`PyxcpSettings` and make it pyxcp's current one.

    ``set_application`` must happen before any DAQ policy is created: pyxcp's DAQ
    classes look the application up, and would build one from ``sys.argv`` otherwise.
    pyxcp keeps this in a module global: one ECU session per process at a time.

    Returns
    -------
    pyxcp.config.PyXCP
    """
    config_module = import_preserving_hooks("pyxcp.config")
    with _logging_preserved():
        app = config_module.create_application_from_config(settings.config, log_level=logging.WARNING)
    app.transport.layer = settings.layer
    app.transport.timeout = settings.timeout_s
    config_module.set_application(app)
    return app


def release_pyxcp_application(app: Any) -> None:
    """Forget ``app`` as pyxcp's current application (if it still is)."""
    config_module = import_preserving_hooks("pyxcp.config")
    if getattr(config_module, "application", None) is app:
        config_module.reset_application()
