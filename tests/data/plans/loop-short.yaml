# A short dry-run plan against the generic loop model with known margins:
# L(s) = K (1 + 1.5 s) / (s (0.0024 s^2 + 0.11 s + 1)) e^{-0.04 s}; at K = 1 the
# simulator's truth is GM 10.0 dB, PM 124 deg; GM falls 20 log10(K) with K.
name: loop-short
signals:
  hw: sVcAesHw_X_ThrTar
  ch: sVcAesCh_X_ThrPosnTar
  osc: sVcAesCo_Z_Oscr
  period: rVcAesCo_t_OscrPerd
  event: 10ms
oscillator: {period: cVcAesCo_t_OscrPerd, amplitude: cVcAesCo_X_OscrAmp, enable: cVcAesCo_B_OscrEna}
tunings:
  - {name: "K=1", calibration: {loop_gain: 1.0}}
  - {name: "K=2", calibration: {loop_gain: 2.0}}
frequencies:
  periods_s: [1.0, 0.5, 0.3, 0.25, 0.2]
  amplitude: 1.0
  settle: {min_periods: 5, max_periods: 40, ci_gain_db: 0.3, ci_phase_deg: 2.0}
stop:
  min_gain_margin_db: 1.0
  min_phase_margin_deg: 20
sim:
  model: loop
  loop: {num: [1.0, 1.5], den: [0.0024, 0.11, 1.0, 0.0], delay_s: 0.04}
  noise: {hw: 0.02, ch: 0.02}
  speed: 20
