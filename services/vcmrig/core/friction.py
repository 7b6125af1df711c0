r"""Friction characterisation maths (paper §II, Fig. 2): breakaway ramp and velocity sweep.

Two experiments, both planned and analysed here; the runtime only executes them.

Breakaway (open loop)
    A slow command ramp :math:`u(t) = \pm\alpha t` is applied with the loop open until the axis
    starts to move. The command at motion onset gives the breakaway force
    :math:`F_s = K_aK_f\,u_{onset}` (the paper calls this the Coulomb level; with stiction it is
    the *static* level, :math:`F_s \ge F_c`).

    Onset detection (:class:`OnsetDetector`): the rest position :math:`y_0` is the median of the
    first ``n_ref`` samples; onset is confirmed when :math:`|y - y_0| >` ``threshold`` (e.g. three
    encoder counts) for ``persist`` consecutive samples, so a single noise spike cannot trigger it.
    The onset sample is then walked back to the last sample within ``rest_band`` of :math:`y_0`.

    Because the axis must travel the threshold before it is seen, the command at detection is
    biased high by roughly :math:`\alpha\,(T_m + \sqrt{2c\,\delta/(K_aK_f\alpha)})`. With ``Tm``
    given, :func:`detect_breakaway` removes that bias by fitting the exact post-onset response
    of :math:`m\ddot x + c\dot x = K_aK_f u - F_c` to the first samples of motion:

    .. math::

        x(t) - y_0 = \pm\bigl[A\,\phi_r(t - t_0) + B\,\phi_s(t - t_0)\bigr]_{t > t_0},\quad
        \phi_s(\tau) = \tau - T_m(1 - e^{-\tau/T_m}),\quad
        \phi_r(\tau) = \tfrac12\tau^2 - T_m\tau + T_m^2(1 - e^{-\tau/T_m}),

    where :math:`A \ge 0` is the ramp term (net force growing linearly; :math:`A = K\alpha` when
    the nominal K is given, recommended) and :math:`B \ge 0` the step term (stiction drop
    :math:`F_s - F_c`), linear given the onset time :math:`t_0`, which is found by a grid +
    golden-section search. :math:`u_{onset}` is the command of the sample boundary at or just
    before :math:`t_0`.

    Observability: with stiction the axis jumps away and the onset is sharp. Without stiction it
    creeps (:math:`x \propto (t-t_0)^2`) and :math:`t_0` is determined only to a few ms, i.e.
    to :math:`\alpha\cdot` (a few ms) in command: choose the ramp rate accordingly (reaching
    the breakaway level after ≳ 0.5 s keeps the error below 2 % in the tests).

Viscous (closed loop, constant velocities)
    For each constant-velocity run the steady-state window gives a point
    :math:`(\bar v, \bar u)` (:func:`steady_state_point`). In steady state
    :math:`K_aK_f\bar u = F_c\,\mathrm{sign}(\bar v) + c\,\bar v` with the *total* damping
    :math:`c = b + K_aK_fK_{bemf}`: the amplifier's voltage drive sees the back-emf, so the slope
    of force-vs-velocity is :math:`c`, not :math:`b`. :func:`fit_friction` fits, by least squares,

    .. math::

        F_i = K_aK_f\bar u_i = F_{c+}[\bar v_i > 0] - F_{c-}[\bar v_i < 0] + c\,\bar v_i

    jointly (shared slope) and per direction, and returns :math:`b = c - K_aK_fK_{bemf}`.
    Conditioning warning (NOTES §1): when back-emf dominates, :math:`\delta b/b \approx
    (c/b)\,\delta c/c` and any error in :math:`K_{bemf}` enters *b* amplified by
    :math:`K_aK_fK_{bemf}/b` (20× for the default rig). The standard errors are reported.

Pure module: numpy and math only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vcmrig.core._checks import positive as _positive

FloatArray = NDArray[np.float64]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


# ============================================================================================
# Breakaway experiment
# ============================================================================================
def breakaway_ramp(
    u_rate: float, u_max: float, T: float, direction: int = 1, pre_samples: int = 50
) -> FloatArray:
    r"""Open-loop command sequence of a breakaway experiment.

    ``pre_samples`` zeros (time to measure the rest position) followed by the ramp
    :math:`u_j = \pm\min(\alpha (j - n_{pre} + 1) T,\ u_{max})` up to and including the first
    sample at :math:`\pm u_{max}`. The runtime applies ``u[j]`` over :math:`[t_j, t_{j+1})`, feeds
    every ``y`` to an :class:`OnsetDetector`, and should stop the ramp (command 0 or close the
    loop) a few tens of samples after the detector fires; those post-onset samples are what
    :func:`detect_breakaway` fits.

    Parameters
    ----------
    u_rate : float
        Ramp rate :math:`\alpha` [V/s], ``> 0``. Slower is more accurate: the uncorrected
        detection bias is about :math:`\alpha(T_m + \sqrt{2c\delta/(K_aK_f\alpha)})`.
    u_max : float
        Largest command magnitude [V], ``> 0``.
    T : float
        Sample period [s].
    direction : {+1, -1}
        Ramp sign.
    pre_samples : int
        Leading zero samples, ``>= 0``.

    Returns
    -------
    numpy.ndarray
        Commands [V], shape ``(pre_samples + n_ramp,)``.

    Raises
    ------
    ValueError
        Non-positive rate, limit or period, a bad direction, or a ramp longer than 10^7 samples.
    """
    u_rate = _positive("u_rate", u_rate)
    u_max = _positive("u_max", u_max)
    T = _positive("T", T)
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    if pre_samples < 0:
        raise ValueError(f"pre_samples must be >= 0, got {pre_samples}")
    n_ramp = math.ceil(u_max / (u_rate * T) - 1e-9)
    if n_ramp > 10_000_000:
        raise ValueError(f"ramp would take {n_ramp} samples; raise u_rate or lower u_max")
    ramp = np.minimum(u_rate * T * np.arange(1, n_ramp + 1), u_max)
    return np.concatenate([np.zeros(pre_samples), direction * ramp])


class OnsetDetector:
    """Online motion-onset detector, used identically by the runtime and the offline analysis.

    Parameters
    ----------
    threshold : float
        Displacement [m] from the rest position that counts as motion (e.g. 3 encoder counts).
    n_ref : int
        Number of initial samples whose median is the rest position :math:`y_0`.
    persist : int
        Consecutive samples beyond ``threshold`` needed to confirm onset (noise robustness).

    Attributes
    ----------
    y0 : float
        Rest position [m] (NaN until ``n_ref`` samples were seen).
    onset_index : int or None
        Index of the first sample of the confirming run (None until confirmed).
    detected : bool
        True once onset is confirmed.
    direction : int
        Sign of the displacement at onset (0 before).
    """

    def __init__(self, threshold: float, n_ref: int = 10, persist: int = 3) -> None:
        self.threshold = _positive("threshold", threshold)
        if n_ref < 1 or persist < 1:
            raise ValueError(f"n_ref and persist must be >= 1, got {n_ref}, {persist}")
        self.n_ref = int(n_ref)
        self.persist = int(persist)
        self._ref: list[float] = []
        self.y0 = math.nan
        self.onset_index: int | None = None
        self.detected = False
        self.direction = 0
        self._run = 0
        self._run_sign = 0
        self._n = 0

    def update(self, y: float) -> bool:
        """Feed the next measurement ``y`` [m]; return True once onset is confirmed."""
        i = self._n
        self._n += 1
        if self.detected:
            return True
        if i < self.n_ref:
            self._ref.append(float(y))
            if i == self.n_ref - 1:
                self.y0 = float(np.median(self._ref))
            return False
        d = y - self.y0
        sign = 1 if d > 0.0 else -1
        if abs(d) > self.threshold:
            if self._run and sign == self._run_sign:
                self._run += 1
            else:
                self._run = 1
                self._run_sign = sign
            if self._run >= self.persist:
                self.detected = True
                self.onset_index = i - self.persist + 1
                self.direction = sign
                return True
        else:
            self._run = 0
        return False


@dataclass(frozen=True, slots=True)
class BreakawayOnset:
    """Motion onset found in one open-loop ramp record.

    Attributes
    ----------
    direction : int
        +1 or −1 (direction of motion).
    index_detect : int
        First sample of the confirming run beyond the threshold.
    index_rest : int
        Last sample within ``rest_band`` of the rest position before detection.
    y0 : float
        Rest position [m].
    u_detect : float
        Command applied at ``index_detect`` [V] (biased high; reference only).
    u_rest : float
        Command applied over the last rest interval (crude onset estimate) [V].
    t_onset : float
        Onset time [s] (fitted when ``refined``, else ``t[index_rest]``).
    u_onset : float
        Command at onset [V] — the result (fitted when ``refined``, else ``u_rest``).
    refined : bool
        True when the model fit succeeded and was used.
    fit_rms : float
        RMS residual [m] of the onset fit (NaN when not refined).
    stiction_step : float
        Fitted step coefficient B [m/s] (displacement-rate jump at onset; ≈ (Fs−Fc)/c).
    """

    direction: int
    index_detect: int
    index_rest: int
    y0: float
    u_detect: float
    u_rest: float
    t_onset: float
    u_onset: float
    refined: bool
    fit_rms: float
    stiction_step: float


def _onset_basis(tau: FloatArray, Tm: float) -> tuple[FloatArray, FloatArray]:
    """Ramp and step responses of the lag-integrator for ``tau >= 0`` (zero for tau < 0)."""
    tp = np.maximum(tau, 0.0)
    em1 = -np.expm1(-tp / Tm)  # 1 - exp(-tau/Tm)
    step = tp - Tm * em1
    ramp = 0.5 * tp * tp - Tm * tp + Tm * Tm * em1
    return ramp, step


def _fit_onset(
    t0: float, t: FloatArray, d: FloatArray, Tm: float, A: float | None
) -> tuple[float, float, float]:
    """Non-negative LS of ``d ≈ A·ramp + B·step`` for a given onset; returns (sse, A, B).

    With ``A`` given (known ramp response ``K·alpha``) only ``B >= 0`` is fitted.
    """
    ramp, step = _onset_basis(t - t0, Tm)
    if A is not None:
        res = d - A * ramp
        nn = float(step @ step)
        B = max(float(step @ res) / nn, 0.0) if nn > 0.0 else 0.0
        r = res - B * step
        return float(r @ r), A, B
    X = np.column_stack([ramp, step])
    best = (math.inf, 0.0, 0.0)
    coef, *_ = np.linalg.lstsq(X, d, rcond=None)
    candidates = []
    if coef[0] >= 0.0 and coef[1] >= 0.0:
        candidates.append((float(coef[0]), float(coef[1])))
    for j in (0, 1):
        col = X[:, j]
        nn = float(col @ col)
        c = max(float(col @ d) / nn, 0.0) if nn > 0.0 else 0.0
        candidates.append((c, 0.0) if j == 0 else (0.0, c))
    for a_, b_ in candidates:
        r = d - a_ * ramp - b_ * step
        sse = float(r @ r)
        if sse < best[0]:
            best = (sse, a_, b_)
    return best


def detect_breakaway(
    t: ArrayLike,
    u: ArrayLike,
    y: ArrayLike,
    threshold: float,
    *,
    n_ref: int = 10,
    persist: int = 3,
    rest_band: float | None = None,
    Tm: float | None = None,
    K: float | None = None,
    fit_span: float | None = None,
) -> BreakawayOnset:
    r"""Find motion onset in an open-loop ramp record and the command at onset.

    Parameters
    ----------
    t : array_like
        Sample times [s] (uniform).
    u : array_like
        Commands [V]; ``u[j]`` applied over :math:`[t_j, t_{j+1})` (CONTRACTS.md).
    y : array_like
        Measured positions [m]; ``y[j]`` at :math:`t_j`.
    threshold : float
        Motion threshold [m] (e.g. 3 encoder counts).
    n_ref, persist : int
        See :class:`OnsetDetector`.
    rest_band : float, optional
        Band [m] around :math:`y_0` counted as still at rest when walking back from the
        detection (default ``threshold/3``).
    Tm : float, optional
        Mechanical time constant [s]; enables the bias-free onset fit (module docstring).
    K : float, optional
        Velocity gain [m/s/V] (nominal is fine); fixes the ramp term :math:`A = K\alpha` of the
        fit (α = ramp rate measured from ``u``), which removes its trade-off against the
        stiction step B and the onset time. Recommended; used only with ``Tm``.
    fit_span : float, optional
        Fit the samples up to this displacement [m] (default ``10·threshold``).

    Returns
    -------
    BreakawayOnset

    Raises
    ------
    ValueError
        Mismatched or too short arrays, or no motion detected.
    """
    ta = np.asarray(t, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if not (ta.shape == ua.shape == ya.shape) or ta.ndim != 1:
        raise ValueError("t, u, y must be 1-D arrays of equal length")
    if ta.size < n_ref + persist:
        raise ValueError(f"record too short ({ta.size} samples)")
    det = OnsetDetector(threshold, n_ref, persist)
    for yj in ya.tolist():
        if det.update(yj):
            break
    if det.onset_index is None:
        raise ValueError(
            f"no motion detected: |y - y0| never exceeded {threshold:g} m for {persist} samples"
        )
    i_det = det.onset_index
    band = threshold / 3.0 if rest_band is None else float(rest_band)
    y0 = det.y0
    s = det.direction
    i_rest = i_det - 1
    while i_rest > n_ref and abs(ya[i_rest] - y0) > band:
        i_rest -= 1
    u_rest = float(ua[i_rest])
    result = BreakawayOnset(
        direction=s,
        index_detect=i_det,
        index_rest=i_rest,
        y0=y0,
        u_detect=float(ua[i_det]),
        u_rest=u_rest,
        t_onset=float(ta[i_rest]),
        u_onset=u_rest,
        refined=False,
        fit_rms=math.nan,
        stiction_step=math.nan,
    )
    if Tm is None:
        return result
    Tm = _positive("Tm", Tm)
    span = 10.0 * threshold if fit_span is None else _positive("fit_span", fit_span)
    dt = float(np.median(np.diff(ta)))
    disp = s * (ya - y0)
    beyond = np.nonzero(disp[i_det:] > span)[0]
    i_end = i_det + (int(beyond[0]) if beyond.size else ya.size - 1 - i_det)
    # Start the fit well before the candidate onset so the flat part constrains t0. A slow creep
    # (x ~ tau^2) is still below the rest band long after the true onset: go back 4x the time it
    # took from the rest band to the threshold.
    back = max(20, math.ceil(4.0 * Tm / dt), 4 * (i_det - i_rest))
    i_start = max(n_ref, i_rest - back)
    if i_end - i_start < 8:
        return result
    tf = ta[i_start : i_end + 1]
    df = disp[i_start : i_end + 1]
    A: float | None = None
    if K is not None:
        alpha = abs(float(ua[i_end] - ua[i_start])) / float(ta[i_end] - ta[i_start])
        A = _positive("K", K) * alpha
    lo, hi = float(ta[i_start]), float(ta[i_det])
    grid = np.linspace(lo, hi, max(40, 4 * (i_det - i_start)))
    sses = [_fit_onset(float(g), tf, df, Tm, A)[0] for g in grid]
    ib = int(np.argmin(sses))
    a, b = float(grid[max(ib - 1, 0)]), float(grid[min(ib + 1, grid.size - 1)])
    # golden-section refinement on [a, b]
    c1 = b - _GOLDEN * (b - a)
    c2 = a + _GOLDEN * (b - a)
    f1 = _fit_onset(c1, tf, df, Tm, A)[0]
    f2 = _fit_onset(c2, tf, df, Tm, A)[0]
    for _ in range(60):
        if f1 < f2:
            b, c2, f2 = c2, c1, f1
            c1 = b - _GOLDEN * (b - a)
            f1 = _fit_onset(c1, tf, df, Tm, A)[0]
        else:
            a, c1, f1 = c1, c2, f2
            c2 = a + _GOLDEN * (b - a)
            f2 = _fit_onset(c2, tf, df, Tm, A)[0]
    t0 = 0.5 * (a + b)
    sse, _A, B = _fit_onset(t0, tf, df, Tm, A)
    # Command at onset: breakaway happens at a sample boundary (the command is constant within a
    # period). A staircase ramp starting at a boundary acts like a continuous ramp starting half
    # a period later, a stiction step right at it: take the boundary at or just before t0.
    j0 = int(np.clip(math.floor((t0 - float(ta[0])) / dt + 0.25), 0, ua.size - 1))
    return replace(
        result,
        t_onset=t0,
        u_onset=float(ua[j0]),
        refined=True,
        fit_rms=math.sqrt(sse / tf.size),
        stiction_step=float(B),
    )


def breakaway_from_servo_ramp(
    k: ArrayLike,
    y: ArrayLike,
    u_cmd: ArrayLike,
    T: float,
    threshold: float,
    *,
    Tm: float | None = None,
    K: float | None = None,
) -> BreakawayOnset:
    r"""Motion onset in an open-loop ramp run by the servo (``openloop`` state).

    The servo's record has the runtime's timing (CONTRACTS.md): :math:`y_j` is measured at
    sample :math:`k_j` and the command :math:`u_j` computed there is applied over
    :math:`[t_{j+1}, t_{j+2})`. This shifts the commands onto the plant's timing, the one
    before the first extrapolated linearly (:math:`2u_0 - u_1`, the ramp's previous step), and
    calls :func:`detect_breakaway`.

    Parameters
    ----------
    k : array_like
        Sample indices; consecutive (a record with a gap is refused: the onset fit and the
        command at onset index the samples by time).
    y : array_like
        Measured positions [m].
    u_cmd : array_like
        Commands computed at each sample [V].
    T : float
        Sample period [s].
    threshold, Tm, K
        See :func:`detect_breakaway`.
    """
    ka = np.asarray(k, dtype=np.float64)
    ua = np.asarray(u_cmd, dtype=np.float64)
    if ua.ndim != 1 or ua.size < 2 or ka.shape != ua.shape:
        raise ValueError("k and u_cmd must be 1-D arrays of equal length >= 2")
    steps = np.diff(ka)
    if np.any(steps != 1):
        bad = int(np.count_nonzero(steps != 1))
        raise ValueError(
            f"sample indices are not consecutive ({bad} gap(s), {int(np.sum(steps) - steps.size)}"
            " samples missing): the onset and its command need every sample"
        )
    u_applied = np.concatenate([[2.0 * ua[0] - ua[1]], ua[:-1]])
    return detect_breakaway((ka - ka[0]) * T, u_applied, y, threshold, Tm=Tm, K=K)


@dataclass(frozen=True, slots=True)
class BreakawayResult:
    """Breakaway levels in both directions (magnitudes).

    Attributes
    ----------
    force_pos, force_neg : float
        Breakaway force [N], :math:`K_aK_f|u_{onset}|`.
    volts_pos, volts_neg : float
        Breakaway command magnitude [V].
    onset_pos, onset_neg : BreakawayOnset
        Details of each direction.
    """

    force_pos: float
    force_neg: float
    volts_pos: float
    volts_neg: float
    onset_pos: BreakawayOnset
    onset_neg: BreakawayOnset


def breakaway_levels(
    onset_pos: BreakawayOnset, onset_neg: BreakawayOnset, Ka: float, Kf: float
) -> BreakawayResult:
    """Combine the two ramp analyses into forces :math:`F = K_aK_f|u_{onset}|`.

    Parameters
    ----------
    onset_pos, onset_neg : BreakawayOnset
        Results of :func:`detect_breakaway` for the positive and the negative ramp.
    Ka : float
        Amplifier gain [A/V].
    Kf : float
        Force constant [N/A].

    Returns
    -------
    BreakawayResult

    Raises
    ------
    ValueError
        If the onsets do not move in the +/− directions respectively.
    """
    if onset_pos.direction != 1 or onset_neg.direction != -1:
        raise ValueError(
            f"expected a positive and a negative onset, got directions "
            f"{onset_pos.direction}, {onset_neg.direction}"
        )
    kakf = _positive("Ka", Ka) * _positive("Kf", Kf)
    vp = abs(onset_pos.u_onset)
    vn = abs(onset_neg.u_onset)
    return BreakawayResult(kakf * vp, kakf * vn, vp, vn, onset_pos, onset_neg)


# ============================================================================================
# Viscous experiment
# ============================================================================================
@dataclass(frozen=True, slots=True)
class VelocityPoint:
    """Steady-state result of one constant-velocity run.

    Attributes
    ----------
    velocity : float
        Least-squares slope of ``y`` over the window [m/s].
    u_mean : float
        Mean command over the window [V].
    u_std : float
        Standard deviation of the command over the window [V].
    n : int
        Number of samples in the window.
    """

    velocity: float
    u_mean: float
    u_std: float
    n: int


def steady_state_point(
    t: ArrayLike, y: ArrayLike, u: ArrayLike, t_start: float, t_end: float
) -> VelocityPoint:
    r"""Mean velocity and mean command over the steady-state window ``[t_start, t_end]``.

    The velocity is the LS slope of ``y(t)`` (robust to white position noise, unlike finite
    differences); the command mean uses the samples whose hold interval
    :math:`[t_j, t_{j+1})` lies within the window.

    Parameters
    ----------
    t : array_like
        Sample times [s].
    y : array_like
        Measured positions [m] at ``t``.
    u : array_like
        Commands [V]; ``u[j]`` applied over :math:`[t_j, t_{j+1})`.
    t_start, t_end : float
        Window [s] (same time base as ``t``).

    Returns
    -------
    VelocityPoint

    Raises
    ------
    ValueError
        Mismatched arrays or fewer than 3 samples in the window.
    """
    ta = np.asarray(t, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    if not (ta.shape == ya.shape == ua.shape) or ta.ndim != 1:
        raise ValueError("t, y, u must be 1-D arrays of equal length")
    sel = (ta >= t_start) & (ta <= t_end)
    n = int(sel.sum())
    if n < 3:
        raise ValueError(f"only {n} samples in window [{t_start:g}, {t_end:g}] s")
    ts = ta[sel]
    tc = ts - ts.mean()
    v = float(tc @ (ya[sel] - ya[sel].mean()) / (tc @ tc))
    us = ua[sel][:-1]  # u[j] holds over [t_j, t_{j+1}); the last one leaves the window
    return VelocityPoint(velocity=v, u_mean=float(us.mean()), u_std=float(us.std()), n=n)


def applied_commands(u: ArrayLike, command_age: ArrayLike) -> FloatArray:
    r"""The command the plant really received before each sample, from the controller's rows.

    Row ``i`` (sample :math:`k_0 + i`, consecutive) carries the command computed from
    :math:`y(k_0+i)` and the age :math:`a_i` the rig reported for the command it applied over
    the interval ending at that sample: :math:`a_i = 0` when it was the previous row's, else the
    rig held an older one (the controller's answer came late or not at all). So

    .. math:: u^{applied}_i = u_{i - 1 - a_i}

    (the first row's predecessor is taken as the first row). A steady-state mean over the
    computed commands would count the controller's catch-up answers, which the plant never
    got, and miss the held ones it did.

    Parameters
    ----------
    u : array_like
        Commands computed at consecutive samples [V].
    command_age : array_like of int
        Age of the applied command reported with each sample [samples], ``>= 0``.

    Returns
    -------
    numpy.ndarray
        Applied command before each sample [V], same length as ``u``.

    Raises
    ------
    ValueError
        Mismatched lengths or a negative age.
    """
    ua = np.asarray(u, dtype=np.float64)
    age = np.asarray(command_age, dtype=np.int64)
    if ua.ndim != 1 or ua.shape != age.shape:
        raise ValueError("u and command_age must be 1-D arrays of equal length")
    if age.size and int(age.min()) < 0:
        raise ValueError("command ages must be >= 0")
    src = np.arange(ua.size) - 1 - age
    return ua[np.clip(src, 0, None)] if ua.size else ua.copy()


@dataclass(frozen=True, slots=True)
class FrictionPlotData:
    """Data for a Fig.-2-style plot: measured points and fitted lines (force vs velocity).

    Attributes
    ----------
    velocity, force : numpy.ndarray
        Measured points [m/s], [N].
    line_pos_v, line_pos_f, line_neg_v, line_neg_f : numpy.ndarray
        Joint-fit lines for each direction [m/s], [N].
    """

    velocity: FloatArray
    force: FloatArray
    line_pos_v: FloatArray
    line_pos_f: FloatArray
    line_neg_v: FloatArray
    line_neg_f: FloatArray


@dataclass(frozen=True, slots=True)
class FrictionFit:
    r"""Result of :func:`fit_friction`.

    Attributes
    ----------
    coulomb_pos, coulomb_neg : float
        Kinetic Coulomb friction magnitudes [N] (joint fit).
    coulomb_volts_pos, coulomb_volts_neg : float
        Same as commands [V], :math:`F_c/(K_aK_f)`.
    c_total : float
        Total damping [N·s/m], :math:`c = b + K_aK_fK_{bemf}` (joint slope).
    b : float
        Mechanical viscous friction [N·s/m], :math:`c - K_aK_fK_{bemf}`.
    slope_pos, slope_neg : float
        Per-direction slopes [N·s/m].
    intercept_pos, intercept_neg : float
        Per-direction Coulomb magnitudes [N].
    c_total_se, coulomb_pos_se, coulomb_neg_se : float
        Standard errors of the joint fit (from the residual variance); ``se(b) = se(c)`` when
        :math:`K_{bemf}` is exact.
    r2 : float
        Coefficient of determination of the joint fit.
    residual_rms : float
        RMS residual of the joint fit [N].
    n_points : int
        Number of points used.
    plot : FrictionPlotData
        Points and fitted lines.
    """

    coulomb_pos: float
    coulomb_neg: float
    coulomb_volts_pos: float
    coulomb_volts_neg: float
    c_total: float
    b: float
    slope_pos: float
    slope_neg: float
    intercept_pos: float
    intercept_neg: float
    c_total_se: float
    coulomb_pos_se: float
    coulomb_neg_se: float
    r2: float
    residual_rms: float
    n_points: int
    plot: FrictionPlotData = field(repr=False)


def fit_friction(
    velocities: ArrayLike, commands: ArrayLike, Ka: float, Kf: float, Kbemf: float
) -> FrictionFit:
    r"""Least-squares fit of :math:`K_aK_f\bar u = F_{c\pm}\,\mathrm{sign}(v) + c\,v`.

    Parameters
    ----------
    velocities : array_like
        Steady velocities [m/s] (no zeros).
    commands : array_like
        Mean commands [V] matching ``velocities``.
    Ka : float
        Amplifier gain [A/V].
    Kf : float
        Force constant [N/A].
    Kbemf : float
        Back-emf constant [V·s/m]; *b* is :math:`c - K_aK_fK_{bemf}`.

    Returns
    -------
    FrictionFit

    Raises
    ------
    ValueError
        Fewer than 2 points per direction, a zero or non-finite value, or mismatched sizes.
    """
    v = np.asarray(velocities, dtype=np.float64).ravel()
    u = np.asarray(commands, dtype=np.float64).ravel()
    if v.shape != u.shape:
        raise ValueError(f"velocities and commands differ in length: {v.size} vs {u.size}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(u))):
        raise ValueError("velocities and commands must be finite")
    if np.any(v == 0.0):
        raise ValueError("velocity 0 has no defined friction direction; drop those points")
    pos = v > 0.0
    neg = ~pos
    if pos.sum() < 2 or neg.sum() < 2:
        raise ValueError(
            f"need >= 2 points per direction, got {int(pos.sum())} positive, {int(neg.sum())} "
            "negative"
        )
    kakf = _positive("Ka", Ka) * _positive("Kf", Kf)
    Kbemf = float(Kbemf)
    F = kakf * u
    X = np.column_stack([pos.astype(float), -neg.astype(float), v])
    coef, *_ = np.linalg.lstsq(X, F, rcond=None)
    fcp, fcn, c = (float(x) for x in coef)
    resid = F - X @ coef
    n = v.size
    sse = float(resid @ resid)
    sst = float(((F - F.mean()) ** 2).sum())
    dof = n - 3
    if dof > 0:
        cov = (sse / dof) * np.linalg.inv(X.T @ X)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    else:
        se = np.full(3, math.nan)

    def _line(mask: NDArray[np.bool_]) -> tuple[float, float]:
        A = np.column_stack([np.ones(int(mask.sum())), v[mask]])
        cf, *_ = np.linalg.lstsq(A, F[mask], rcond=None)
        return float(cf[0]), float(cf[1])

    ip, sp = _line(pos)
    ineg, sn = _line(neg)
    vp = np.linspace(0.0, float(v[pos].max()), 50)
    vn = np.linspace(float(v[neg].min()), 0.0, 50)
    plot = FrictionPlotData(
        velocity=v.copy(),
        force=F.copy(),
        line_pos_v=vp,
        line_pos_f=fcp + c * vp,
        line_neg_v=vn,
        line_neg_f=-fcn + c * vn,
    )
    return FrictionFit(
        coulomb_pos=fcp,
        coulomb_neg=fcn,
        coulomb_volts_pos=fcp / kakf,
        coulomb_volts_neg=fcn / kakf,
        c_total=c,
        b=c - kakf * Kbemf,
        slope_pos=sp,
        slope_neg=sn,
        intercept_pos=ip,
        intercept_neg=-ineg,
        c_total_se=float(se[2]),
        coulomb_pos_se=float(se[0]),
        coulomb_neg_se=float(se[1]),
        r2=1.0 - sse / sst if sst > 0.0 else math.nan,
        residual_rms=math.sqrt(sse / n),
        n_points=n,
        plot=plot,
    )


def fit_friction_points(
    points: Sequence[VelocityPoint], Ka: float, Kf: float, Kbemf: float
) -> FrictionFit:
    """:func:`fit_friction` on the results of :func:`steady_state_point`.

    Parameters
    ----------
    points : sequence of VelocityPoint
        One point per constant-velocity run.
    Ka, Kf, Kbemf : float
        Amplifier gain [A/V], force constant [N/A], back-emf constant [V·s/m].

    Returns
    -------
    FrictionFit
    """
    return fit_friction([p.velocity for p in points], [p.u_mean for p in points], Ka, Kf, Kbemf)


# ============================================================================================
# Velocity sweep plan
# ============================================================================================
@dataclass(frozen=True, slots=True)
class VelocitySegment:
    r"""One constant-velocity run: accelerate, cruise at ``velocity``, decelerate (trapezoid).

    Identical to the minimum-time ``make_profile('trapezoid', start, end, v_max=|velocity|,
    a_max=accel)``, so the runtime may execute it as a servo move.

    Attributes
    ----------
    velocity : float
        Signed cruise velocity [m/s].
    start, end : float
        Positions [m].
    accel : float
        Acceleration magnitude [m/s²].
    t_accel, t_cruise, duration : float
        Phase lengths [s]: ``duration = 2 t_accel + t_cruise``.
    window_start, window_end : float
        Steady-state measuring window [s] relative to the segment start: from
        ``t_accel + settle_time`` to ``t_accel + t_cruise - end_guard`` (the feedforward leads
        the position reference, so the last commands of the cruise already decelerate).
    """

    velocity: float
    start: float
    end: float
    accel: float
    t_accel: float
    t_cruise: float
    duration: float
    window_start: float
    window_end: float

    def sample(self, t: float) -> tuple[float, float, float]:
        """Reference ``(p, v, a)`` [m, m/s, m/s²] at ``t`` [s] since the segment start.

        Same conventions as :meth:`vcmrig.core.profiles.Profile.sample`: holds outside the
        segment, right-continuous acceleration.
        """
        s = 1.0 if self.velocity > 0.0 else -1.0
        vm = abs(self.velocity)
        a = self.accel
        ta = self.t_accel
        if t < 0.0:
            return self.start, 0.0, 0.0
        if t < ta:
            return self.start + s * 0.5 * a * t * t, s * a * t, s * a
        d_acc = 0.5 * a * ta * ta
        if t < ta + self.t_cruise:
            return self.start + s * (d_acc + vm * (t - ta)), s * vm, 0.0
        if t < self.duration:
            tr = self.duration - t
            return self.end - s * 0.5 * a * tr * tr, s * a * tr, -s * a
        return self.end, 0.0, 0.0


@dataclass(frozen=True, slots=True)
class SweepPlan:
    """Plan of a velocity sweep.

    Attributes
    ----------
    segments : tuple of VelocitySegment
        Runs in execution order; each starts where the previous ended (first at
        ``travel[0] + margin``), alternating +/− per speed.
    skipped : tuple of (float, str)
        Speeds that do not fit the travel, with the reason.
    total_duration : float
        Sum of segment durations [s] (plus ``pause`` between segments).
    pause : float
        Rest time [s] between segments.
    """

    segments: tuple[VelocitySegment, ...]
    skipped: tuple[tuple[float, str], ...]
    total_duration: float
    pause: float


def velocity_sweep_plan(
    speeds: Sequence[float],
    travel: tuple[float, float],
    accel: float,
    *,
    margin: float = 1e-3,
    settle_time: float = 0.02,
    min_window: float = 0.02,
    pause: float = 0.1,
    end_guard: float = 0.005,
) -> SweepPlan:
    r"""Constant-velocity segments that fit inside the travel.

    For each speed :math:`v` (magnitude) a positive run from :math:`x_{lo}+m` to
    :math:`x_{hi}-m` and a negative run back, with trapezoidal velocity at acceleration *a*.
    The cruise lasts :math:`t_c = (L - v^2/a)/v`, :math:`L = x_{hi} - x_{lo} - 2m`; the measuring
    window skips ``settle_time`` after reaching speed (loop transient) and ``end_guard`` before
    the deceleration, and must be at least ``min_window`` long, otherwise the speed is skipped
    with a reason.

    Parameters
    ----------
    speeds : sequence of float
        Speeds [m/s] (signs ignored, zeros and duplicates dropped).
    travel : tuple of float
        Usable travel ``(x_lo, x_hi)`` [m], e.g. the soft limits.
    accel : float
        Acceleration [m/s²].
    margin : float
        Distance [m] kept from each end of the travel.
    settle_time : float
        Time [s] after reaching speed before the window opens.
    min_window : float
        Shortest acceptable window [s].
    pause : float
        Rest [s] between segments (counted in ``total_duration``).
    end_guard : float
        Time [s] cut from the end of the cruise.

    Returns
    -------
    SweepPlan

    Raises
    ------
    ValueError
        Bad travel/margin or non-positive accel.
    """
    lo, hi = float(travel[0]), float(travel[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"travel must be finite with lo < hi, got {travel}")
    accel = _positive("accel", accel)
    if min(margin, settle_time, pause, end_guard) < 0.0 or min_window <= 0.0:
        raise ValueError("margin, settle_time, pause, end_guard must be >= 0, min_window > 0")
    a0, b0 = lo + margin, hi - margin
    L = b0 - a0
    if L <= 0.0:
        raise ValueError(f"margin {margin} leaves no travel in {travel}")
    mags = sorted({abs(float(s)) for s in speeds if float(s) != 0.0 and math.isfinite(s)})
    segs: list[VelocitySegment] = []
    skipped: list[tuple[float, str]] = []
    for vm in mags:
        ta = vm / accel
        t_c = (L - vm * vm / accel) / vm
        if t_c - settle_time - end_guard < min_window:
            need = vm * vm / accel + vm * (settle_time + end_guard + min_window)
            skipped.append((vm, f"needs {need * 1e3:.2f} mm of travel, only {L * 1e3:.2f} mm"))
            continue
        for sgn, start, end in ((1.0, a0, b0), (-1.0, b0, a0)):
            segs.append(
                VelocitySegment(
                    velocity=sgn * vm,
                    start=start,
                    end=end,
                    accel=accel,
                    t_accel=ta,
                    t_cruise=t_c,
                    duration=2.0 * ta + t_c,
                    window_start=ta + settle_time,
                    window_end=ta + t_c - end_guard,
                )
            )
    total = sum(s.duration for s in segs) + pause * max(len(segs) - 1, 0)
    return SweepPlan(tuple(segs), tuple(skipped), total, pause)
