"""The air-charge throttle loop of the thesis (sections 2.3 to 2.5).

Signal flow (``L = -Ch/Hw`` is the whole loop)::

    Hw (throttle position target, %)
     -> G1: cascade throttle servo, 1 ms task: PID position loop F1 with spring
        feedforward around the DC motor G11 (equations 3, 4) and the limp-home
        spring (equation 2)
     -> throttle angle Scm_EfThrAngl (%)
     -> G2: air path at 1750 rpm: static flow map m = Kair (theta - leak),
        manifold filling (first order, intake time constant), induction delay
     -> measured air charge rVcAesMo_m_CylMeas (mg/stk, + measurement noise)
     -> 10 ms task: error against the reference model's dynamic target
        rVcAesCt_m_CylTarDyn, weighted by tVcAesMo_rt_MafCorrnDynLvl
     -> PD flow controller (sVcAesCt_m_ThrTar = CylTarDyn + k (P e_p + D (e_p - e_p')),
        k = pd_base_gain) on the error delayed by cVcAesMo_t_CylPresPredAdj,
        enabled by cVcAesCt_B_ThrCtrlFbSel; in parallel the I-part (reference
        correction: integral of the error, delayed by cVcAesCt_tc_ImcCorrnCyl,
        smoothed: rVcAesCt_m_ImcCorrnCylSm)
     -> control signal sVcAesCt_m_ThrCtrl (mg/stk)
     -> inverse throttle model Ch = ThrCtrl / Kmodel + leak_model (%)

and the ECU core forms ``Hw = Ch + osc``. The ECU's inverse model is
deliberately a little off the plant (``model_gain_mg_per_pct`` vs
``air_charge_gain_mg_per_pct``), so the I-part holds a nonzero correction.

Servo (normalised units: angle ``theta`` in %, torques as the acceleration they
cause in %/s^2, ``q = theta - theta0``)::

    q'' = b V - a1 q' - a0 q - Tp sgn(q) - Fc sgn(q')

integrated in ``substeps`` exact ZOH sub-steps per 1 ms tick (the linear part is
discretised exactly; the nonlinear torques are held over a sub-step). The
nonlinearities, each scaled by the ``nonlinear`` config and all off with
``nonlinear.enabled: false``: the spring preload ``Tp`` with its limp-home dead
band around ``theta0`` (``limp_home``), opening faster than closing (damping
``a1 (1 -/+ r)`` when opening/closing, manifold filling faster than emptying;
``asymmetry``), Coulomb friction with sticking (``friction``), the servo's
voltage saturation and the clamps of Ch and the I-part.

Delays of the 10 ms controller are rounded to whole loop task periods; the
induction delay to whole 1 ms ticks.

Default parameters put the loop, with the thesis's Table 4 setup, in the shape
of its Table 6 (tests/test_sim_models.py): the gain margin falls with P from
about 19 dB (P = 0.2) over 9 dB (P = 1.0) to 3 dB (P = 2.0), the loop goes
unstable between P = 2.5 and 3.0, the 0 dB crossover stays near 1.4 rad/s
(the I-part) and the -180 deg crossover near 20 rad/s (period ~0.3 s) with a
phase margin of 55 to 90 deg. A gain margin that falls almost in proportion to
P while the phase margin stays put needs a loop gain that peaks near the phase
crossover: here the servo position loop is tuned soft, with a closed-loop
resonance near 20 rad/s (+6 dB), and the I-part's output is smoothed.
The boot calibration (PD feedback off) has about 23 dB / 73 deg.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np
from scipy import linalg

from sim.config import BASE_TICK_S, SimConfig
from sim.memory import SymbolSpec
from sim.models.base import DelayLine, PlantModel

P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
D_GAIN = "tVcAesCt_Z_ThrCtrlDEst"
I_DELAY = "cVcAesCt_tc_ImcCorrnCyl"
REF_DELAY = "cVcAesMo_t_CylPresPredAdj"
FB_SELECT = "cVcAesCt_B_ThrCtrlFbSel"
MAF_LEVEL = "tVcAesMo_rt_MafCorrnDynLvl"

THROTTLE_ANGLE = "Scm_EfThrAngl"
THROTTLE_RAW = "Scm_ThrAnglSnsrRaw"
MOTOR_VOLTAGE = "Etc_U_MotCmd"
AIR_CHARGE = "rVcAesMo_m_CylMeas"
CYL_TARGET = "rVcAesCt_m_CylTarDyn"
PD_PART = "sVcAesCt_m_ThrTar"
I_PART = "rVcAesCt_m_ImcCorrnCylSm"
CONTROL = "sVcAesCt_m_ThrCtrl"
ERROR_RAW = "rVcAesCt_m_CylErr"

MAX_DELAY_S = 0.5
_TICKS_PER_S = 1.0 / BASE_TICK_S
_EPS_Q = 1e-9  # % : "at" the limp-home position
_EPS_W = 1e-6  # %/s: "at rest" for friction
RAW_FACTOR = 0.025  # % per count of the throttle sensor
RAW_OFFSET = -5.0  # %


@lru_cache(maxsize=256)
def _zoh_2nd_order(a0: float, a1: float, h: float) -> tuple[float, ...]:
    """Exact ZOH of ``q' = w, w' = -a0 q - a1 w + u`` over ``h``: Phi (row-major), then Gamma.

    Cached: a pure function of its floats, and the describing-function truth builds a
    fresh model (three of these) per frequency it simulates.
    """
    a = np.array([[0.0, 1.0], [-a0, -a1]])
    block = np.zeros((3, 3))
    block[:2, :2] = a * h
    block[1, 2] = h
    e = linalg.expm(block)
    return tuple(float(v) for v in (e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]))


class ThrottleModel(PlantModel):
    """The throttle air-charge loop (see the module docstring)."""

    fast_measurements = (THROTTLE_ANGLE, THROTTLE_RAW, MOTOR_VOLTAGE)
    loop_measurements = (AIR_CHARGE, CYL_TARGET, PD_PART, I_PART, CONTROL, ERROR_RAW)

    def __init__(
        self, config: SimConfig, *, linear: bool = False, rng: random.Random | None = None
    ) -> None:
        super().__init__(config, linear=linear, rng=rng)
        p = config.throttle
        nl = config.nonlinear
        on = nl.enabled and not linear
        self._nonlinear = on
        self._p = p
        self._task_s = config.task_period_s
        # servo plant
        self._theta0 = p.limp_home_pct
        self._b = p.motor_gain_pct_s2_per_v
        self._a0 = p.spring_rate_per_s2
        h = BASE_TICK_S / p.substeps
        self._substeps = p.substeps
        ratio = p.asymmetry_ratio * (nl.asymmetry if on else 0.0)
        ratio = min(ratio, 0.95)
        self._zoh_open = _zoh_2nd_order(self._a0, p.damping_per_s * (1.0 - ratio), h)
        self._zoh_close = _zoh_2nd_order(self._a0, p.damping_per_s * (1.0 + ratio), h)
        self._zoh_linear = _zoh_2nd_order(self._a0, p.damping_per_s, BASE_TICK_S)
        self._inv_b = 1.0 / self._b
        self._preload = p.preload_pct_s2 * nl.limp_home if on else 0.0
        self._preload_model = p.preload_pct_s2 if on else 0.0
        self._friction = p.friction_pct_s2 * nl.friction if on else 0.0
        self._v_limit = p.voltage_limit_v if on else math.inf
        # servo controller
        self._kp = p.servo_kp_v_per_pct
        self._ki_t = p.servo_ki_v_per_pct_s * BASE_TICK_S
        self._kd = p.servo_kd_v_s_per_pct
        self._d_alpha = BASE_TICK_S / (p.servo_derivative_filter_s + BASE_TICK_S)
        # air path
        self._k_air = p.air_charge_gain_mg_per_pct
        self._leak = p.air_leak_pct
        fill_ratio = 0.5 * ratio
        tau = p.intake_time_constant_s
        self._beta_up = 1.0 - math.exp(-BASE_TICK_S / (tau * (1.0 - fill_ratio)))
        self._beta_down = 1.0 - math.exp(-BASE_TICK_S / (tau * (1.0 + fill_ratio)))
        self._induction = DelayLine(int(round(p.induction_delay_s / BASE_TICK_S)))
        self._induction.delay = self._induction.capacity
        # controller
        self._pd_base = p.pd_base_gain
        self._ki_task = p.integral_gain_per_s * self._task_s
        self._alpha_sm = self._task_s / (p.integral_smoothing_s + self._task_s)
        self._k_model = p.model_gain_mg_per_pct
        self._leak_model = p.model_leak_pct
        self._gamma_ref = 1.0 - math.exp(-self._task_s / p.reference_time_constant_s)
        capacity = int(round(MAX_DELAY_S / self._task_s))
        self._delay_p = DelayLine(capacity)
        self._delay_i = DelayLine(capacity)
        noise = config.noise
        self._sigma_air = 0.0 if linear else noise.air_charge * noise.scale
        # calibration (boot values until apply_calibration)
        self._p_gain, self._d_gain, self._fb, self._level = 1.0, 0.0, 0.0, 1.0
        self._m_request = self._k_air * (p.throttle_op_pct - self._leak)
        self._reset_to_equilibrium()

    # -- symbols -----------------------------------------------------------------------
    @classmethod
    def symbol_specs(cls, config: SimConfig) -> list[SymbolSpec]:
        params = config.throttle
        m_op = params.air_charge_gain_mg_per_pct * (params.throttle_op_pct - params.air_leak_pct)
        cal, mea = "calibration", "measurement"
        return [
            SymbolSpec(P_GAIN, "F32", cal, 1.0, "-", 0.0, 5.0, description="The P-part of the air charge PD-controller"),
            SymbolSpec(D_GAIN, "F32", cal, 0.5, "-", 0.0, 5.0, description="The D-part of the air charge PD-controller"),
            SymbolSpec(I_DELAY, "F32", cal, 0.0, "s", 0.0, MAX_DELAY_S,
                       description="Time delay of the I-part's contribution on the control signal"),
            SymbolSpec(REF_DELAY, "F32", cal, 0.0, "s", 0.0, MAX_DELAY_S,
                       description="Time delay of the system's reference model"),
            SymbolSpec(FB_SELECT, "U8", cal, 0.0, "-", 0.0, 1.0,
                       description="Activation of the PD flow feedback (0 = off, 1 = on)"),
            SymbolSpec(MAF_LEVEL, "F32", cal, 0.5, "-", 0.0, 1.0,
                       description="Level of the dynamic air-charge correction (0 = model only, 1 = measured)"),
            SymbolSpec(THROTTLE_ANGLE, "F32", mea, config.throttle.throttle_op_pct, "%", -10.0, 110.0, event="1ms",
                       description="The measured output signal from the throttle servo loop"),
            SymbolSpec(THROTTLE_RAW, "U16", mea, config.throttle.throttle_op_pct, "%", -5.0, 105.0,
                       factor=RAW_FACTOR, offset=RAW_OFFSET, event="1ms",
                       description="Throttle position sensor, raw ADC count"),
            SymbolSpec(MOTOR_VOLTAGE, "F32", mea, 0.0, "V", -15.0, 15.0, event="1ms",
                       description="Throttle servo motor voltage command"),
            SymbolSpec(AIR_CHARGE, "F32", mea, m_op, "mg/stk", 0.0, 2000.0, event="loop",
                       description="Measured air charge"),
            SymbolSpec(CYL_TARGET, "F32", mea, m_op, "mg/stk", 0.0, 2000.0, event="loop",
                       description="Dynamic cylinder air charge target of the reference model"),
            SymbolSpec(PD_PART, "F32", mea, m_op, "mg/stk", -2000.0, 4000.0, event="loop",
                       description="The contribution on ThrCtrl from the PD-controller"),
            SymbolSpec(I_PART, "F32", mea, 0.0, "mg/stk", -2000.0, 2000.0, event="loop",
                       description="The contribution on ThrCtrl from the I-part"),
            SymbolSpec(CONTROL, "F32", mea, m_op, "mg/stk", -2000.0, 4000.0, event="loop",
                       description="The control signal to the throttle servo loop"),
            SymbolSpec(ERROR_RAW, "I16", mea, 0.0, "mg/stk", -327.68, 327.67, factor=0.01, event="loop",
                       description="Air charge control error (target - feedback)"),
        ]

    def apply_calibration(self, values: Mapping[str, float]) -> None:
        self._p_gain = float(values[P_GAIN]) * self._pd_base
        self._d_gain = float(values[D_GAIN]) * self._pd_base
        self._fb = 1.0 if values[FB_SELECT] >= 0.5 else 0.0
        self._level = float(values[MAF_LEVEL])
        self._delay_p.delay = min(int(round(values[REF_DELAY] / self._task_s)), self._delay_p.capacity)
        self._delay_i.delay = min(int(round(values[I_DELAY] / self._task_s)), self._delay_i.capacity)

    # -- equilibrium -------------------------------------------------------------------
    @property
    def hw_operating_point(self) -> float:
        return self._p.throttle_op_pct

    def _reset_to_equilibrium(self) -> None:
        theta = self._p.throttle_op_pct
        q = theta - self._theta0
        self._q, self._w = q, 0.0
        v_eq = (self._a0 * q + math.copysign(self._preload, q) * (q != 0.0)) / self._b
        v_ff = (self._a0 * q + (self._preload_model if q >= 0.0 else -self._preload_model)) / self._b
        self._v = v_eq
        self._i_servo = v_eq - v_ff
        self._theta_prev = theta
        self._d_filt = 0.0
        m = self._m_request
        self._m_manifold = m
        self._induction.fill(m)
        self._m_delayed = m
        self._m_meas = m
        self._cyl_tar = m
        imc = self._k_model * (theta - self._leak_model) - m
        self._integ = imc
        self._delay_p.fill(0.0)
        self._delay_i.fill(imc)
        self._e_p_prev = 0.0
        self._error = 0.0
        self._thr_tar = m
        self._imc = imc
        self._thr_ctrl = m + imc

    # -- 1 ms: plant + servo task --------------------------------------------------------
    def fast_task(self, hw: float) -> None:
        self.fast_ticks(hw, 1)

    def fast_ticks(self, hw: float, count: int) -> None:
        """``count`` 1 ms ticks with ``hw`` held, in one loop over local variables.

        Per tick: the servo plant in ``substeps`` exact ZOH sub-steps (with preload,
        friction and asymmetric damping when the nonlinearities are on), the air path
        with the angle at the start of the tick held over it, then the servo position
        controller F1 on the measured angle (anti-windup: integrate only back out of
        saturation). :meth:`fast_task` is one of these ticks; the state after ``count``
        is bit-identical to ``count`` calls of it (tests/test_sim_fast_ticks.py).
        """
        q, w, v = self._q, self._w, self._v
        i_servo, d_filt, theta_old = self._i_servo, self._d_filt, self._theta_prev
        m = self._m_manifold
        b, a0, theta0 = self._b, self._a0, self._theta0
        nonlinear, substeps = self._nonlinear, self._substeps
        zoh_open, zoh_close = self._zoh_open, self._zoh_close
        lp00, lp01, lp10, lp11, lg0, lg1 = self._zoh_linear
        preload, friction = self._preload, self._friction
        k_air, leak, beta_up, beta_down = self._k_air, self._leak, self._beta_up, self._beta_down
        d_alpha, kp, kd, ki_t, limit = self._d_alpha, self._kp, self._kd, self._ki_t, self._v_limit
        induction = self._induction
        buf, index, delay = induction._buffer, induction._index, induction.delay
        size = len(buf)
        m_delayed = self._m_delayed
        ff = a0 * (hw - theta0)
        if self._preload_model:
            ff += self._preload_model if hw >= theta0 else -self._preload_model
        ff_v = ff * self._inv_b
        copysign = math.copysign
        for _ in range(count):
            bv = b * v
            if nonlinear:
                for _ in range(substeps):
                    p00, p01, p10, p11, g0, g1 = zoh_close if w < 0.0 else zoh_open
                    u = bv
                    if preload:
                        if q > _EPS_Q:
                            u -= preload
                        elif q < -_EPS_Q:
                            u += preload
                        elif abs(bv - a0 * q) <= preload and abs(w) < _EPS_W:
                            w = 0.0
                            continue  # held in the limp-home position (equation 2)
                        else:
                            u -= copysign(preload, bv - a0 * q)
                    if friction:
                        if w > _EPS_W:
                            u -= friction
                        elif w < -_EPS_W:
                            u += friction
                        else:
                            net = u - a0 * q
                            if abs(net) <= friction:
                                w = 0.0
                                continue  # sticking
                            u -= copysign(friction, net)
                    q, w = p00 * q + p01 * w + g0 * u, p10 * q + p11 * w + g1 * u
            else:
                q, w = lp00 * q + lp01 * w + lg0 * bv, lp10 * q + lp11 * w + lg1 * bv
            m_ss = k_air * (theta_old - leak)
            m += (m_ss - m) * (beta_up if m_ss >= m else beta_down)
            index += 1
            if index == size:
                index = 0
            buf[index] = m
            out = index - delay
            m_delayed = buf[out if out >= 0 else out + size]
            theta = theta0 + q
            error = hw - theta
            d_filt += ((theta - theta_old) * _TICKS_PER_S - d_filt) * d_alpha
            v = ff_v + kp * error + i_servo - kd * d_filt
            if -limit <= v <= limit:
                i_servo += ki_t * error
            else:
                v = limit if v > 0.0 else -limit
                if (v > 0.0) != (error > 0.0):
                    i_servo += ki_t * error
            theta_old = theta
        self._q, self._w, self._v = q, w, v
        self._i_servo, self._d_filt, self._theta_prev = i_servo, d_filt, theta_old
        self._m_manifold, self._m_delayed = m, m_delayed
        induction._index = index

    def fast_outputs(self) -> Sequence[float]:
        theta = self._theta_prev
        return theta, theta, self._v

    # -- 10 ms: air-charge controller ------------------------------------------------------
    def loop_task(self) -> float:
        m_meas = self._m_delayed
        if self._sigma_air:
            m_meas += self.rng.gauss(0.0, self._sigma_air)
        self._m_meas = m_meas
        cyl_tar = self._cyl_tar + (self._m_request - self._cyl_tar) * self._gamma_ref
        self._cyl_tar = cyl_tar
        error = self._level * (cyl_tar - m_meas)
        self._error = error
        e_p = self._delay_p.push(error * self._fb)
        thr_tar = cyl_tar + self._p_gain * e_p + self._d_gain * (e_p - self._e_p_prev)
        self._e_p_prev = e_p
        integ = self._integ + self._ki_task * error
        if self._nonlinear:
            bound = 2.0 * self._m_request
            integ = bound if integ > bound else -bound if integ < -bound else integ
        self._integ = integ
        imc = self._imc + (self._delay_i.push(integ) - self._imc) * self._alpha_sm
        thr_ctrl = thr_tar + imc
        ch = thr_ctrl / self._k_model + self._leak_model
        if self._nonlinear:
            ch = 0.0 if ch < 0.0 else 100.0 if ch > 100.0 else ch
        self._thr_tar, self._imc, self._thr_ctrl = thr_tar, imc, thr_ctrl
        return ch

    def loop_outputs(self) -> Sequence[float]:
        return self._m_meas, self._cyl_tar, self._thr_tar, self._imc, self._thr_ctrl, self._error

    # -- state ---------------------------------------------------------------------------
    def get_state(self) -> list[float]:
        return [
            self._q, self._w, self._v, self._i_servo, self._theta_prev, self._d_filt, self._m_manifold,
            self._cyl_tar, self._integ, self._e_p_prev, self._imc,
            *self._induction.get_state(), *self._delay_p.get_state(), *self._delay_i.get_state(),
        ]

    def set_state(self, state: Sequence[float]) -> None:
        (self._q, self._w, self._v, self._i_servo, self._theta_prev, self._d_filt, self._m_manifold,
         self._cyl_tar, self._integ, self._e_p_prev, self._imc) = (float(v) for v in state[:11])
        n_ind, n_p = self._induction.delay, self._delay_p.delay
        rest = state[11:]
        self._induction.set_state(rest[:n_ind])
        self._delay_p.set_state(rest[n_ind : n_ind + n_p])
        self._delay_i.set_state(rest[n_ind + n_p : n_ind + n_p + self._delay_i.delay])
