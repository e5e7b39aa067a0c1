# benchctl test plan: every key, documented.
#
#   benchctl validate configs/example-plan.yaml    # check it, see what it will do
#   benchctl run      configs/example-plan.yaml    # run it on the bench
#
# A plan says what to write to the ECU, what to measure, at which frequencies, and
# when to stop. `benchctl validate` reports every mistake at once as
# `file:line: key.path: message`, and otherwise a summary with the estimated bench time.
#
# Conventions: times in s, angles in degrees, gains in dB, calibration values in their
# physical units (as INCA/CANape show them). Integers may be written in hex (0x7E0).
# Keys not listed here are errors. Paths are relative to this file's folder.

# ---------------------------------------------------------------------------------
name: example-throttle-p-sweep   # required; names the output files (letters, digits, - _ . = +)
description: >                   # optional free text, kept in the results
  Example bench plan: three P/D tunings of the air-charge controller on the throttle
  loop, measured at six static frequencies around the 0 dB and -180 degree crossings.

# ---------------------------------------------------------------------------------
# The ECU link. Required for a bench run; a dry-run-only plan may omit it when it has a
# sim: section (see configs/static-waves-2.yaml).
ecu:
  transport:                     # required
    type: can                    # can | eth
    interface: vector            # python-can interface: vector, kvaser, pcan, ixxat, virtual, ...
    channel: "0"                 # python-can channel (quote numbers)
    bitrate: 500000              # nominal bit rate, bit/s (default 500000)
    fd: false                    # CAN FD (default false)
    data_bitrate: 2000000        # CAN FD data-phase bit rate, bit/s (used with fd: true; >= bitrate)
    can_id_master: 0x7E0         # master -> ECU (commands), without the 29-bit flag (default 0x7E0)
    can_id_slave: 0x7E1          # ECU -> master (responses, DAQ) (default 0x7E1)
    extended_id: false           # 29-bit ids; 11-bit ids must be <= 0x7FF (default false)
    max_dlc_required: false      # the ECU wants master frames padded to MAX_DLC (A2L MAX_DLC_REQUIRED);
                                 # CAN FD frames are always padded to the next FD length (default false)
    padding_value: 0             # fill byte of padded frames, 0..255 (default 0)
    # For XCP on Ethernet instead:
    #   {type: eth, protocol: tcp, host: 192.168.1.10, port: 5555}   # protocol tcp | udp
  timeout_s: 2.0                 # XCP response timeout per command, s (default 2.0)
  connect_retries: 2             # extra CONNECT attempts (default 2)
  retries: 2                     # repeats of a command after a timeout (each after SYNCH)
                                 # or a stale answer, as the XCP error matrix says (default 2)
  safe_state_timeout_s: 60       # the safe state keeps trying (reconnecting if it must)
                                 # until every step is verified or this has passed, s (default 60)
  # a2l_include_path: [aml, /opt/xcp/aml]   # directories for the A2L's /include files,
  #                              # searched after the A2L's own folder (default none)
  seed_key: mycompany.xcpkeys:compute_key
    # optional: "package.module:function" computing key = f(resource: int, seed: bytes),
    # or a path to a .so/.dll exporting XCP_ComputeKeyFromSeed. Never a key or a
    # password: a literal hex key here is an error.
  # a2l: ecu.a2l                 # the ECU's A2L file (must exist); `a2l: sim` = the
  #                              # simulator's own A2L (dry run only). Without an A2L,
  #                              # every name below must be in symbols:.
  symbols:                       # explicit symbol table (an ECU without A2L, or overrides)
    # name, address (>= 0), extension (0..255, default 0), dtype (U8 I8 U16 I16 U32 I32
    # U64 I64 F32 F64), kind (calibration | measurement), physical = factor * raw + offset
    # (factor default 1, offset default 0), unit, lower/upper physical bounds (optional).
    # Names are unique; symbols must not overlap in memory.
    - {name: tVcAesCt_fac_ThrCtrlPCmp, address: 0x70000000, dtype: F32, kind: calibration, unit: "-", lower: 0.0, upper: 5.0}
    - {name: tVcAesCt_Z_ThrCtrlDEst, address: 0x70000004, dtype: F32, kind: calibration, unit: "-", lower: 0.0, upper: 5.0}
    - {name: cVcAesCt_B_ThrCtrlFbSel, address: 0x70000008, dtype: U8, kind: calibration, unit: "-", lower: 0, upper: 1}
    - {name: cVcAesCt_tc_ImcCorrnCyl, address: 0x7000000C, dtype: F32, kind: calibration, unit: s, lower: 0.0, upper: 0.5}
    - {name: cVcAesMo_t_CylPresPredAdj, address: 0x70000010, dtype: F32, kind: calibration, unit: s, lower: 0.0, upper: 0.5}
    - {name: tVcAesMo_rt_MafCorrnDynLvl, address: 0x70000014, dtype: F32, kind: calibration, unit: "-", lower: 0.0, upper: 1.0}
    - {name: cVcAesCo_t_OscrPerd, address: 0x70000018, dtype: F32, kind: calibration, unit: s, lower: 0.01, upper: 100.0}
    - {name: cVcAesCo_X_OscrAmp, address: 0x7000001C, dtype: F32, kind: calibration, unit: "%", lower: 0.0, upper: 10.0}
    - {name: cVcAesCo_B_OscrEna, address: 0x70000020, dtype: U8, kind: calibration, unit: "-", lower: 0, upper: 1}
    - {name: sVcAesHw_X_ThrTar, address: 0x50000000, dtype: F32, kind: measurement, unit: "%"}
    - {name: sVcAesCh_X_ThrPosnTar, address: 0x50000004, dtype: F32, kind: measurement, unit: "%"}
    - {name: sVcAesCo_Z_Oscr, address: 0x50000008, dtype: F32, kind: measurement, unit: "%"}
    - {name: rVcAesCo_t_OscrPerd, address: 0x5000000C, dtype: F32, kind: measurement, unit: s}
    - {name: Scm_EfThrAngl, address: 0x50000010, dtype: U16, kind: measurement, factor: 0.0025, offset: 0.0, unit: "%"}
    - {name: nEng, address: 0x50000012, extension: 0, dtype: U16, kind: measurement, factor: 0.25, unit: rpm}
  limits:                        # the plan's own physical limits [lower, upper], checked now
    tVcAesCt_fac_ThrCtrlPCmp: [0.0, 2.2]   # and before every write (with the A2L's)
    cVcAesCo_X_OscrAmp: [0.0, 3.0]         # every limit must name a calibration this plan writes

