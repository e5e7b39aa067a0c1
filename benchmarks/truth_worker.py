"""CPU cost of the dry run's truth worker: both truths of static-waves-2's tunings.

Run ``python benchmarks/truth_worker.py OUT.json [P ...]`` (default P: 0.2 1.0 2.0 2.1).
Prints the CPU seconds of :func:`sim.truth_service.compute_truths` per P-part (the plan's
setup, amplitude 1 %, its eight periods) and writes the truths to ``OUT.json``, so that
two trees' answers can be compared for identity (``cmp`` of the two files).
"""

from __future__ import annotations

import json
import math
import sys
import time

from sim.config import SimConfig
from sim.truth_service import compute_truths

SETUP = {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05, "cVcAesMo_t_CylPresPredAdj": 0.03,
         "tVcAesCt_Z_ThrCtrlDEst": 0, "tVcAesMo_rt_MafCorrnDynLvl": 1}
PERIODS_S = (5, 4, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)


def main(argv: list[str]) -> None:
    """Time the truths of each P-part; write them to ``argv[0]``."""
    omegas = [2 * math.pi / p for p in PERIODS_S]
    out = {}
    total_s = 0.0
    for p in [float(x) for x in argv[1:]] or [0.2, 1.0, 2.0, 2.1]:
        start_s = time.process_time()
        pair = compute_truths(SimConfig.default(), {**SETUP, "tVcAesCt_fac_ThrCtrlPCmp": p}, 1.0, omegas)
        cpu_s = time.process_time() - start_s
        total_s += cpu_s
        out[p] = {"linear": pair.linear, "describing_function": pair.describing_function}
        margins = (pair.describing_function or {}).get("margins", {})
        print(f"P={p}: {cpu_s:.2f} s CPU, describing-function margins {margins}", flush=True)
    print(f"total {total_s:.2f} s CPU")
    with open(argv[0], "w") as stream:
        json.dump(out, stream, default=str, sort_keys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
