"""benchctl: live stability-margin sweeps on an engine test bench.

Layers (each a module or folder named for its job):

- ``benchctl.plan``        the YAML test plan -> validated, typed model
- ``benchctl.ecu``         the ECU link: pyxcp session, symbols, verified writes, DAQ
- ``benchctl.estimation``  pure numerics: sine estimators, settling, margins
- ``benchctl.recording``   raw MDF4 recording, CSV/MDF4 readers
- ``benchctl.sweep``       the state machine that owns the safe state
- ``benchctl.report``      results.json, Bode plot, tables
- ``benchctl.cli``         the only place that prints and picks exit codes
"""

__version__ = "0.1.0"
