"""A dry run's truth per tuning: the linearised loop and its describing function at the plan's amplitude.

The sweep calls its ``truth`` callback once per tuning, right after writing the
tuning's calibration, and stores what it returns as the tuning's ``truth`` in
``results.json``::

    {"points": [...], "margins": {...}, "stable": ...,          # linear (sim.truth)
     "describing_function": {"amplitude": A, "points": [...],  # nonlinear, at amplitude A
                             "margins": {...}, "stable": ...}}

Both are computed ahead, in a worker process, for every calibration the plan will set
(:class:`sim.truth_service.TruthService`), so the callback usually returns at once.
While it waits (the worker behind, or a calibration not foreseen), the simulated
ECU's clock is held (``SimulatedBench.paused()``): the truth is an oracle, not part
of the experiment, and costs no bench time.
The describing function is taken at the plan's oscillator amplitude (the first
point's, when the points differ) and at the plan's frequencies.
"""

from __future__ import annotations

from typing import Any

from benchctl.plan.model import Plan


class DryRunTruth:
    """The sweep's ``truth`` callback of a dry run (a context manager: closes the worker).

    Parameters
    ----------
    plan : Plan
    sim_config : sim.config.SimConfig
    bench : sim.bench.SimulatedBench
        Read for the calibration in effect when called.
    workers : int
        Worker processes computing ahead (0: compute in the sweep's thread when asked).
    """

    def __init__(self, plan: Plan, sim_config: Any, bench: Any, *, workers: int = 1) -> None:
        from sim.truth_service import TruthService, expected_calibrations

        points = plan.frequencies.points
        amplitude = float(points[0].amplitude) if points else None
        self._bench = bench
        self._service = TruthService(sim_config, amplitude, [p.omega_rad_s for p in points], workers=workers)
        steps: list[dict[str, float]] = [dict(plan.setup)]
        for tuning in plan.tunings:
            steps.append(dict(tuning.calibration))
        expected = expected_calibrations(sim_config, steps)  # the bench boots from the same config
        self._service.prefetch(expected[1:] or expected)

    def __call__(self) -> dict[str, Any]:
        with self._bench.paused():  # an oracle, not part of the experiment: no bench time while waiting
            pair = self._service.get(self._bench.calibration())
        return {**pair.linear, "describing_function": pair.describing_function}

    def close(self) -> None:
        """Stop the worker. Idempotent."""
        self._service.close()

    def __enter__(self) -> DryRunTruth:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
