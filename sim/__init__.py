"""A simulated engine ECU and plant with an XCP-on-CAN slave (never imports benchctl)."""
