"""The ECU link: XCP session, symbols, verified calibration writes, DAQ streams."""
