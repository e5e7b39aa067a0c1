"""load_plan: valid plans become typed Plans; each mistake is reported with line, key, message."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchctl.ecu.config import CanTransport, EthTransport
from benchctl.errors import EXIT_BAD_INPUT, PlanError
from benchctl.plan import PlanErrors, SimSectionError, load_plan
from benchctl.plan.model import AmplitudeRange, AutoBand, RefineConfig, ResponseLimit
from plan_fixtures import BASE_PLAN, SIM_ONLY_PLAN, edit, line_of, write


def _no_sim_check(mapping):  # the sim: section is not what these tests are about
    return None


def _problems(tmp_path: Path, text: str, **kwargs) -> PlanErrors:
    path = write(tmp_path, text)
    with pytest.raises(PlanErrors) as info:
        load_plan(path, **kwargs)
    return info.value


def test_base_plan_is_valid_and_typed(tmp_path):
    plan = load_plan(write(tmp_path, BASE_PLAN))
    assert plan.name == "test-plan"
    assert plan.source == (tmp_path / "plan.yaml").resolve()
    assert isinstance(plan.ecu.transport, CanTransport)
    assert plan.ecu.transport.can_id_master == 0x7E0 and plan.ecu.timeout_s == 0.5
    assert plan.ecu.limits == {"P": (0.0, 2.2)}
    assert [s.name for s in plan.ecu.symbols][:2] == ["P", "D"]
    assert plan.signals.recorded() == ("Hw", "Ch", "PerNow", "Angle")
    assert plan.setup == {"Sel": 1.0}
    assert [t.name for t in plan.tunings] == ["low", "high"]
    assert [(p.period_s, p.amplitude) for p in plan.frequencies.points] == [(2.0, 1.0), (0.5, 1.0)]
    assert plan.frequencies.points[1].omega_rad_s == pytest.approx(4 * math.pi)
    assert plan.settle.mode == "adaptive" and plan.settle.max_periods == 60
    assert plan.stop.watchdogs[0].lower == 5 and plan.stop.watchdogs[0].upper == 60
    assert plan.output.directory == Path("out/test")
    assert plan.calibrations_written() == ["Sel", "P", "D", "Per", "Amp", "Ena"]
    assert not plan.dry_run_only


# (id, old text, new text, key path, message fragment, text on the expected line)
BROKEN = [
    ("type-number", "timeout_s: 0.5", "timeout_s: fast", "ecu.timeout_s", "expected a number, got the string 'fast'", "timeout_s"),
    ("type-bool", "timeout_s: 0.5", "timeout_s: true", "ecu.timeout_s", "expected a number, got true", "timeout_s"),
    ("type-nan", "timeout_s: 0.5", "timeout_s: .nan", "ecu.timeout_s", "finite", "timeout_s"),
    ("timeout-zero", "timeout_s: 0.5", "timeout_s: 0", "ecu.timeout_s", "must be > 0, got 0", "timeout_s"),
    ("retries-negative", "connect_retries: 1", "connect_retries: -1", "ecu.connect_retries", "must be >= 0", "connect_retries"),
    ("retries-fraction", "connect_retries: 1", "connect_retries: 1.5", "ecu.connect_retries", "expected an integer", "connect_retries"),
    ("missing-required", "  hw: Hw\n", "", "signals", "missing required key 'hw'", "signals:"),
    ("missing-root", "name: test-plan\n", "", "", "missing required key 'name'", "description:"),
    ("unknown-key", "  timeout_s: 0.5", "  timeout: 0.5", "ecu.timeout", "unknown key (did you mean 'timeout_s'?)", "timeout:"),
    ("unknown-root", "output:", "outptu:", "outptu", "did you mean 'output'?", "outptu"),
    ("unknown-no-match", "  event: 10ms", "  event: 10ms\n  zzz: 1", "signals.zzz", "expected one of: hw, ch", "zzz"),
    ("wrong-nesting", "  event: 10ms", "event: 10ms", "signals", "missing required key 'event'", "signals:"),
    ("section-not-mapping", "oscillator:\n  period: Per\n  amplitude: Amp\n  enable: Ena", "oscillator: [Per, Amp]", "oscillator", "expected a mapping", "oscillator:"),
    ("period-zero", "[2, 0.5]", "[2, 0]", "frequencies.periods_s[1]", "must be > 0, got 0", "periods_s"),
    ("period-string", "[2, 0.5]", "[2, fast]", "frequencies.periods_s[1]", "expected a number", "periods_s"),
    ("period-duplicate", "[2, 0.5]", "[2, 0.5, 2]", "frequencies.periods_s[2]", "already periods_s[0]", "periods_s"),
    ("periods-empty", "[2, 0.5]", "[]", "frequencies.periods_s", "must not be empty", "periods_s"),
    ("periods-scalar", "[2, 0.5]", "2", "frequencies.periods_s", "write [2]", "periods_s"),
    ("periods-and-omega", "  amplitude: 1.0", "  amplitude: 1.0\n  omega_rad_s: [1]", "frequencies", "not both", "frequencies:"),
    ("no-periods", "  periods_s: [2, 0.5]\n", "", "frequencies", "'periods_s' (or 'omega_rad_s')", "frequencies:"),
    ("auto-and-periods", "  amplitude: 1.0", "  amplitude: 1.0\n  auto: {band_rad_s: [1, 30]}", "frequencies", "give periods_s or auto, not both", "frequencies:"),
    ("auto-no-band", "periods_s: [2, 0.5]", "auto: {coarse_octaves: 1}", "frequencies.auto", "missing required key 'band_rad_s'", "auto:"),
    ("auto-band-length", "periods_s: [2, 0.5]", "auto: {band_rad_s: [1, 5, 30]}", "frequencies.auto.band_rad_s", "needs two values", "auto:"),
    ("auto-band-narrow", "periods_s: [2, 0.5]", "auto: {band_rad_s: [10, 12]}", "frequencies.auto.band_rad_s", "narrower than half an octave", "auto:"),
    ("auto-band-infeasible", "periods_s: [2, 0.5]", "auto: {band_periods_s: [30, 1]}", "frequencies.auto.band_periods_s", "raise max_time_s", "auto:"),
    ("auto-period-under-symbol", "periods_s: [2, 0.5]", "auto: {band_rad_s: [1, 1000]}", "frequencies.auto.band_rad_s", "for Per is outside", "auto:"),
    ("auto-amplitudes", "periods_s: [2, 0.5]\n  amplitude: 1.0", "auto: {band_rad_s: [1, 30]}\n  amplitudes: [1, 1]", "frequencies.amplitudes", "with auto give amplitude", "amplitudes:"),
    ("auto-no-refine", "periods_s: [2, 0.5]", "auto: {band_rad_s: [1, 30]}\n  refine: false", "frequencies.refine", "auto always refines", "refine:"),
    ("refine-key", "  amplitude: 1.0", "  amplitude: 1.0\n  refine: {max_gap_octave: 1}", "frequencies.refine.max_gap_octave", "did you mean 'max_gap_octaves'?", "refine:"),
    ("refine-bracket", "  amplitude: 1.0", "  amplitude: 1.0\n  refine: {max_bracket_octaves: 0}", "frequencies.refine.max_bracket_octaves", "must be > 0", "refine:"),
    ("amplitude-range-order", "amplitude: 1.0", "amplitude: {min: 2, max: 1}\n  response: {signal: hw, max: 3}", "frequencies.amplitude.max", "must be >= min (2)", "amplitude: {"),
    ("amplitude-range-start", "amplitude: 1.0", "amplitude: {min: 0.5, max: 1, start: 2}\n  response: {signal: hw, max: 3}", "frequencies.amplitude.start", "must lie in [min, max]", "amplitude: {"),
    ("amplitude-range-over-symbol", "amplitude: 1.0", "amplitude: {min: 0.5, max: 12}\n  response: {signal: hw, max: 3}", "frequencies.amplitude.max", "12 for Amp is outside the bounds of its symbol", "amplitude: {"),
    ("amplitude-range-no-response", "amplitude: 1.0", "amplitude: {min: 0.5, max: 2}", "frequencies.amplitude", "needs frequencies.response", "amplitude: {"),
    ("response-no-range", "  amplitude: 1.0", "  amplitude: 1.0\n  response: {signal: hw, max: 3}", "frequencies.response", "needs an amplitude range", "response:"),
    ("response-signal", "amplitude: 1.0", "amplitude: {min: 0.5, max: 2}\n  response: {signal: Angel, max: 3}", "frequencies.response.signal", "(did you mean 'Angle'?)", "response:"),
    ("response-min-max", "amplitude: 1.0", "amplitude: {min: 0.5, max: 2}\n  response: {signal: hw, max: 3, min: 4}", "frequencies.response.min", "must be < max (3)", "response:"),
    ("response-no-max", "amplitude: 1.0", "amplitude: {min: 0.5, max: 2}\n  response: {signal: ch}", "frequencies.response", "missing required key 'max'", "response:"),
    ("omega-negative", "periods_s: [2, 0.5]", "omega_rad_s: [3, -1]", "frequencies.omega_rad_s[1]", "must be > 0", "omega_rad_s"),
    ("amplitude-negative", "amplitude: 1.0", "amplitudes: [1, -1]", "frequencies.amplitudes[1]", "must be >= 0", "amplitudes"),
    ("amplitudes-length", "amplitude: 1.0", "amplitudes: [1, 1, 1]", "frequencies.amplitudes", "3 values for 2 frequencies", "amplitudes"),
    ("amplitude-both", "amplitude: 1.0", "amplitude: 1.0\n  amplitudes: [1, 1]", "frequencies", "not both", "frequencies:"),
    ("amplitude-none", "  amplitude: 1.0\n", "", "frequencies", "missing required key 'amplitude'", "frequencies:"),
    ("estimator", "  amplitude: 1.0", "  amplitude: 1.0\n  estimator: thesys", "frequencies.estimator", "did you mean 'thesis'?", "estimator"),
    ("settle-mode", "mode: adaptive", "mode: adaptiv", "frequencies.settle.mode", "did you mean 'adaptive'?", "mode:"),
    ("settle-min-max", "min_periods: 5", "min_periods: 5\n    max_periods: 4", "frequencies.settle.max_periods", "must be >= min_periods (5)", "max_periods"),
    ("settle-infeasible", "[2, 0.5]", "[20, 0.5]", "frequencies.periods_s[0]", "can never finish", "periods_s"),
    ("settle-timeout", "min_periods: 5", "min_periods: 5\n    period_timeout_s: -1", "frequencies.settle.period_timeout_s", "must be > 0", "period_timeout_s"),
    ("daq-timeout", "min_phase_margin_deg: 30", "min_phase_margin_deg: 30\n  daq_timeout_s: 0", "stop.daq_timeout_s", "must be > 0", "daq_timeout_s"),
    ("growth-factor", "min_phase_margin_deg: 30", "min_phase_margin_deg: 30\n  growth_factor: 1", "stop.growth_factor", "must be > 1", "growth_factor"),
    ("watchdog-min-max", "min: 5, max: 60", "min: 60, max: 5", "stop.watchdogs[0].max", "must be >= min (60)", "signal: Angle"),
    ("watchdog-no-bound", "{signal: Angle, min: 5, max: 60}", "{signal: Angle}", "stop.watchdogs[0]", "needs min:, max: or both", "signal: Angle"),
    ("watchdog-unrecorded", "{signal: Angle,", "{signal: Angel,", "stop.watchdogs[0].signal", "not recorded: add it to signals.extra (did you mean 'Angle'?)", "signal: Angel"),
    ("threshold-missing", "  min_phase_margin_deg: 30\n", "", "stop", "missing required key 'min_phase_margin_deg'", "stop:"),
    ("threshold-negative", "min_gain_margin_db: 1.0", "min_gain_margin_db: -1", "stop.min_gain_margin_db", "must be >= 0", "min_gain_margin_db"),
    ("phase-too-big", "min_phase_margin_deg: 30", "min_phase_margin_deg: 180", "stop.min_phase_margin_deg", "must be < 180", "min_phase_margin_deg"),
    ("stop-missing", "stop:\n  min_gain_margin_db: 1.0\n  min_phase_margin_deg: 30\n  watchdogs:\n    - {signal: Angle, min: 5, max: 60}\n", "", "", "missing required key 'stop'", "name:"),
    ("can-id-11bit", "can_id_master: 0x7E0", "can_id_master: 0x800", "ecu.transport.can_id_master", "outside the 11-bit", "transport:"),
    ("can-id-29bit", "can_id_master: 0x7E0", "can_id_master: 0x20000000, extended_id: true", "ecu.transport.can_id_master", "outside the 29-bit range", "transport:"),
    ("can-id-flag", "can_id_master: 0x7E0", "can_id_master: 0x80000123, extended_id: true", "ecu.transport.can_id_master", "29-bit flag", "transport:"),
    ("can-id-same", "can_id_slave: 0x7E1", "can_id_slave: 0x7E0", "ecu.transport.can_id_slave", "must differ from can_id_master", "transport:"),
    ("bitrate", "channel: test,", "channel: test, bitrate: 0,", "ecu.transport.bitrate", "must be > 0", "transport:"),
    ("data-bitrate", "channel: test,", "channel: test, fd: true, bitrate: 500000, data_bitrate: 250000,", "ecu.transport.data_bitrate", "must be >= bitrate", "transport:"),
    ("fd-not-bool", "channel: test,", "channel: test, fd: 2,", "ecu.transport.fd", "expected true or false", "transport:"),
    ("padding-value", "channel: test,", "channel: test, fd: true, padding_value: 256,", "ecu.transport.padding_value", "must be <= 255", "transport:"),
    ("max-dlc-required-not-bool", "channel: test,", "channel: test, max_dlc_required: yes please,", "ecu.transport.max_dlc_required", "expected true or false", "transport:"),
    ("transport-type", "type: can,", "type: cann,", "ecu.transport.type", "did you mean 'can'?", "transport:"),
    ("transport-eth-key", "{type: can, interface: virtual, channel: test, can_id_master: 0x7E0, can_id_slave: 0x7E1}", "{type: eth, protocol: tcp, host: h, bitrate: 5}", "ecu.transport.bitrate", "unknown key", "transport:"),
    ("eth-port", "{type: can, interface: virtual, channel: test, can_id_master: 0x7E0, can_id_slave: 0x7E1}", "{type: eth, protocol: tcp, host: h, port: 70000}", "ecu.transport.port", "must be <= 65535", "transport:"),
    ("seed-hex", "connect_retries: 1", "connect_retries: 1\n  seed_key: '00112233AABBCCDD'", "ecu.seed_key", "looks like a literal key", "seed_key"),
    ("seed-int", "connect_retries: 1", "connect_retries: 1\n  seed_key: 0x1234ABCD", "ecu.seed_key", "looks like a literal key", "seed_key"),
    ("seed-password", "connect_retries: 1", "connect_retries: 1\n  seed_key: hunter2", "ecu.seed_key", "never a key or password", "seed_key"),
    ("seed-library", "connect_retries: 1", "connect_retries: 1\n  seed_key: keys/seed.dll", "ecu.seed_key", "library not found", "seed_key"),
    ("a2l-missing", "connect_retries: 1", "connect_retries: 1\n  a2l: nowhere.a2l", "ecu.a2l", "file not found", "a2l:"),
    ("a2l-sim-no-sim", "connect_retries: 1", "connect_retries: 1\n  a2l: sim", "ecu.a2l", "needs a sim: section", "a2l:"),
    ("no-names-source", "  symbols:\n", "  symbolz:\n", "ecu", "needs a2l: (an A2L file) or symbols:", "ecu:"),
    ("dtype", "dtype: F32, kind: calibration, lower: 0, upper: 5", "dtype: F33, kind: calibration, lower: 0, upper: 5", "ecu.symbols[0].dtype", "did you mean 'F32'?", "name: P,"),
    ("kind", "{name: D, address: 0x1004, dtype: F32, kind: calibration}", "{name: D, address: 0x1004, dtype: F32, kind: calib}", "ecu.symbols[1].kind", "did you mean 'calibration'?", "name: D,"),
    ("address-negative", "address: 0x1004", "address: -4", "ecu.symbols[1].address", "must be >= 0", "name: D,"),
    ("address-string", "address: 0x1004", "address: here", "ecu.symbols[1].address", "expected an integer", "name: D,"),
    ("symbol-duplicate", "{name: D,", "{name: P,", "ecu.symbols[1].name", "already defined in symbols[0]", "address: 0x1004"),
    ("symbol-overlap", "address: 0x1004", "address: 0x1002", "ecu.symbols[1].address", "overlaps 'P'", "name: D,"),
    ("symbol-factor", "factor: 0.01", "factor: 0", "ecu.symbols[9].factor", "must not be 0", "name: Angle"),
    ("symbol-bounds", "lower: 0, upper: 5}", "lower: 6, upper: 5}", "ecu.symbols[0].upper", "must be >= lower", "name: P,"),
    ("symbol-name", "{name: D,", "{name: 'D x',", "ecu.symbols[1].name", "not a valid ECU object name", "address: 0x1004"),
    ("limits-order", "P: [0.0, 2.2]", "P: [2.2, 0.0]", "ecu.limits.P", "above upper", "P: [2.2"),
    ("limits-shape", "P: [0.0, 2.2]", "P: [0.0]", "ecu.limits.P", "expected [lower, upper]", "P: [0.0]"),
    ("limits-typo", "P: [0.0, 2.2]", "PP: [0.0, 2.2]", "ecu.limits.PP", "protects nothing (did you mean 'P'?)", "PP:"),
    ("tuning-over-limit", "{P: 1.0, D: 0}", "{P: 2.5, D: 0}", "tunings[1].calibration.P", "outside the plan's limits (ecu.limits.P) [0, 2.2]", "P: 2.5"),
    ("amplitude-over-symbol", "amplitude: 1.0", "amplitude: 11", "frequencies.amplitude", "outside the bounds of its symbol", "amplitude: 11"),
    ("period-under-symbol", "[2, 0.5]", "[2, 0.005]", "frequencies.periods_s[1]", "0.005 for Per is outside", "periods_s"),
    ("tuning-writes-oscillator", "{P: 0.2, D: 0}", "{P: 0.2, D: 0, Per: 1}", "tunings[0].calibration.Per", "oscillator's period calibration", "Per: 1}"),
    ("setup-writes-oscillator", "  Sel: 1", "  Sel: 1\n  Amp: 2", "setup.Amp", "oscillator's amplitude", "Amp: 2"),
    ("setup-and-tuning", "  Sel: 1", "  Sel: 1\n  D: 0", "tunings[0].calibration.D", "also in setup (line", "calibration: {P: 0.2"),
    ("tunings-differ", "{P: 1.0, D: 0}", "{P: 1.0}", "tunings[1].calibration", "does not set 'D'", "{P: 1.0}"),
    ("tunings-extra", "{P: 1.0, D: 0}", "{P: 1.0, D: 0, Sel: 0}", "tunings[1].calibration.Sel", "is not set by tunings[0]", "Sel: 0}"),
    ("tuning-name-dup", "  - name: high", "  - name: low", "tunings[1].name", "already used by tunings[0]", "name: low", 2),
    ("tuning-name-number", "  - name: high", "  - name: 2.0", "tunings[1].name", 'quote it: "2.0"', "name: 2.0"),
    ("tuning-value", "{P: 1.0, D: 0}", "{P: high, D: 0}", "tunings[1].calibration.P", "expected a number", "P: high"),
    ("tuning-no-calibration", "    calibration: {P: 1.0, D: 0}\n", "", "tunings[1]", "missing required key 'calibration'", "name: high"),
    ("tunings-empty", "tunings:\n  - name: low\n    calibration: {P: 0.2, D: 0}\n  - name: high\n    calibration: {P: 1.0, D: 0}\n", "tunings: []\n", "tunings", "at least one tuning", "tunings:"),
    ("tuning-not-mapping", "  - name: high\n    calibration: {P: 1.0, D: 0}\n", "  - high\n", "tunings[1]", "expected a mapping", "- high"),
    ("signal-not-symbol", "  hw: Hw", "  hw: Hww", "signals.hw", "not in ecu.symbols (and there is no A2L) (did you mean 'Hw'?)", "hw: Hww"),
    ("signal-duplicate", "  ch: Ch", "  ch: Hw", "signals.ch", "already recorded as signals.hw", "ch: Hw"),
    ("extra-scalar", "extra: [Angle]", "extra: Angle", "signals.extra", "write [Angle]", "extra"),
    ("event-range", "event: 10ms", "event: -1", "signals.event", "0..65535", "event"),
    ("write-measurement", "  Sel: 1", "  Sel: 1\n  Hw: 3", "setup.Hw", "is a measurement in ecu.symbols", "Hw: 3"),
    ("oscillator-same", "  amplitude: Amp", "  amplitude: Per", "oscillator.amplitude", "must differ from oscillator.period", "amplitude: Per"),
    ("name-unsafe", "name: test-plan", "name: ../evil", "name", "cannot name output files", "name:"),
    ("description-list", "description: a plan for the tests", "description: [a]", "description", "expected text", "description"),
    ("output-dir", "dir: out/test", "dir: 3", "output.dir", 'quote it: "3"', "dir:"),
    ("duplicate-key", "  ch: Ch", "  ch: Ch\n  ch: Ch", "signals.ch", "duplicate key 'ch' (first on line", "ch: Ch", 2),
    ("non-string-key", "  Sel: 1", "  Sel: 1\n  1: 2", "setup", "a key must be a name, got the number 1", "1: 2"),
    ("ecu-missing", "ecu:\n  transport:", "ecux:\n  transport:", "", "missing required key 'ecu' (only a dry-run-only plan with sim: may omit it)", "name:"),
]


@pytest.mark.parametrize("case", BROKEN, ids=[case[0] for case in BROKEN])
def test_broken_plan_reports_line_key_and_message(tmp_path, case):
    _, old, new, key, fragment, marker, *occurrence = case
    text = edit(BASE_PLAN, old, new)
    errors = _problems(tmp_path, text)
    expected_line = line_of(text, marker, *occurrence)
    matching = [p for p in errors.problems if p.key == key and fragment in p.message]
    assert matching, f"no problem at {key!r} with {fragment!r} in:\n{errors}"
    assert matching[0].line == expected_line, str(errors)
    assert matching[0].file == str(tmp_path / "plan.yaml")
    assert str(matching[0]).startswith(f"{tmp_path / 'plan.yaml'}:{expected_line}: ")


def test_all_problems_at_once_sorted_by_line(tmp_path):
    text = edit(edit(edit(BASE_PLAN, "timeout_s: 0.5", "timeout_s: fast"), "  hw: Hw", "  hw: Hw\n  hww: Hw"),
                "[2, 0.5]", "[2, -1]")
    errors = _problems(tmp_path, text)
    assert [p.key for p in errors.problems] == ["ecu.timeout_s", "signals.hww", "frequencies.periods_s[1]"]
    assert [p.line for p in errors.problems] == sorted(p.line for p in errors.problems)
    assert str(errors).splitlines() == [str(p) for p in errors.problems]
    assert isinstance(errors, PlanError) and errors.exit_status == EXIT_BAD_INPUT


# (id, [(old text, new text), ...], check on the plan)
VALID_VARIANTS = [
    ("extended-id", [("can_id_master: 0x7E0, can_id_slave: 0x7E1",
                      "can_id_master: 0x18DA10F1, can_id_slave: 0x18DAF110, extended_id: true")],
     lambda p: p.ecu.transport.can_id_master == 0x18DA10F1 and p.ecu.transport.extended_id),
    ("quoted-hex", [("address: 0x1004", "address: '0x1004'")], lambda p: p.ecu.symbols[1].address == 0x1004),
    ("channel-number", [("channel: test", "channel: 1")], lambda p: p.ecu.transport.channel == "1"),
    ("can-fd", [("channel: test,", "channel: test, fd: true, data_bitrate: 2000000, max_dlc_required: true, "
                                   "padding_value: 0xAA,")],
     lambda p: (p.ecu.transport.fd, p.ecu.transport.data_bitrate, p.ecu.transport.max_dlc_required,
                p.ecu.transport.padding_value) == (True, 2_000_000, True, 0xAA)),
    ("eth", [("{type: can, interface: virtual, channel: test, can_id_master: 0x7E0, can_id_slave: 0x7E1}",
              "{type: eth, protocol: udp, host: 192.168.1.10}")],
     lambda p: p.ecu.transport == EthTransport(protocol="udp", host="192.168.1.10", port=5555)),
    ("yaml12-float", [("min_periods: 5", "min_periods: 5\n    ci_gain_db: 5e-1")],
     lambda p: p.settle.ci_gain_db == 0.5),
    ("threshold-null", [("min_gain_margin_db: 1.0", "min_gain_margin_db: null")],
     lambda p: p.stop.min_gain_margin_db is None),
    ("fixed-mode", [("mode: adaptive", "mode: fixed\n    measure_periods: 20")], lambda p: p.settle.mode == "fixed"),
    ("omega", [("periods_s: [2, 0.5]", "omega_rad_s: [3.14159265, 12.5663706]")],
     lambda p: p.frequencies.periods_s == pytest.approx((2.0, 0.5)) and p.frequencies.given_as == "omega_rad_s"),
    ("amplitudes", [("amplitude: 1.0", "amplitudes: [2, 0.5]")], lambda p: p.frequencies.amplitudes == (2.0, 0.5)),
    ("refine-default-adaptive", [], lambda p: p.frequencies.refine.enabled and p.frequencies.auto is None),
    ("refine-default-fixed", [("mode: adaptive", "mode: fixed")], lambda p: not p.frequencies.refine.enabled),
    ("refine-off", [("amplitude: 1.0", "amplitude: 1.0\n  refine: false")], lambda p: not p.frequencies.refine.enabled),
    ("refine-settings", [("amplitude: 1.0", "amplitude: 1.0\n  refine: {max_gap_octaves: 1.0, max_added: 3}")],
     lambda p: p.frequencies.refine == RefineConfig(True, 0.5, 1.0, 3)),
    ("auto", [("periods_s: [2, 0.5]", "auto: {band_rad_s: [1, 30], max_points: 12}")],
     lambda p: p.frequencies.auto == AutoBand(1.0, 30.0, 1.0, 12) and p.frequencies.periods_s == ()
     and p.frequencies.refine.enabled and p.frequencies.amplitude_for_added() == 1.0),
    ("auto-periods", [("periods_s: [2, 0.5]", "auto: {band_periods_s: [6, 0.2]}")],
     lambda p: (p.frequencies.auto.lo_rad_s, p.frequencies.auto.hi_rad_s) == pytest.approx((math.pi / 3, 10 * math.pi))),
    ("amplitude-range", [("amplitude: 1.0", "amplitude: {min: 0.5, max: 2}\n  response: {signal: Angle, max: 8, min: 1}")],
     lambda p: p.frequencies.amplitude_range == AmplitudeRange(0.5, 2.0, 0.5)
     and p.frequencies.response == ResponseLimit("Angle", 8.0, 1.0, 0.5) and p.frequencies.amplitudes == (0.5, 0.5)),
    ("bool-calibration", [("  Sel: 1", "  Sel: true")], lambda p: p.setup == {"Sel": 1.0}),
    ("seed-function", [("connect_retries: 1", "connect_retries: 1\n  seed_key: sim.seedkey:compute_key")],
     lambda p: p.ecu.seed_key == "sim.seedkey:compute_key"),
    ("no-setup", [("setup:\n  Sel: 1\n", "")], lambda p: p.setup == {}),
    ("no-output", [("output:\n  dir: out/test\n", "")], lambda p: p.output.directory == Path("results/test-plan")),
    ("no-settle", [("  settle:\n    mode: adaptive\n    min_periods: 5\n", "")],
     lambda p: p.settle.min_periods == 5 and p.settle.mode == "adaptive"),
    ("anchor-merge", [("calibration: {P: 0.2, D: 0}", "calibration: &base {P: 0.2, D: 0}"),
                      ("calibration: {P: 1.0, D: 0}", "calibration: {<<: *base, P: 1.0}")],
     lambda p: p.tunings[1].calibration == {"P": 1.0, "D": 0.0}),
    ("utf8-bom", [], lambda p: p.name == "test-plan"),
]


@pytest.mark.parametrize("case", VALID_VARIANTS, ids=[case[0] for case in VALID_VARIANTS])
def test_valid_variants(tmp_path, case):
    name, edits, check = case
    text = BASE_PLAN
    for old, new in edits:
        text = edit(text, old, new)
    data = ("\ufeff" + text).encode("utf-8") if name == "utf8-bom" else text
    plan = load_plan(write(tmp_path, data))
    assert check(plan)


def test_utf16_plan_is_read(tmp_path):
    assert load_plan(write(tmp_path, BASE_PLAN.encode("utf-16"))).tunings[1].name == "high"


def test_relative_paths_start_at_the_plan_folder(tmp_path):
    (tmp_path / "ecu.a2l").write_text("ASAP2_VERSION 1 71\n")
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "seed.so").write_bytes(b"\x7fELF")
    text = edit(BASE_PLAN, "connect_retries: 1", "connect_retries: 1\n  a2l: ecu.a2l\n  seed_key: keys/seed.so")
    plan = load_plan(write(tmp_path, text))
    assert plan.ecu.a2l == (tmp_path / "ecu.a2l").resolve()
    assert plan.ecu.seed_key == str((tmp_path / "keys" / "seed.so").resolve())


def test_a2l_relaxes_the_symbol_table_check(tmp_path):
    (tmp_path / "ecu.a2l").write_text("ASAP2_VERSION 1 71\n")
    text = edit(edit(BASE_PLAN, "connect_retries: 1", "connect_retries: 1\n  a2l: ecu.a2l"), "  hw: Hw", "  hw: FromA2l")
    assert load_plan(write(tmp_path, text)).signals.hw == "FromA2l"


def test_sim_only_plan_is_dry_run_only(tmp_path):
    plan = load_plan(write(tmp_path, SIM_ONLY_PLAN))
    assert plan.ecu is None and plan.dry_run_only
    assert plan.sim == {"model": "throttle", "speed": 20}


def test_a2l_sim_makes_the_plan_dry_run_only(tmp_path):
    text = SIM_ONLY_PLAN + "ecu:\n  transport: {type: can, interface: virtual, channel: x}\n  a2l: sim\n"
    plan = load_plan(write(tmp_path, text))
    assert plan.sim_a2l and plan.dry_run_only and plan.ecu.a2l is None


# (id, sim: section, key path, message fragment, text on the expected line) -- the real simulator
SIM_BROKEN = [
    ("unknown", "sim:\n  model: throttle\n  speeed: 20\n", "sim.speeed", "did you mean 'speed'?", "speeed"),
    ("model", "sim:\n  model: thrott\n", "sim.model", "throttle", "model: thrott"),
    ("nested", "sim:\n  noise:\n    hw: -1\n", "sim.noise.hw", "must be >= 0", "hw: -1"),
    ("not-mapping", "sim: throttle\n", "sim", "expected a mapping", "sim:"),
]


@pytest.mark.parametrize("case", SIM_BROKEN, ids=[case[0] for case in SIM_BROKEN])
def test_sim_section_errors_map_back_to_lines(tmp_path, case):
    _, section, key, fragment, marker = case
    text = SIM_ONLY_PLAN[: SIM_ONLY_PLAN.index("sim:\n")] + section
    errors = _problems(tmp_path, text)
    matching = [p for p in errors.problems if p.key == key and fragment in p.message]
    assert matching, str(errors)
    assert matching[0].line == line_of(text, marker)
    assert not matching[0].message.startswith(key.removeprefix("sim.") + ":")  # no doubled key


def test_injected_sim_validator_key_with_index(tmp_path):
    text = SIM_ONLY_PLAN.replace("  speed: 20\n", "  speed: 20\n  loop:\n    num: [1, 2]\n")

    def validator(mapping):
        assert mapping["loop"]["num"] == [1, 2]
        raise SimSectionError("loop.num[1]: too big", key="loop.num[1]")

    errors = _problems(tmp_path, text, sim_validator=validator)
    assert [(p.key, p.message, p.line) for p in errors.problems] == [
        ("sim.loop.num[1]", "too big", line_of(text, "num: [1, 2]"))
    ]


_NO_WATCHDOG = ("  watchdogs:\n    - {signal: Angle, min: 5, max: 60}\n", "")


@pytest.mark.parametrize(
    ("edits", "check"),
    [
        ([("setup:\n  Sel: 1\n", "setup:\n  # Sel: 1\n")], lambda p: p.setup == {}),
        ([(_NO_WATCHDOG[0], "  watchdogs:\n")], lambda p: p.stop.watchdogs == ()),
        ([_NO_WATCHDOG, ("extra: [Angle]", "extra:")], lambda p: p.signals.extra == ()),
        ([("output:\n  dir: out/test\n", "output:\n")], lambda p: p.output.directory == Path("results/test-plan")),
    ],
    ids=["setup", "watchdogs", "extra", "output"],
)
def test_optional_sections_left_empty_are_absent(tmp_path, edits, check):
    text = BASE_PLAN
    for old, new in edits:
        text = edit(text, old, new)
    assert check(load_plan(write(tmp_path, text)))
