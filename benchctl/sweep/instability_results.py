"""Result types of the instability detector and the quiet check, for results.json.

:class:`InstabilityTrip` is what :class:`benchctl.sweep.instability.InstabilityDetector`
returns when it trips, :class:`InstabilityStatus` its live figures, and
:func:`quiet_verdict` turns the detector's watch over a quiet check (oscillator at 0
after a tuning write) into a :class:`QuietResult`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class InstabilityTrip:
    """The detector tripped.

    Attributes
    ----------
    t_s : float
        ECU time of the window's end.
    reason : str
        One line for the stop reason.
    omega_rad_s : float or None
        Frequency of the unexplained oscillation (None if unknown).
    ratio : float
        Unexplained amplitude over the baseline.
    excitation_omega_rad_s : float or None
        The oscillator's frequency (None: off).
    amplitude : float
        The unexplained oscillation's amplitude (zero to peak, signal units).
    baseline_amplitude : float
        The baseline it was compared with.
    ch_pp : float
        Ch's peak-to-peak in the last window.
    since_tuning_s : float or None
        ECU time since the last tuning write.
    """

    t_s: float
    reason: str
    omega_rad_s: float | None
    ratio: float
    excitation_omega_rad_s: float | None
    amplitude: float
    baseline_amplitude: float
    ch_pp: float
    since_tuning_s: float | None

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready mapping (results.json)."""
        return _clean(asdict(self))


@dataclass(frozen=True)
class InstabilityStatus:
    """Live figures of the detector (display, results).

    Attributes
    ----------
    t_s : float or None
        ECU time of the last analysed window (None before the first).
    ratio : float
        Unexplained amplitude over the baseline in the last window (NaN before the first).
    amplitude, baseline_amplitude : float
        The last window's unexplained amplitude and its baseline.
    omega_rad_s : float or None
        Frequency of the last window's strongest unexplained line.
    explained_amplitude : float
        Amplitude of the fitted forced response.
    ch_pp : float
        Ch's peak-to-peak in the last window.
    excitation_omega_rad_s : float or None
        The oscillator's frequency (None: off).
    baseline_source : str
        ``"tuning"`` (last stable tuning, same excitation), ``"quiet"`` (quiet
        baseline plus distortion allowance), ``"self"`` (first window) or ``"none"``.
    max_ratio_since_tuning, max_ch_pp_since_tuning : float
        Largest ratio and Ch peak-to-peak since the last tuning write.
    omega_at_max_rad_s : float or None
        The unexplained line's frequency at that largest ratio.
    """

    t_s: float | None
    ratio: float
    amplitude: float
    baseline_amplitude: float
    omega_rad_s: float | None
    explained_amplitude: float
    ch_pp: float
    excitation_omega_rad_s: float | None
    baseline_source: str
    max_ratio_since_tuning: float
    max_ch_pp_since_tuning: float
    omega_at_max_rad_s: float | None

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready mapping (results.json)."""
        return _clean(asdict(self))


def _clean(mapping: dict[str, object]) -> dict[str, object]:
    """NaN and infinities become None (JSON has neither)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in mapping.items()}


@dataclass(frozen=True)
class QuietResult:
    """The quiet check after a tuning write: the oscillator at 0 while the detector watches.

    Attributes
    ----------
    passed : bool
        No trip over the whole required duration.
    duration_s : float
        ECU time the check watched.
    ch_pp : float
        Ch's largest peak-to-peak in a window during the check (NaN if none analysed).
    ratio : float
        Largest unexplained amplitude over its baseline (0 if none analysed).
    omega_rad_s : float or None
        Frequency of the unexplained line at that ratio.
    reason : str
        One line: why it passed or failed.
    """

    passed: bool
    duration_s: float
    ch_pp: float
    ratio: float
    omega_rad_s: float | None
    reason: str

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready mapping (results.json, per tuning)."""
        return _clean(asdict(self))


def quiet_verdict(
    status: InstabilityStatus, trip: InstabilityTrip | None, duration_s: float, required_s: float
) -> QuietResult:
    """The result of a quiet check.

    Parameters
    ----------
    status : InstabilityStatus
        The detector's status at the end of the check (its figures since the tuning write).
    trip : InstabilityTrip or None
        The trip during the check, if any.
    duration_s : float
        ECU time the check ran.
    required_s : float
        ``stop.quiet_s``.

    Returns
    -------
    QuietResult
    """
    pp = status.max_ch_pp_since_tuning if status.t_s is not None else math.nan
    if trip is not None:
        return QuietResult(False, duration_s, trip.ch_pp, trip.ratio, trip.omega_rad_s,
                           f"quiet check failed after {duration_s:.3g} s: {trip.reason}")
    ratio = status.max_ratio_since_tuning
    omega = status.omega_at_max_rad_s
    if duration_s < required_s - 1e-9:
        return QuietResult(False, duration_s, pp, ratio, omega,
                           f"quiet check cut short after {duration_s:.3g} s of {required_s:.3g} s")
    return QuietResult(True, duration_s, pp, ratio, omega,
                       f"quiet for {duration_s:.3g} s: largest unexplained oscillation {ratio:.2g}x its baseline")
