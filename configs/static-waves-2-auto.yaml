# The thesis's experiment "Static waves 2" (section 4.2.3) given only a band: the sweep
# chooses the frequencies (frequencies.auto) and the oscillator amplitude per point.
# The same nine P-tunings, the same engine setup (Table 4), the same thresholds as
# configs/static-waves-2.yaml; no periods. The first tuning runs a coarse pass over
# 1-35 rad/s (the thesis's 5 s to 0.2 s, widened a little), then brackets and refines
# each 0 dB and -180 deg crossing; every later tuning starts from the previous tuning's
# crossings. Near the -180 deg crossing the loop amplifies the oscillator by 1/|1 + L|
# (16x at a 0.6 dB gain margin): the amplitude is chosen so that Hw's amplitude aims at
# half of response.max.
#
#   benchctl validate configs/static-waves-2-auto.yaml
#   benchctl dry-run  configs/static-waves-2-auto.yaml
#
# There is no ecu: section, so this is a dry-run-only plan (see configs/static-waves-2.yaml).

name: static-waves-2-auto
description: >
  Thesis section 4.2.3 with the frequencies and amplitudes chosen by the sweep: P-part
  of the air-charge PD controller swept from 0.2 to 2.1 (Table 4 setup), frequencies in
  1-35 rad/s placed to bracket the 0 dB and -180 degree crossings.

signals:
  hw: sVcAesHw_X_ThrTar         # Hw: the superimposed control signal (Table 1)
  ch: sVcAesCh_X_ThrPosnTar     # Ch: the original control signal; L = -Ch/Hw
  osc: sVcAesCo_Z_Oscr          # the oscillator output
  period: rVcAesCo_t_OscrPerd   # the period the oscillator is running
  extra: [Scm_EfThrAngl, nEng]  # throttle angle (watched below) and engine speed
  event: 10ms                   # the air-charge controller's task

oscillator:
  period: cVcAesCo_t_OscrPerd
  amplitude: cVcAesCo_X_OscrAmp
  enable: cVcAesCo_B_OscrEna

# Table 4: the engine setup, the same for every measurement. Written once before the
# sweep, restored after it.
setup:
  cVcAesCt_B_ThrCtrlFbSel: 1        # activation variable
  cVcAesCt_tc_ImcCorrnCyl: 0.05     # time delay of the I-part's contribution, s
  cVcAesMo_t_CylPresPredAdj: 0.03   # time delay of the reference model, s
  tVcAesCt_Z_ThrCtrlDEst: 0         # D-part of the PD controller: off
  tVcAesMo_rt_MafCorrnDynLvl: 1     # activation variable

# The nine P-parts of section 4.2.3, swept in this order (least aggressive first).
tunings:
  - {name: "P=0.2", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 0.2}}
  - {name: "P=0.4", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 0.4}}
  - {name: "P=0.6", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 0.6}}
  - {name: "P=0.8", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 0.8}}
  - {name: "P=1.0", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 1.0}}
  - {name: "P=1.2", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 1.2}}
  - {name: "P=1.4", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 1.4}}
  - {name: "P=2.0", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 2.0}}
  - {name: "P=2.1", calibration: {tVcAesCt_fac_ThrCtrlPCmp: 2.1}}

frequencies:
  auto:
    band_rad_s: [1.0, 35.0]     # where the crossings are looked for
    coarse_octaves: 1.0         # the first tuning's coarse pass: 7 points (its last, 1 rad/s, replaced by
                                # one just beyond the 0 dB crossing the others approach)
    max_points: 20
  refine: {max_bracket_octaves: 0.5, max_gap_octaves: 1.5}
  amplitude: {min: 0.25, max: 2.0, start: 1.0}   # % of throttle demand
  response: {signal: hw, max: 3.0}               # Hw (throttle target) within +/-3 %: aim at 1.5 %
  estimator: default
  settle:
    mode: adaptive
    settle_periods: 3           # at most this many discarded as transient after a period switch
    min_periods: 2              # the CI targets decide. Points of 2 s and longer are measured
                                # from the switch with the transient modelled, and 2 periods
                                # are the least their split-half check needs (shorter points
                                # need 4 whatever this says); at 5 s and 4 s the loop answers
                                # with 30 dB SNR: +/-0.02 dB, +/-0.2 deg
    max_periods: 60
    max_time_s: 120
    ci_gain_db: 0.5             # 95 % confidence half-width targets
    ci_phase_deg: 3.0
    period_timeout_s: 10

stop:
  # The thesis measured a gain margin of 1.85 dB at P=2.0 and 0.62 dB at P=2.1
  # (Table 6), and P=2.3 went unstable at once. With 1.0 dB, this plan stops at
  # P=2.1 at the latest, and already at P=2.0 if the lower 95 % confidence bound of
  # its gain margin falls under 1.0 dB, i.e. if the margin's uncertainty there is
  # wider than 0.85 dB. That is deliberate: a gain margin under 1 dB (a factor 1.12)
  # leaves no room for the nonlinearities of the real throttle; the thesis's last
  # point is not worth a bench at the edge of instability. Set it to 0.5 to let
  # P=2.1 run if its confidence interval is narrow.
  min_gain_margin_db: 1.0
  min_phase_margin_deg: 30
  watchdogs:
    - {signal: Scm_EfThrAngl, min: 5.0, max: 60.0}   # throttle around its 19 % work point
  growth_factor: 2.0
  growth_periods: 5
  daq_timeout_s: 1.0

output:
  dir: results/static-waves-2-auto

# The simulator (sim/config.py): the throttle model at 20x real time.
sim:
  model: throttle
  speed: 20