# ---------------------------------------------------------------------------------
# What is streamed by XCP DAQ. Every name once.
signals:
  hw: sVcAesHw_X_ThrTar          # required: Hw, the loop input with the oscillator added
  ch: sVcAesCh_X_ThrPosnTar      # required: Ch, the loop output; L(jw) = -Ch/Hw
  osc: sVcAesCo_Z_Oscr           # optional: the oscillator output
  period: rVcAesCo_t_OscrPerd    # required: the period the oscillator is running, s
  extra: [Scm_EfThrAngl, nEng]   # optional: more to record (and to watch, see stop:)
  event: 10ms                    # required: DAQ event, a name (from the A2L) or a channel number

# ---------------------------------------------------------------------------------
# The ECU's sine oscillator. The sweep owns these calibrations: setup: and tunings:
# must not write them.
oscillator:
  period: cVcAesCo_t_OscrPerd    # required: period calibration, s
  amplitude: cVcAesCo_X_OscrAmp  # required: amplitude calibration, unit of Hw
  enable: cVcAesCo_B_OscrEna     # optional: 1 = on, 0 = off; without it the safe state is amplitude 0

# ---------------------------------------------------------------------------------
# Written once before the sweep, restored after it (and in the safe state).
# A calibration is either here or in the tunings, not both. Optional.
setup:
  cVcAesCt_B_ThrCtrlFbSel: 1
  cVcAesCt_tc_ImcCorrnCyl: 0.05
  cVcAesMo_t_CylPresPredAdj: 0.03
  tVcAesMo_rt_MafCorrnDynLvl: 1

# ---------------------------------------------------------------------------------
# Named calibration sets, swept in this order; every frequency is measured with each.
# At least one; names unique; every tuning sets the same calibrations. Restored after
# the sweep. Values must lie inside ecu.limits and the symbols' bounds.
tunings:
  - name: "P=0.8 D=0"
    calibration: {tVcAesCt_fac_ThrCtrlPCmp: 0.8, tVcAesCt_Z_ThrCtrlDEst: 0.0}
  - name: "P=1.0 D=0"
    calibration: {tVcAesCt_fac_ThrCtrlPCmp: 1.0, tVcAesCt_Z_ThrCtrlDEst: 0.0}
  - name: "P=1.2 D=0.1"
    calibration: {tVcAesCt_fac_ThrCtrlPCmp: 1.2, tVcAesCt_Z_ThrCtrlDEst: 0.1}

