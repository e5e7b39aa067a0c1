"""The default estimator: least-squares sine fit at the realised oscillator frequency.

Each channel ``x`` (Hw and Ch) is fitted as ``x(t) = c + a cos(w t) + b sin(w t)``
(``+ d t`` with ``drift=True``), ``w = 2 pi / period_s`` from the data, ``t`` counted
from the first sample. The phasor is ``X = a - j b``; the loop is ``L = -C / H``.

Incremental: per oscillator period the estimator keeps the normal-equation sums
(``sum phi phi^T``, ``sum phi x`` for both channels, ``sum x^2``, ``sum x_h x_c``), so
feeding costs O(1) per sample and an estimate over any range of whole periods (after
the transient) is a sum of rows and one small solve.

Uncertainty (95 % CI of gain in dB and phase in degrees), by the delta method on
``ln L = ln C - ln H`` with the 4x4 covariance of ``(a_h, b_h, a_c, b_c)``, which keeps
the correlation of the two channels' noise (in a closed loop the noise in Hw and Ch is
largely the same signal: ``Hw = Ch + osc``):

- ``"white"``: covariance from the residual (co)variances and ``(Phi^T Phi)^{-1}``,
  correct for white noise; t quantile with ``n - p`` degrees of freedom.
- ``"periods"``: covariance from the scatter of the per-period phasors (a local noise
  estimate at the oscillator frequency, right for coloured noise, e.g. noise filtered
  by the loop); t quantile with ``K - 1`` degrees of freedom for ``K`` periods; with a
  single period, the white-noise interval (the only one there is).
- ``"auto"`` (default): ``"periods"`` from 10 periods on (in a closed loop the
  residuals are coloured, and the white-noise interval can be far too narrow: 53 %
  coverage instead of 95 % in ``tests/test_estimation_sinefit.py``'s loop); below 10,
  ``"white"``, unless (from 5 periods) the per-period scatter differs from the white
  prediction beyond chance (two-sided chi-square test at level 1 %). Chosen separately
  for gain and phase. Under white noise both are valid; ``"periods"`` costs a slightly
  wider interval (t quantile with ``K - 1`` dof: +15 % at 10 periods, +4 % at 30).

``"periods"`` is the sandwich clustered by period (each period's share of the
coefficients' error, from its residuals), which equals the per-period phasors' scatter
without transient terms; when ln|L| and arg L scatter alike (F test at 1 %, circular
noise), their variances are pooled, with ``2 (K - 1)`` dof. ``PointEstimate.ci_dof``
gives the dof used. ``ci_lag1_gain`` / ``ci_lag1_phase`` give the lag-1 autocorrelation
of the periods' contributions to ln|L| and arg L (:mod:`benchctl.estimation.serialcorr`:
closed-loop noise can correlate neighbouring periods, which the scatter does not see);
the interval here does not use it, a final adaptive point's reported one does.

Transient terms (``transient_taus_s``): decaying exponentials counted from the first
sample fed (the period switch) are fitted in both channels with the sine, so that a
point can be measured from the switch; per-period responses are corrected by them.

The ratio of two least-squares phasors is unbiased in the log domain for circular noise
(white, or coloured but smooth around ``w``) at any usable SNR, also when the noise of
the two channels is correlated.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

from benchctl.estimation.base import Block, SineEstimator
from benchctl.estimation.serialcorr import lag1_autocorr
from benchctl.estimation.types import Interval, PointEstimate

CI_METHODS = ("auto", "white", "periods")

MIN_PERIODS_TEST = 5
"""``"auto"``: fewest periods for the white-versus-scatter test."""

MIN_PERIODS_SCATTER = 10
"""``"auto"``: from this many periods on the per-period scatter is always used."""

_AUTO_TEST_LEVEL = 0.01
_CHUNK_SAMPLES = 1 << 16
_TRANSIENT_ENERGY = 1e-6
"""A transient regressor whose sum of squares over the fitted range is below this (a
millionth of one sample at its peak) is left out of the fit."""
_CIRCULAR_TEST_LEVEL = 0.01

TRANSIENT_MIN_PERIOD_FACTOR = 2.0
"""Transient terms are fitted only at periods of at least this many times their longest
time constant (2 s with the default 0.1, 0.3, 1 s). At shorter periods the transient
spans several periods and carries the loop's resonant modes, which decaying
exponentials do not fit (the throttle loop at 0.25 s kept -1.9 dB / +4 deg after 4
periods, and the honest interval grew with it), while discarding a whole period costs
little."""
_DB_PER_NEPER = 20.0 / math.log(10.0)


@dataclass(frozen=True)
class _Fit:
    """One global least-squares fit (internal)."""

    n: float
    dof: float
    s_inv_sine: np.ndarray     # (2, 2) block of (Phi^T Phi)^-1 for cosine, sine
    s_inv: np.ndarray          # (Phi^T Phi)^-1 of the active columns
    active: np.ndarray         # indices of the active columns
    beta_h: np.ndarray         # Hw's coefficients of the active columns
    beta_c: np.ndarray
    rh: np.ndarray             # Phi^T yh, Phi^T yc of the active columns
    rc: np.ndarray
    quads: np.ndarray          # sum yh^2, sum yc^2, sum yh yc, n
    gamma: np.ndarray          # (m, 2) transient coefficients (0 for left-out terms)
    transient_terms: int


class SineFitEstimator(SineEstimator):
    """Least-squares fit of offset + sine + cosine (+ drift) on whole periods.

    Parameters
    ----------
    drift : bool
        Also fit a linear drift per channel (for signals that wander slowly).
    ci_method : {"auto", "white", "periods"}
        How the confidence intervals are obtained (see the module docstring).
    ci_level : float
        Confidence level of the intervals, default 0.95.
    transient_taus_s : sequence of float
        Time constants (s) of decaying exponentials ``exp(-(t - t0) / tau)``, ``t0`` the
        first sample fed, fitted with the sine in each channel (the loop's transient
        after a period switch); left out where they carry next to nothing and at
        periods under ``TRANSIENT_MIN_PERIOD_FACTOR`` times the longest. Default none.
    """

    name = "default"

    def __init__(self, *, drift: bool = False, ci_method: str = "auto",
                 ci_level: float = 0.95, transient_taus_s: Sequence[float] = ()) -> None:
        if ci_method not in CI_METHODS:
            raise ValueError(f"ci_method must be one of {CI_METHODS}, not {ci_method!r}")
        if not 0.0 < ci_level < 1.0:
            raise ValueError(f"ci_level must lie in (0, 1), not {ci_level!r}")
        taus = tuple(float(tau) for tau in transient_taus_s)
        if any(not (math.isfinite(tau) and tau > 0.0) for tau in taus):
            raise ValueError(f"transient_taus_s must be positive numbers, not {transient_taus_s!r}")
        self.drift = bool(drift)
        self.ci_method = ci_method
        self.ci_level = float(ci_level)
        self.transient_taus_s = taus
        self._p_base = 4 if self.drift else 3
        self._p = self._p_base + len(taus)
        self._iu, self._ju = np.triu_indices(self._p)
        self._n_unique = self._iu.size
        super().__init__()

    @property
    def models_transient(self) -> bool:
        """Whether the transient terms are fitted: some are given and the period is at
        least ``TRANSIENT_MIN_PERIOD_FACTOR`` times the longest time constant (``True``
        before the first sample)."""
        if not self.transient_taus_s:
            return False
        period_s = self.period_s
        return period_s is None or (
            period_s >= TRANSIENT_MIN_PERIOD_FACTOR * max(self.transient_taus_s))

    # ------------------------------------------------------------------ accumulation

    def _reset_state(self) -> None:
        p, u = self._p, self._n_unique
        self._col_rh = u
        self._col_rc = u + p
        self._col_q = u + 2 * p          # sum yh^2, sum yc^2, sum yh yc
        self._col_n = u + 2 * p + 3
        self._n_cols = u + 2 * p + 4
        self._rows = np.zeros((16, self._n_cols))
        self._t_first = np.full(16, np.nan)
        self._t_last = np.full(16, np.nan)
        self._ref_hw = 0.0
        self._ref_ch = 0.0

    def _feed_block(self, block: Block) -> None:
        if self.samples_seen == block.t_s.size:  # first block: reference levels
            self._ref_hw = float(block.hw[0])
            self._ref_ch = float(block.ch[0])
        for start in range(0, block.t_s.size, _CHUNK_SAMPLES):
            sl = slice(start, start + _CHUNK_SAMPLES)
            self._accumulate(block.t_s[sl], block.hw[sl], block.ch[sl], block.period_index[sl])

    def _accumulate(self, t: np.ndarray, hw: np.ndarray, ch: np.ndarray, k: np.ndarray) -> None:
        period_s, start_s = self.period_s, self.start_time_s
        assert period_s is not None and start_s is not None  # set by feed() before this
        elapsed = t - start_s
        angle = (2.0 * math.pi / period_s) * elapsed
        columns = [np.ones_like(t), np.cos(angle), np.sin(angle)]
        if self.drift:
            columns.append(elapsed / period_s - (k + 0.5))
        columns.extend(np.exp(-elapsed / tau) for tau in self.transient_taus_s)
        phi = np.stack(columns, axis=1)
        yh = hw - self._ref_hw
        yc = ch - self._ref_ch
        products = np.empty((t.size, self._n_cols))
        products[:, :self._n_unique] = phi[:, self._iu] * phi[:, self._ju]
        products[:, self._col_rh:self._col_rc] = phi * yh[:, None]
        products[:, self._col_rc:self._col_q] = phi * yc[:, None]
        products[:, self._col_q] = yh * yh
        products[:, self._col_q + 1] = yc * yc
        products[:, self._col_q + 2] = yh * yc
        products[:, self._col_n] = 1.0
        starts = np.concatenate(([0], np.flatnonzero(np.diff(k)) + 1))
        sums = np.add.reduceat(products, starts, axis=0)
        ks = k[starts]
        self._ensure_capacity(int(ks[-1]) + 1)
        new = self._rows[ks, self._col_n] == 0.0
        self._t_first[ks[new]] = t[starts[new]]
        self._rows[ks] += sums
        ends = np.concatenate((starts[1:], [t.size])) - 1
        self._t_last[ks] = t[ends]

    def _ensure_capacity(self, size: int) -> None:
        if size <= self._rows.shape[0]:
            return
        capacity = max(size, 2 * self._rows.shape[0])
        rows = np.zeros((capacity, self._n_cols))
        rows[: self._rows.shape[0]] = self._rows
        self._rows = rows
        for name in ("_t_first", "_t_last"):
            old = getattr(self, name)
            grown = np.full(capacity, np.nan)
            grown[: old.size] = old
            setattr(self, name, grown)

    # ------------------------------------------------------------------ fits

    def _normal_matrices(self, rows: np.ndarray) -> np.ndarray:
        """Full ``(K, p, p)`` matrices ``sum phi phi^T`` from the unique entries."""
        p = self._p
        s = np.zeros((rows.shape[0], p, p))
        s[:, self._iu, self._ju] = rows[:, :self._n_unique]
        s[:, self._ju, self._iu] = rows[:, :self._n_unique]
        return s

    def _period_fits(self, first: int, stop: int, gamma: np.ndarray | None = None):
        """Per-period phasors ``(K, 4)`` = (a_h, b_h, a_c, b_c), NaN for thin periods.

        Each period is fitted with the base regressors (offset, cosine, sine, drift) on
        the data less the transient terms ``gamma`` (shape ``(m, 2)``: per transient
        regressor, Hw's and Ch's coefficient) of a global fit, if given.
        """
        rows = self._rows[first:stop]
        b = self._p_base
        phasors = np.full((rows.shape[0], 4), np.nan)
        ok = rows[:, self._col_n] >= b + 2
        if np.any(ok):
            s = self._normal_matrices(rows[ok])
            rhs = np.stack((rows[ok, self._col_rh:self._col_rc],
                            rows[ok, self._col_rc:self._col_q]), axis=2)
            if gamma is not None and gamma.size:
                rhs = rhs - s[:, :, b:] @ gamma
            s, rhs = s[:, :b, :b], rhs[:, :b]
            try:
                beta = np.linalg.solve(s, rhs)
            except np.linalg.LinAlgError:
                beta = np.linalg.pinv(s, hermitian=True) @ rhs
            phasors[ok] = np.stack((beta[:, 1, 0], beta[:, 2, 0],
                                    beta[:, 1, 1], beta[:, 2, 1]), axis=1)
        return phasors

    def period_responses(self) -> np.ndarray:
        """``L`` from each complete period alone (complex; NaN for thin periods).

        With transient regressors, each period's data is first corrected by the
        transient terms of the global fit over all complete periods.
        """
        complete = self.periods_complete
        gamma = None
        if self.models_transient and complete > 0:
            fit = self._global_fit(0, complete)
            gamma = None if fit is None else fit.gamma
        phasors = self._period_fits(0, complete, gamma)
        hw = phasors[:, 0] - 1j * phasors[:, 1]
        ch = phasors[:, 2] - 1j * phasors[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return -ch / hw

    def _global_sums(self, first: int, stop: int):
        """Normal matrix, right-hand sides and sums over periods ``[first, stop)``."""
        rows = self._rows[first:stop]
        if not self.drift:
            total = rows.sum(axis=0)
            return (self._normal_matrices(total[None])[0], total[self._col_rh:self._col_rc],
                    total[self._col_rc:self._col_q], total[self._col_q:])
        # drift regressor stored per period as (t/T - (k + 0.5)); shift to a common origin
        shift = np.arange(first, stop) + 0.5 - 0.5 * (first + stop)
        a = np.broadcast_to(np.eye(self._p), (rows.shape[0], self._p, self._p)).copy()
        a[:, 3, 0] = shift
        s = np.einsum("kij,kjl,kml->im", a, self._normal_matrices(rows), a)
        rh = np.einsum("kij,kj->i", a, rows[:, self._col_rh:self._col_rc])
        rc = np.einsum("kij,kj->i", a, rows[:, self._col_rc:self._col_q])
        return s, rh, rc, rows[:, self._col_q:].sum(axis=0)

    def _global_fit(self, first: int, stop: int) -> _Fit | None:
        """Least squares over periods ``[first, stop)``.

        Transient regressors carrying next to nothing in the range (energy under
        ``_TRANSIENT_ENERGY`` of a sample's) are left out; the rest is solved with the
        columns scaled to unit norm and a pseudo-inverse (the exponentials of a bank
        are nearly collinear; only the sine coefficients matter).
        """
        counts = self._rows[first:stop, self._col_n]
        n = float(counts.sum())
        s, rh, rc, quads = self._global_sums(first, stop)
        b = self._p_base
        diag = np.diag(s)
        active = np.ones(self._p, dtype=bool)
        active[b:] = (diag[b:] > _TRANSIENT_ENERGY) & self.models_transient
        idx = np.flatnonzero(active)
        if n < idx.size + 1:
            return None
        sa = s[np.ix_(idx, idx)]
        scale = 1.0 / np.sqrt(np.maximum(np.diag(sa), 1e-300))
        try:
            s_inv = scale[:, None] * np.linalg.pinv(sa * scale[:, None] * scale[None, :],
                                                    rcond=1e-12, hermitian=True) * scale[None, :]
        except np.linalg.LinAlgError:
            return None
        beta_h, beta_c = s_inv @ rh[idx], s_inv @ rc[idx]
        gamma = np.zeros((self._p - b, 2))
        gamma[active[b:]] = np.stack((beta_h[b:], beta_c[b:]), axis=1)
        rank = int(np.linalg.matrix_rank(sa * scale[:, None] * scale[None, :], tol=1e-10))
        return _Fit(n=n, dof=n - rank, s_inv_sine=s_inv[1:3, 1:3], s_inv=s_inv, active=idx,
                    beta_h=beta_h, beta_c=beta_c,
                    rh=rh[idx], rc=rc[idx], quads=quads, gamma=gamma,
                    transient_terms=int(active[b:].sum()))

    def _period_scores(self, first: int, stop: int, fit: _Fit) -> np.ndarray:
        """Each period's share of the error of (a_h, b_h, a_c, b_c), ``(K, 4)``.

        ``S^-1 Phi_k^T e_k`` (rows of the cosine and sine coefficients) with ``e_k`` the
        period's residuals: the global coefficients' error is their sum, so
        ``sum_k d_k d_k^T K / (K - 1)`` estimates their covariance for noise that is
        independent from period to period, coloured within a period or not (the
        sandwich, clustered by period). With no transient terms, one sample pattern per
        period and no drift it is the per-period phasors' scatter / K; with transient
        terms it also carries what they take from the first periods.
        """
        rows = self._rows[first:stop]
        keep = rows[:, self._col_n] > 0
        rows = rows[keep]
        mats = self._normal_matrices(rows)
        rh = rows[:, self._col_rh:self._col_rc]
        rc = rows[:, self._col_rc:self._col_q]
        if self.drift:
            shift = (np.arange(first, stop) + 0.5 - 0.5 * (first + stop))[keep]
            a = np.broadcast_to(np.eye(self._p), (rows.shape[0], self._p, self._p)).copy()
            a[:, 3, 0] = shift
            mats = np.einsum("kij,kjl,kml->kim", a, mats, a)
            rh = np.einsum("kij,kj->ki", a, rh)
            rc = np.einsum("kij,kj->ki", a, rc)
        idx = fit.active
        mats = mats[:, idx][:, :, idx]
        gh = rh[:, idx] - mats @ fit.beta_h
        gc = rc[:, idx] - mats @ fit.beta_c
        rows_sine = fit.s_inv[1:3]            # (2, pa)
        return np.concatenate((gh @ rows_sine.T, gc @ rows_sine.T), axis=1)

    def estimate(self, first_period: int = 0, stop_period: int | None = None
                 ) -> PointEstimate | None:
        first = max(int(first_period), 0)
        stop = self._stop(stop_period)
        if stop <= first:
            return None
        counts = self._rows[first:stop, self._col_n]
        n = float(counts.sum())
        if n < self._p_base + 1:
            return None
        fit = self._global_fit(first, stop)
        if fit is None:
            return None
        beta_h, beta_c = fit.beta_h, fit.beta_c
        rh, rc = fit.rh, fit.rc
        yy_h, yy_c, yy_hc, _ = fit.quads
        hw = complex(beta_h[1], -beta_h[2])
        ch = complex(beta_c[1], -beta_c[2])
        used = np.flatnonzero(counts > 0) + first
        period_s = self.period_s
        assert period_s is not None  # a period was fed
        omega = 2.0 * math.pi / period_s
        gaps = self.gaps_in(first, stop)
        base: dict[str, Any] = dict(period_s=period_s, omega_rad_s=omega, periods_used=int(used.size),
                    samples_used=int(n), settled=False,
                    t_start_s=float(self._t_first[used[0]]), t_end_s=float(self._t_last[used[-1]]),
                    gaps=gaps, estimator=self.name, first_period=first)
        notes = self.data_notes(first, stop)
        if fit.transient_terms:
            notes.append(f"transient modelled ({fit.transient_terms} decaying term(s))")
        if abs(hw) == 0.0 or not math.isfinite(abs(hw)):
            return PointEstimate(gain=math.nan, gain_db=math.nan, phase_deg=math.nan,
                                 gain_db_ci=None, phase_deg_ci=None,
                                 reason="; ".join(["Hw has no component at the oscillator "
                                                   "frequency"] + notes), **base)
        loop = -ch / hw
        gain = abs(loop)
        gain_db = _DB_PER_NEPER * math.log(gain) if gain > 0 else -math.inf
        phase_deg = math.degrees(math.atan2(loop.imag, loop.real))
        dof = fit.dof
        noise = np.array([[yy_h - beta_h @ rh, yy_hc - beta_c @ rh],
                          [yy_hc - beta_c @ rh, yy_c - beta_c @ rc]]) / max(dof, 1.0)
        noise[0, 0], noise[1, 1] = max(noise[0, 0], 0.0), max(noise[1, 1], 0.0)
        jac = _log_ratio_jacobian(hw, ch)
        cov_white = np.kron(noise, fit.s_inv_sine)
        var_white = np.einsum("ij,jk,ik->i", jac, cov_white, jac)
        scores = self._period_scores(first, stop, fit)
        k_local = scores.shape[0]
        var_local = None
        if k_local >= 2:
            cov_local = scores.T @ scores * (k_local / (k_local - 1.0))
            var_local = np.einsum("ij,jk,ik->i", jac, cov_local, jac)
        # the periods' contributions to ln|L| and arg L, in time order: their lag-1
        # autocorrelation (closed-loop noise coloured within one period's band)
        lag1 = lag1_autocorr(scores @ jac.T)
        half, methods, dofs = self._half_widths(var_white, dof, var_local, k_local)
        gain_ci = None if half[0] is None else Interval(gain_db - _DB_PER_NEPER * half[0],
                                                        gain_db + _DB_PER_NEPER * half[0])
        phase_ci = None if half[1] is None else Interval(phase_deg - math.degrees(half[1]),
                                                         phase_deg + math.degrees(half[1]))
        method = methods[0] if methods[0] == methods[1] else "/".join(methods)
        return PointEstimate(gain=gain, gain_db=gain_db, phase_deg=phase_deg,
                             gain_db_ci=gain_ci, phase_deg_ci=phase_ci, reason="; ".join(notes),
                             snr_hw_db=_snr_db(hw, noise[0, 0]), snr_ch_db=_snr_db(ch, noise[1, 1]),
                             ci_method=method, ci_dof=min(dofs),
                             ci_lag1_gain=None if lag1 is None else float(lag1[0]),
                             ci_lag1_phase=None if lag1 is None else float(lag1[1]), **base)

    def _half_widths(self, var_white: np.ndarray, dof: float, var_local: np.ndarray | None,
                     k_local: int) -> tuple[list[float | None], list[str], list[float]]:
        """CI half-widths of (ln|L|, arg L) in nepers / radians, the method and the
        degrees of freedom of each."""
        p = 0.5 + 0.5 * self.ci_level
        q_white = float(special.stdtrit(dof, p)) if dof >= 1 else math.nan
        q_local = float(special.stdtrit(k_local - 1, p)) if k_local >= 2 else math.nan
        dof_local = float(k_local - 1)
        bounds = None
        always_local = self.ci_method == "periods" or (
            self.ci_method == "auto" and k_local >= MIN_PERIODS_SCATTER)
        if self.ci_method == "auto" and MIN_PERIODS_TEST <= k_local < MIN_PERIODS_SCATTER:
            # chi-square quantiles at level/2 and 1 - level/2 (chdtri inverts the survival)
            bounds = special.chdtri(k_local - 1, [1.0 - 0.5 * _AUTO_TEST_LEVEL,
                                                  0.5 * _AUTO_TEST_LEVEL]) / (k_local - 1)
        if var_local is not None and k_local >= 2 and _circular(var_local, k_local):
            # circular noise: ln|L| and arg L have one variance; pooling doubles the dof
            var_local = np.full(2, 0.5 * float(var_local[0] + var_local[1]))
            dof_local = 2.0 * (k_local - 1)
            q_local = float(special.stdtrit(dof_local, p))
        half: list[float | None] = []
        methods: list[str] = []
        dofs: list[float] = []
        for i in range(2):
            use_local = always_local and var_local is not None  # one period: white only
            if bounds is not None and var_local is not None:
                if var_white[i] > 0.0:
                    ratio = var_local[i] / var_white[i]
                    use_local = not bounds[0] <= ratio <= bounds[1]
                else:
                    use_local = var_local[i] > 0.0
            if use_local:
                value = (q_local * math.sqrt(max(var_local[i], 0.0))
                         if var_local is not None else math.nan)
            else:
                value = q_white * math.sqrt(max(var_white[i], 0.0))
            half.append(value if math.isfinite(value) else None)
            methods.append("periods" if use_local else "white")
            dofs.append(dof_local if use_local else float(dof))
        return half, methods, dofs


def _circular(var_local: np.ndarray, k_local: int) -> bool:
    """Whether the per-period scatter of ln|L| and arg L is consistent with one variance
    (two-sided F test, ``K - 1`` and ``K - 1`` dof, level 1 %)."""
    g, ph = float(var_local[0]), float(var_local[1])
    if not (g > 0.0 and ph > 0.0):
        return False
    dof = k_local - 1
    low = special.fdtri(dof, dof, 0.5 * _CIRCULAR_TEST_LEVEL)
    return bool(low <= g / ph <= 1.0 / low)


def _log_ratio_jacobian(hw: complex, ch: complex) -> np.ndarray:
    """Rows d(ln|L|), d(arg L) with respect to (a_h, b_h, a_c, b_c); phasor = a - j b."""
    inv_h, inv_c = 1.0 / hw, 1.0 / ch
    ph, qh, pc, qc = inv_h.real, inv_h.imag, inv_c.real, inv_c.imag
    return np.array([[-ph, -qh, pc, qc],
                     [-qh, ph, qc, -pc]])


def _snr_db(phasor: complex, noise_var: float) -> float | None:
    """Sine power ``|X|^2 / 2`` over noise variance, in dB."""
    power = 0.5 * abs(phasor) ** 2
    if noise_var <= 0.0 or power <= 0.0:
        return None
    return 10.0 * math.log10(power / noise_var)
