"""A dry run's truth per tuning: the linearised loop and its describing function.

The sweep calls its ``truth`` callback once per tuning, right after writing the
tuning's calibration, and stores what it returns as the tuning's ``truth`` in
``results.json``::

    {"points": [...], "margins": {...}, "stable": ...,          # linear (sim.truth)
     "describing_function": {"amplitude": A, "amplitude_source": "plan",
                             "points": [{..., "amplitude": A}], # nonlinear, at amplitude A
                             "margins": {..., "gm_amplitude": A, "pm_amplitude": A},
                             "stable": ...}}

Both are computed ahead, in a worker process, for every calibration the plan will set
(:class:`sim.truth_service.TruthService`), so the callback usually returns at once.
While it waits (the worker behind, or a calibration not foreseen), the simulated
ECU's clock is held (``SimulatedBench.paused()``): the truth is an oracle, not part
of the experiment, and costs no bench time.

Two ways to take the describing function (:attr:`DryRunTruth.mode`):

- ``"plan"`` (a plan with its own frequencies and one amplitude per point): at the
  plan's frequencies and its first point's amplitude, computed ahead;
- ``"measured points"`` (``frequencies: auto``, or amplitude control): the points are
  the sweep's choice, so it is computed at each measured point's frequency and
  amplitude (:func:`sim.truth_service.compute_measured_df`), once the tuning is
  measured. The callback returns ``"describing_function": null`` for the new tuning
  and hands the previous tuning's points (read from ``results.json``, written after
  every point) to the worker; :meth:`DryRunTruth.finish` waits for the last tuning's
  after the sweep and writes every one into ``results.json`` (and redraws the Bode
  plot). A sweep that dies before then keeps the linear truth only.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from benchctl.plan.model import Plan

log = logging.getLogger(__name__)

MODE_PLAN = "plan"
MODE_MEASURED = "measured points"


def describing_function_mode(plan: Plan) -> str:
    """:data:`MODE_MEASURED` when the sweep chooses frequencies or amplitudes, else :data:`MODE_PLAN`."""
    freq = plan.frequencies
    return MODE_MEASURED if freq.auto is not None or freq.amplitude_range is not None else MODE_PLAN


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
    results_path : Path, optional
        The sweep's ``results.json``: where the measured points are read from (mode
        ``"measured points"``; without it no describing function is computed there).
    """

    def __init__(self, plan: Plan, sim_config: Any, bench: Any, *, workers: int = 1,
                 results_path: Path | None = None) -> None:
        from sim.truth_service import TruthService, expected_calibrations

        self.mode = describing_function_mode(plan)
        points = plan.frequencies.points
        amplitude = float(points[0].amplitude) if points and self.mode == MODE_PLAN else None
        self._bench = bench
        self._results_path = results_path
        self._service = TruthService(sim_config, amplitude, [p.omega_rad_s for p in points], workers=workers)
        steps: list[dict[str, float]] = [dict(plan.setup)]
        for tuning in plan.tunings:
            steps.append(dict(tuning.calibration))
        expected = expected_calibrations(sim_config, steps)  # the bench boots from the same config
        self._calibration_of = {t.name: expected[i + 1] for i, t in enumerate(plan.tunings)}
        self._submitted: dict[str, tuple[Future[dict[str, Any]], tuple[float, ...], tuple[float, ...]]] = {}
        self._service.prefetch(expected[1:] or expected)

    def __call__(self) -> dict[str, Any]:
        with self._bench.paused():  # an oracle, not part of the experiment: no bench time while waiting
            pair = self._service.get(self._bench.calibration())
            if self.mode == MODE_MEASURED:
                self._submit_measured(self._read_tunings())
        return {**pair.linear, "describing_function": pair.describing_function}

    def finish(self) -> bool:
        """After the sweep: the describing functions at the measured points into ``results.json``.

        Waits for the worker (the last tuning's is computed now), adds each tuning's
        as its ``truth.describing_function`` and rewrites ``results.json`` atomically;
        the sweep draws ``bode.png`` and ``report.html`` after it (``Sweep(before_outputs=...)``).
        Nothing in mode ``"plan"``.

        Returns
        -------
        bool
            ``results.json`` was rewritten.
        """
        if self.mode != MODE_MEASURED or self._results_path is None:
            return False
        from benchctl.report.results import atomic_write_bytes, dumps_strict, load_results

        document = load_results(self._results_path)
        tunings = document.get("tunings") or []
        self._submit_measured(tunings, include_last=True)
        changed = False
        for tuning in tunings:
            job = self._submitted.get(tuning.get("name"))
            truth = tuning.get("truth")
            if job is None or not isinstance(truth, dict):
                continue
            future, omegas, amplitudes = job
            truth["describing_function"] = self._service.measured(
                future, self._calibration_of[tuning["name"]], omegas, amplitudes)
            changed = True
        if not changed:
            return False
        atomic_write_bytes(self._results_path, dumps_strict(document).encode("utf-8"))
        return True

    def _read_tunings(self) -> list[dict[str, Any]]:
        if self._results_path is None or not self._results_path.exists():
            return []
        from benchctl.report.results import load_results

        try:
            return list(load_results(self._results_path).get("tunings") or [])
        except Exception as exc:  # noqa: BLE001 - the truth is an oracle: never the reason a sweep fails
            log.error("describing-function truth: %s", exc)
            return []

    def _submit_measured(self, tunings: list[dict[str, Any]], *, include_last: bool = False) -> None:
        """Hand every finished tuning's points to the worker, once (the last one only after the sweep)."""
        done = tunings if include_last else tunings[:-1]  # the last one is the tuning just started
        for tuning in done:
            name = tuning.get("name")
            if name in self._submitted or name not in self._calibration_of:
                continue
            known = (tuning.get("truth") or {}).get("describing_function")
            if isinstance(known, dict) and known.get("amplitude_source") == MODE_MEASURED:
                continue  # a resumed sweep's tuning, finished by the run before
            measured = [(float(p["omega_rad_s"]), float(p["amplitude"])) for p in tuning.get("points") or []
                        if p.get("omega_rad_s") and p.get("amplitude")]
            if not measured:
                continue
            omegas = tuple(w for w, _ in measured)
            amplitudes = tuple(a for _, a in measured)
            calibration = self._calibration_of[name]
            self._submitted[name] = (self._service.submit_measured(calibration, omegas, amplitudes),
                                     omegas, amplitudes)

    def close(self) -> None:
        """Stop the worker. Idempotent."""
        self._service.close()

    def __enter__(self) -> DryRunTruth:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


__all__ = ["MODE_MEASURED", "MODE_PLAN", "DryRunTruth", "describing_function_mode"]
