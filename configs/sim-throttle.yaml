# Simulator configuration: the air-charge throttle loop of the thesis (sections 2.3-2.5).
# Every value below is the default; delete what you do not change.
#
#   Hw -> throttle servo (1 ms task, DC motor + limp-home spring) -> throttle angle
#      -> manifold + induction delay -> measured air charge (+ noise)
#      -> 10 ms task: PD flow controller || I-part -> ThrCtrl [mg/stk]
#      -> inverse throttle model -> Ch;   Hw = Ch + oscillator;   L = -Ch/Hw
#
# The ECU boots with its production calibration (P = 1.0, D = 0.5, delays 0, PD feedback
# off, MAF dynamic level 0.5, oscillator off); a test plan writes the thesis's Table 4
# setup. Boot values can be overridden under `calibration:` by name.
sim:
  model: throttle
  task_period_s: 0.01        # loop task period (event channel 0, "10ms"); 1 ms base tick
  speed: 20.0                # simulated seconds per wall second (threaded runner)
  seed: 20240601             # measurement noise seed: same seed, same run
  seed_key: false            # true: CAL/PAG and DAQ locked until seed & key unlock
  can_fd: true               # dry run over XCP on CAN FD (64-byte frames); false: classic CAN
  pacing: lockstep           # dry run: clock at most 0.3 s ahead of the DAQ the sweep consumed,
                             # speed an upper bound; free_running: speed against the wall clock

  noise:                     # std of white measurement noise, times `scale`
    hw: 0.02                 # on the reported Hw, %
    ch: 0.02                 # on the reported Ch, %
    air_charge: 0.5          # on the air charge the controller measures, mg/stk
    scale: 1.0               # 0 = noise off

  nonlinear:                 # enabled: false = exactly the linear model of truth()
    enabled: true
    limp_home: 1.0           # scale of the spring preload (equation 2, limp-home dead band)
    asymmetry: 1.0           # scale of open-faster-than-close (damping, manifold filling)
    friction: 1.0            # scale of the valve's Coulomb friction (sticking)

  throttle:
    engine_speed_rpm: 1750.0
    throttle_op_pct: 19.0            # static throttle the request corresponds to
    # servo plant, equations (2)-(4): q'' = b V - a1 q' - a0 q - Tp sgn(q) - Fc sgn(q'), q = theta - theta0
    limp_home_pct: 9.5               # theta0
    motor_gain_pct_s2_per_v: 3000.0  # b = n Kt / (J R)
    damping_per_s: 30.0              # a1 = D/J + n^2 Kb Kt / (J R)
    spring_rate_per_s2: 400.0        # a0 = K/J
    preload_pct_s2: 2000.0           # Tp / J
    friction_pct_s2: 30.0            # Fc / J
    asymmetry_ratio: 0.3             # damping a1 (1 -/+ r) opening/closing
    voltage_limit_v: 12.0
    substeps: 2                      # plant sub-steps per 1 ms tick
    # servo position loop F1 (1 ms task): PID + spring feedforward, tuned soft
    servo_kp_v_per_pct: 0.15
    servo_ki_v_per_pct_s: 3.2
    servo_kd_v_s_per_pct: 0.0004
    servo_derivative_filter_s: 0.002
    # air path G2 at 1750 rpm
    air_charge_gain_mg_per_pct: 15.0 # m = gain (theta - leak): 255 mg/stk at 19 %
    air_leak_pct: 2.0
    intake_time_constant_s: 0.056    # manifold filling, ~ (Vman/Vd) 120 / (n eta_vol)
    induction_delay_s: 0.034         # ~ one revolution at 1750 rpm
    # air-charge controller (10 ms task)
    pd_base_gain: 0.245              # P and D calibrations multiply this
    integral_gain_per_s: 1.5         # I-part (reference correction)
    integral_smoothing_s: 0.3        # smoothing of the I-part's output (..._ImcCorrnCylSm)
    model_gain_mg_per_pct: 14.0      # the ECU's inverse throttle model (plant: 15.0)
    model_leak_pct: 2.5
    reference_time_constant_s: 0.056 # reference model forming rVcAesCt_m_CylTarDyn

  calibration: {}            # boot-value overrides, e.g. {tVcAesCt_fac_ThrCtrlPCmp: 0.2}

  # Faults to inject (sim/faults.py; none by default), for CAN and Ethernet alike. nth counts
  # the slave's answers (busy: its commands) from 1, only those to `command` if given; at_s and
  # duration_s are simulated ECU time since power-on; delay_s is wall-clock time.
  # faults:
  #   - {kind: delay_answer, command: SHORT_UPLOAD, nth: 40, delay_s: 3.0}  # sent late
  #   - {kind: drop_answer, nth: 60}                     # never sent
  #   - {kind: busy, command: DOWNLOAD, nth: 5}          # ERR_CMD_BUSY, not executed
  #   - {kind: silence, at_s: 30, duration_s: 3}         # no packet either way; the ECU runs on
  #   - {kind: reset, at_s: 40, boot_s: 0.0, restart_clock: true}  # reboot: boot calibration, DAQ freed, disconnected
  #   - {kind: daq_loss, rate: 0.01, seed: 1}            # each DAQ packet lost with this probability
  #   - {kind: jitter, max_cycles: 5, seed: 1, rate: 0.05, catch_up_us: 30}  # late samples, then a catch-up burst
