# Simulator configuration: a generic open loop with a known answer.
#
#   L(s) = K * num(s)/den(s) * exp(-s * delay_s)
#
# In the loop Ch = -L * Hw, and with the oscillator Hw = Ch + osc; Hw, Ch and the
# oscillator keep their thesis names (sVcAesHw_X_ThrTar, sVcAesCh_X_ThrPosnTar,
# sVcAesCo_Z_Oscr, rVcAesCo_t_OscrPerd). The ECU runs L at the loop task period
# (10 ms) with a zero-order hold on Hw; `benchctl`-side estimates are compared
# with `SimulatedEcu.truth()`, the exact discrete-time response.
sim:
  model: loop
  loop:
    num: [1.0, 1.5]                 # descending powers of s
    den: [0.0024, 0.11, 1.0, 0.0]   # strictly proper; the trailing 0 is an integrator
    delay_s: 0.04                   # dead time, s (fractional samples are exact)
  gain_calibration: loop_gain       # K, a calibration in memory (F32, 0..100), boots at 1.0
  noise: {hw: 0.01, ch: 0.01}       # std of the measurement noise on Hw and Ch, signal units
  seed: 20240601                    # noise seed: same seed, same run
