"""Performance metrics of one point-to-point move, from a sampled record.

The record is a set of equally long 1-D arrays sampled at times ``t`` [s] (strictly increasing; any
origin, usually seconds since the move start): reference ``r`` [m], measured position ``y`` [m] and
command ``u`` [V], optionally the saturation flags and the PID / feedforward parts of ``u``.  With
the sample-timing convention of ``docs/CONTRACTS.md``, ``y[k]`` is measured at ``t[k]`` and
``u[k]`` is the command applied over ``[t[k], t[k+1])``; the metrics below only use sample values,
so they do not depend on that convention.

Definitions (``d = target - start``, ``s = sign(d)``, ``e = r - y``):

* **Tracking error** over the move, samples with ``t <= move_end_time``:
  ``rms_error = sqrt(mean(e**2))``, ``max_error = max |e|``.
* **Settling band** ``band`` [m]: given, or by default ``max(5 µm, 1 % of |d|)``.
* **Settling time**: with ``k*`` the first sample from which ``|y - target| <= band`` holds for
  the rest of the record, ``settling_time = max(0, t[k*] - move_end_time)`` (0 when the position
  was already in the band when the reference stopped).  If the last sample is outside the band, or
  the record ends before ``move_end_time``, the move has not settled: ``settled = False`` and
  ``settling_time = NaN``.  Resolution is one sample.
* **Overshoot**: ``max(0, max_k s (y[k] - target))`` over the whole record [m], and
  ``100 overshoot / |d|`` [%].  Undefined (NaN) for a zero-distance move.
* **Final error**: ``y[-1] - target`` [m] (signed).
* **Control effort** over the whole record: ``rms_u = sqrt(mean(u**2))``, ``max_abs_u``,
  ``saturated_fraction`` (fraction of samples flagged saturated), ``rms_u_pid`` and ``rms_u_ff``
  (RMS of the given parts).  Quantities whose inputs were not given are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vcmrig.core._checks import finite as _finite_scalar

FloatArray = NDArray[np.float64]

DEFAULT_BAND_ABS: Final[float] = 5e-6
"""Absolute floor of the default settling band [m] (5 µm)."""

DEFAULT_BAND_REL: Final[float] = 0.01
"""Default settling band as a fraction of the move distance (1 %)."""


def default_band(distance: float) -> float:
    """Default settling band [m]: ``max(DEFAULT_BAND_ABS, DEFAULT_BAND_REL * |distance|)``.

    Parameters
    ----------
    distance : float
        Signed move distance ``target - start`` [m].
    """
    return max(DEFAULT_BAND_ABS, DEFAULT_BAND_REL * abs(distance))


@dataclass(frozen=True)
class MoveMetrics:
    """Metrics of one move (see the module docstring for the definitions).

    Attributes
    ----------
    n_samples : int
        Samples in the record.
    n_move_samples : int
        Samples with ``t <= move_end_time`` (used for the tracking error).
    start, target, distance : float
        Start and end positions and ``target - start`` [m].
    move_end_time : float
        Time the reference reaches the target [s].
    band : float
        Settling band used [m].
    rms_error, max_error : float
        RMS and maximum of ``|r - y|`` during the move [m].
    settled : bool
        Whether ``|y - target|`` stays within ``band`` to the end of the record.
    settling_time : float
        Time after ``move_end_time`` until then [s]; NaN if not settled.
    overshoot : float
        Largest excursion beyond the target in the move direction [m] (``>= 0``); NaN for
        a zero-distance move.
    overshoot_pct : float
        ``overshoot`` as a percentage of ``|distance|`` [%]; NaN for a zero-distance move.
    final_error : float
        ``y[-1] - target`` [m].
    rms_u, max_abs_u : float
        RMS and maximum magnitude of the command over the record [V].
    saturated_fraction : float
        Fraction of samples with the command saturated [-]; NaN if not given.
    rms_u_pid, rms_u_ff : float
        RMS of the PID and feedforward parts of the command [V]; NaN if not given.
    """

    n_samples: int
    n_move_samples: int
    start: float
    target: float
    distance: float
    move_end_time: float
    band: float
    rms_error: float
    max_error: float
    settled: bool
    settling_time: float
    overshoot: float
    overshoot_pct: float
    final_error: float
    rms_u: float
    max_abs_u: float
    saturated_fraction: float
    rms_u_pid: float
    rms_u_ff: float

    def to_dict(self) -> dict[str, float | int | bool | None]:
        """JSON-friendly dict: Python ``int``/``bool``/``float``, with ``None`` for NaN or ±inf."""
        out: dict[str, float | int | bool | None] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                out[f.name] = bool(value)
            elif isinstance(value, int):
                out[f.name] = int(value)
            else:
                x = float(value)
                out[f.name] = x if math.isfinite(x) else None
        return out


def _signal(name: str, value: ArrayLike, n: int | None) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1-D array of numbers") from exc
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if n is None and arr.size == 0:
        raise ValueError(f"{name} is empty")
    if n is not None and arr.size != n:
        raise ValueError(f"{name} has {arr.size} samples, expected {n} (the length of t)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _rms(x: FloatArray) -> float:
    """RMS scaled by max |x|: no underflow of x² for tiny values (and rms <= max |x| exactly)."""
    if x.size == 0:
        return float("nan")
    peak = float(np.max(np.abs(x)))
    if peak == 0.0 or not np.isfinite(peak):
        return peak
    s = x / peak
    return min(peak, peak * float(np.sqrt(np.mean(s * s))))


def compute_move_metrics(
    t: ArrayLike,
    r: ArrayLike,
    y: ArrayLike,
    u: ArrayLike,
    target: float,
    move_end_time: float,
    saturated: ArrayLike | None = None,
    band: float | None = None,
    u_pid: ArrayLike | None = None,
    u_ff: ArrayLike | None = None,
    start: float | None = None,
) -> MoveMetrics:
    """Compute the metrics of one move from its sampled record.

    Parameters
    ----------
    t : array_like
        Sample times [s], 1-D, finite, strictly increasing.
    r : array_like
        Reference position [m].
    y : array_like
        Measured position [m].
    u : array_like
        Command [V].
    target : float
        Target position of the move [m].
    move_end_time : float
        Time at which the reference reaches the target [s], on the clock of ``t``.
    saturated : array_like of bool, optional
        Per-sample flag: command was saturated.
    band : float, optional
        Settling band [m], ``> 0``.  Default :func:`default_band` of the distance.
    u_pid, u_ff : array_like, optional
        PID and feedforward parts of ``u`` [V].
    start : float, optional
        Start position [m]; default ``r[0]`` (the reference at the first sample).

    Returns
    -------
    MoveMetrics

    Raises
    ------
    ValueError
        Empty, non-1-D, non-finite or mismatched arrays; ``t`` not strictly increasing; no sample
        with ``t <= move_end_time``; non-finite ``target``/``move_end_time``/``start``; a band that
        is not finite and positive.  The message names the offending argument.
    """
    t_a = _signal("t", t, None)
    n = t_a.size
    if n > 1 and not np.all(np.diff(t_a) > 0.0):
        raise ValueError("t must be strictly increasing")
    r_a = _signal("r", r, n)
    y_a = _signal("y", y, n)
    u_a = _signal("u", u, n)
    target_f = _finite_scalar("target", target)
    t_end = _finite_scalar("move_end_time", move_end_time)
    start_f = float(r_a[0]) if start is None else _finite_scalar("start", start)
    distance = target_f - start_f
    if band is None:
        band_f = default_band(distance)
    else:
        band_f = _finite_scalar("band", band)
        if band_f <= 0.0:
            raise ValueError(f"band must be > 0, got {band_f!r}")

    in_move = t_a <= t_end
    n_move = int(np.count_nonzero(in_move))
    if n_move == 0:
        raise ValueError(
            f"no sample with t <= move_end_time ({t_end!r}); the record starts at {t_a[0]!r}"
        )
    e_move = r_a[in_move] - y_a[in_move]
    rms_error = _rms(e_move)
    max_error = float(np.max(np.abs(e_move)))

    # settling: first sample from which |y - target| <= band to the end of the record
    outside = np.abs(y_a - target_f) > band_f
    if outside[-1] or t_a[-1] < t_end:
        settled = False
        settling_time = math.nan
    else:
        out_idx = np.flatnonzero(outside)
        t_in = float(t_a[0]) if out_idx.size == 0 else float(t_a[out_idx[-1] + 1])
        settled = True
        settling_time = max(0.0, t_in - t_end)

    if distance == 0.0:
        overshoot = math.nan
        overshoot_pct = math.nan
    else:
        s = 1.0 if distance > 0.0 else -1.0
        overshoot = max(0.0, float(np.max(s * (y_a - target_f))))
        overshoot_pct = 100.0 * overshoot / abs(distance)

    if saturated is None:
        sat_fraction = math.nan
    else:
        sat = np.asarray(saturated)
        if sat.ndim != 1 or sat.size != n:
            raise ValueError(f"saturated must be 1-D with {n} samples (the length of t)")
        sat_fraction = float(np.count_nonzero(sat.astype(bool))) / n
    rms_pid = math.nan if u_pid is None else _rms(_signal("u_pid", u_pid, n))
    rms_ff = math.nan if u_ff is None else _rms(_signal("u_ff", u_ff, n))

    return MoveMetrics(
        n_samples=n,
        n_move_samples=n_move,
        start=start_f,
        target=target_f,
        distance=distance,
        move_end_time=t_end,
        band=band_f,
        rms_error=rms_error,
        max_error=max_error,
        settled=settled,
        settling_time=settling_time,
        overshoot=overshoot,
        overshoot_pct=overshoot_pct,
        final_error=float(y_a[-1] - target_f),
        rms_u=_rms(u_a),
        max_abs_u=float(np.max(np.abs(u_a))),
        saturated_fraction=sat_fraction,
        rms_u_pid=rms_pid,
        rms_u_ff=rms_ff,
    )


#: Metrics a repeat test summarises (all "smaller is better"; magnitudes) and their units.
REPEAT_METRICS: Final[dict[str, str]] = {
    "rms_error": "m",
    "max_error": "m",
    "settling_time": "s",
    "overshoot": "m",
    "final_error": "m",
}


def repeat_statistics(
    values: ArrayLike, limit: float | None = None, bins: int = 10
) -> dict[str, object]:
    r"""Distribution of one metric over the repeats of a cycle test, and pass/fail.

    A repeat passes when its value is finite and :math:`|x| \le` ``limit``; a NaN (e.g. a move
    that never settled: ``settling_time = NaN``) fails and is counted in ``n_nan``. Statistics
    are over the finite values of :math:`|x|`.

    Parameters
    ----------
    values : array_like
        The metric of each repeat (its unit: :data:`REPEAT_METRICS`).
    limit : float, optional
        Largest acceptable :math:`|x|`; None: no pass/fail (``passed`` is None).
    bins : int
        Histogram bins between the smallest and the largest finite value.

    Returns
    -------
    dict
        ``n``, ``n_nan``, ``mean``, ``std`` (sample, ddof = 1), ``p50``, ``p95``, ``worst``
        (largest), ``best``, ``hist`` (``edges``, ``counts``), ``limit``, ``n_pass``, ``passed``.
    """
    x = np.abs(np.asarray(values, dtype=np.float64).ravel())
    if limit is not None and not (math.isfinite(limit) and limit >= 0.0):
        raise ValueError(f"limit must be finite and >= 0, got {limit!r}")
    if bins < 1:
        raise ValueError("bins must be >= 1")
    ok = np.isfinite(x)
    f = x[ok]
    out: dict[str, object] = {"n": int(x.size), "n_nan": int(x.size - f.size)}
    if f.size:
        counts, edges = np.histogram(f, bins=bins)
        out.update(
            mean=float(np.mean(f)),
            std=float(np.std(f, ddof=1)) if f.size > 1 else 0.0,
            p50=float(np.percentile(f, 50)),
            p95=float(np.percentile(f, 95)),
            worst=float(np.max(f)),
            best=float(np.min(f)),
            hist={"edges": edges.tolist(), "counts": counts.tolist()},
        )
    else:
        out.update(mean=None, std=None, p50=None, p95=None, worst=None, best=None, hist=None)
    if limit is None:
        out.update(limit=None, n_pass=None, passed=None)
    else:
        n_pass = int(np.count_nonzero(ok & (x <= limit)))
        out.update(limit=float(limit), n_pass=n_pass, passed=bool(x.size and n_pass == x.size))
    return out


__all__ = [
    "DEFAULT_BAND_ABS",
    "DEFAULT_BAND_REL",
    "REPEAT_METRICS",
    "MoveMetrics",
    "compute_move_metrics",
    "default_band",
    "repeat_statistics",
]
