"""The simulated throttle loop's exact L(j omega) per P-tuning (static-waves-2's setup), cached."""

from __future__ import annotations

import functools

from sim.config import SimConfig
from sim.ecu import SimulatedEcu
from sim.truth import Truth

TABLE4 = {
    "cVcAesCt_B_ThrCtrlFbSel": 1.0,
    "cVcAesCt_tc_ImcCorrnCyl": 0.05,
    "cVcAesMo_t_CylPresPredAdj": 0.03,
    "tVcAesCt_Z_ThrCtrlDEst": 0.0,
    "tVcAesMo_rt_MafCorrnDynLvl": 1.0,
}
P_GAIN = "tVcAesCt_fac_ThrCtrlPCmp"
THESIS_P = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 2.0, 2.1)
THESIS_PERIODS_S = (5.0, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)


@functools.cache
def throttle_truth(p_gain: float) -> Truth:
    """Truth (response and margins) of the default throttle model at P = ``p_gain``."""
    ecu = SimulatedEcu(SimConfig.from_mapping({"model": "throttle"}))
    for name, value in TABLE4.items():
        ecu.memory.set(name, value)
    ecu.memory.set(P_GAIN, p_gain)
    return ecu.truth()


def loop_of(p_gain: float):
    """``omega -> L(j omega)`` at P = ``p_gain``."""
    truth = throttle_truth(p_gain)
    return lambda omega: complex(truth.at(omega)[0])
