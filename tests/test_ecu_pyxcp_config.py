"""Building pyxcp's configuration in code from EcuConfig."""

from __future__ import annotations

import logging
import sys

import pytest

from benchctl.ecu.config import CanTransport, EcuConfig, EthTransport
from benchctl.ecu.pyxcp_config import (
    build_pyxcp_settings,
    can_identifier,
    create_pyxcp_application,
    import_preserving_hooks,
    release_pyxcp_application,
)


def key(resource: int, seed: bytes) -> bytes:
    return seed


@pytest.mark.parametrize(
    ("transport", "layer", "expected"),
    [
        (CanTransport("virtual", "bench", can_id_master=0x7E0, can_id_slave=0x7E1), "CAN",
         {"interface": "virtual", "channel": "bench", "can_id_master": 0x7E0, "can_id_slave": 0x7E1,
          "bitrate": 500_000, "fd": False}),
        (CanTransport("vector", "0", bitrate=1_000_000, can_id_master=0x18DA00F1, can_id_slave=0x18DAF100,
                      extended_id=True), "CAN",
         {"interface": "vector", "channel": "0", "can_id_master": 0x98DA00F1, "can_id_slave": 0x98DAF100,
          "bitrate": 1_000_000, "fd": False}),
        (CanTransport("pcan", "PCAN_USBBUS1", fd=True, data_bitrate=2_000_000), "CAN",
         {"interface": "pcan", "channel": "PCAN_USBBUS1", "can_id_master": 0x7E0, "can_id_slave": 0x7E1,
          "bitrate": 500_000, "fd": True, "data_bitrate": 2_000_000}),
        (CanTransport("vector", "0", fd=True, data_bitrate=4_000_000, max_dlc_required=True, padding_value=0xAA),
         "CAN",
         {"interface": "vector", "channel": "0", "can_id_master": 0x7E0, "can_id_slave": 0x7E1,
          "bitrate": 500_000, "fd": True, "data_bitrate": 4_000_000, "max_dlc_required": True,
          "padding_value": 0xAA}),
        (EthTransport("udp", "192.168.0.10", 5555), "ETH", {"host": "192.168.0.10", "port": 5555, "protocol": "UDP"}),
        (EthTransport("tcp", "ecu.local", 5556), "ETH", {"host": "ecu.local", "port": 5556, "protocol": "TCP"}),
    ],
)
def test_settings_per_transport(transport, layer, expected):
    settings = build_pyxcp_settings(EcuConfig(transport=transport, timeout_s=0.7), key)
    assert (settings.layer, settings.transport_name, settings.timeout_s) == (layer, layer.lower(), 0.7)
    section = settings.config["Transport"]["CAN" if layer == "CAN" else "Eth"]
    assert section == expected
    assert settings.config["General"] == {"disable_error_handling": True, "connect_retries": 0,
                                          "seed_n_key_function": key}


@pytest.mark.parametrize(("can_id", "extended", "expected"), [(0x7E0, False, 0x7E0), (0x7E0, True, 0x800007E0)])
def test_can_identifier(can_id, extended, expected):
    assert can_identifier(can_id, extended) == expected


def test_application_gets_our_settings_and_leaves_hooks_and_logging_alone():
    hooks = (sys.excepthook, sys.displayhook)
    pyxcp_logger = logging.getLogger("pyxcp")
    before = (list(pyxcp_logger.handlers), pyxcp_logger.level, pyxcp_logger.propagate)
    config = EcuConfig(transport=CanTransport("virtual", "cfg-test", can_id_master=0x600, can_id_slave=0x601),
                       timeout_s=0.25)
    app = create_pyxcp_application(build_pyxcp_settings(config, key))
    try:
        pyxcp_config = import_preserving_hooks("pyxcp.config")
        assert pyxcp_config.get_application() is app  # set before any DAQ policy is made
        assert app.transport.layer == "CAN" and app.transport.timeout == 0.25
        assert (app.transport.can.can_id_master, app.transport.can.can_id_slave) == (0x600, 0x601)
        assert app.general.disable_error_handling is True
        assert app.general.seed_n_key_function is key
        assert (sys.excepthook, sys.displayhook) == hooks
        assert (list(pyxcp_logger.handlers), pyxcp_logger.level, pyxcp_logger.propagate) == before
    finally:
        release_pyxcp_application(app)
    assert pyxcp_config.application is None