# ---------------------------------------------------------------------------------
frequencies:
  periods_s: [5, 0.5, 0.4, 0.3, 0.25, 0.2]   # in sweep order, each > 0 and once
  # omega_rad_s: [1.26, 12.6, ...]          # ... or angular frequencies (exactly one of the two)
  amplitudes: [2.0, 2.0, 1.5, 1.5, 1.0, 1.0] # one per frequency, >= 0, unit of Hw ...
  # amplitude: 1.0                          # ... or one for all (exactly one of the two)
  # auto:                        # ... or, instead of periods_s/omega_rad_s: the sweep chooses
  #   band_rad_s: [1.0, 35.0]    #   the frequencies in this band (or band_periods_s: [6.3, 0.18]):
  #                              #   a coarse pass, then points bracketing every 0 dB and -180 deg
  #                              #   crossing, refined until the margin meets its CI target;
  #                              #   later tunings start from the previous tuning's crossings
  #   coarse_octaves: 1.0        #   largest step of the coarse pass (default 1.0)
  #   max_points: 20             #   most points per tuning (default 20)
  # refine: true                 # static plans: add points where a crossing is not bracketed
  #                              # within 0.5 octave or a gap over 1.5 octaves is left (default:
  #                              # true in adaptive mode, false in fixed); or its settings:
  # refine: {max_bracket_octaves: 0.5, max_gap_octaves: 1.5, max_added: 10}
  # amplitude: {min: 0.25, max: 2.0, start: 1.0}   # the amplitude chosen per point in this
  #                              # range (start: the first point's, default min), so that the
  # response:                    # response stays inside this limit:
  #   signal: hw                 #   hw | ch | a recorded signal (signals.extra)
  #   max: 3.0                   #   its amplitude at most this (physical unit of the signal)
  #   min: 0.2                   #   optional: and at least this where the range allows (noise)
  #   target_fraction: 0.5       #   aim at this fraction of max (headroom; default 0.5)
  estimator: default             # default (benchctl's) | thesis (the thesis's method)
  settle:                        # optional; these are the defaults
    mode: adaptive               # adaptive: measure until the confidence targets are met
                                 # fixed: settle_periods + measure_periods, as the thesis did
    settle_periods: 3            # fixed: periods discarded after a period switch; adaptive: at most
    min_periods: 5               # adaptive: measured periods, at least
    max_periods: 60              # adaptive: at most (>= min_periods)
    max_time_s: 120              # adaptive: at most this long per frequency, settling included;
                                 # (settle_periods + min_periods) x period must fit in it
    ci_gain_db: 0.5              # adaptive: target 95 % confidence half-width of the gain, dB
    ci_phase_deg: 3.0            # adaptive: ... and of the phase, degrees
    measure_periods: 20          # fixed: measured periods
    period_timeout_s: 10         # both: longest wait for `period` to show a new period
    critical_ci_factor: 0.5      # adaptive: CI targets x this near -180 deg / 0 dB, where the
                                 # margins are read (1 = every point alike)

# ---------------------------------------------------------------------------------
# When to stop early. The sweep then restores every calibration, switches the
# oscillator off and exits with status 3.
stop:
  min_gain_margin_db: 3.0        # required: stop when the GM's lower 95 % bound falls below (null = never)
  min_phase_margin_deg: 30.0     # required: same for the phase margin (null = never)
  watchdogs:                     # optional: a recorded signal leaving [min, max] -> stop
    - {signal: Scm_EfThrAngl, min: 5.0, max: 60.0}   # min:, max: or both
    - {signal: nEng, min: 1500, max: 2000}
  growth_factor: 2.0             # Ch amplitude grown by this factor over growth_periods at
  growth_periods: 5              # constant oscillator amplitude -> stop (defaults 2.0, 5)
  daq_timeout_s: 1.0             # no DAQ sample for this long (ECU time or wall time) -> stop

# ---------------------------------------------------------------------------------
output:
  dir: results/example-throttle-p-sweep   # relative to the current directory; `--out` overrides;
                                          # default results/<name>

# ---------------------------------------------------------------------------------
# The simulator for `benchctl dry-run` (keys: sim/config.py, configs/static-waves-2.yaml).
# Not used here: the explicit symbols above describe a real ECU, not the simulator.
# sim:
#   model: throttle
#   speed: 20
