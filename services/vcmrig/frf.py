r"""Frequency-response measurement: nonparametric estimates (scipy.signal) and the model side
(python-control), for the in-process simulation (``vcmrig frf``) and the API's ``frf`` job.

Closed-loop estimates from the injected signal :math:`x` (:mod:`vcmrig.core.excitation`), never
from :math:`u` to :math:`y` directly (noise enters :math:`u` through the feedback and biases that
ratio): with Welch cross-spectra :math:`S_{ab}` over whole periods (rectangular window of one
period, no overlap: leakage-free for the periodic excitations),

=================  =============================  ======================================
injection          reference (:math:`x` added      command (:math:`x` added to
                   to :math:`r`)                   :math:`u`)
=================  =============================  ======================================
plant :math:`P`    :math:`S_{xy}/S_{xu}`           :math:`S_{xy}/S_{xu}`
:math:`S`          :math:`S_{xe}/S_{xx}`           :math:`S_{xu}/S_{xx}`
:math:`T`          :math:`S_{xy}/S_{xx}`           :math:`1 - S`
loop :math:`L`     :math:`S_{xy}/S_{xe}`           :math:`-S_{x(u-x)}/S_{xu}`
=================  =============================  ======================================

with :math:`u` the command *applied* over :math:`[t_k, t_{k+1})` and :math:`e = r - y`; the
coherence of :math:`P` is the smaller of :math:`\gamma^2_{xy}` and :math:`\gamma^2_{xu}`.

Model side: :math:`G(z) = (b_1 z + b_2)/(z^2 + a_1 z + a_2)` of the identified (or true)
parameters, the servo's PID :math:`C(z)` and the one-sample computational delay give
:math:`L = z^{-1} C G`; ``control.margin`` and ``control.bandwidth`` give the predicted margins and
closed-loop bandwidth, and ``control.margin`` on the measured :math:`L` (a
``FrequencyResponseData``) the measured margins.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import numpy as np
from scipy import signal

from vcmrig import build
from vcmrig.core.control import PIDGains
from vcmrig.core.excitation import ExcitationSpec, analysis_bins, excitation_signal
from vcmrig.core.model import physical_to_KTm, zoh_theta
from vcmrig.core.servo import MoveRequest, ServoConfig
from vcmrig.core.sim import PlannedMove, run_closed_loop
from vcmrig.settings import Settings

SPEC_FIELDS = tuple(ExcitationSpec.__dataclass_fields__)


def spec_from_dict(
    d: dict[str, Any] | None, T: float, max_duration: float | None = None
) -> ExcitationSpec:
    """An :class:`ExcitationSpec` from JSON-like fields (unknown fields refused), validated;
    longer than ``max_duration`` [s] (default: the servo's ``max_move_duration``) is refused."""
    d = dict(d or {})
    unknown = sorted(set(d) - set(SPEC_FIELDS))
    if unknown:
        raise ValueError(f"unknown excitation field(s): {', '.join(unknown)}")
    spec = ExcitationSpec(**d)
    spec.validate(T)
    limit = ServoConfig().max_move_duration if max_duration is None else max_duration
    if spec.duration(T) > limit:
        raise ValueError(
            f"excitation takes {spec.duration(T):.6g} s > {limit:.6g} s (the longest move)"
        )
    return spec


@dataclass(frozen=True, slots=True)
class FrfEstimate:
    """Measured responses at the excited frequencies ``f`` [Hz]."""

    f: np.ndarray
    P: np.ndarray
    S: np.ndarray
    T: np.ndarray
    L: np.ndarray
    coh_P: np.ndarray
    coh_S: np.ndarray
    coh_T: np.ndarray
    n_avg: int


def window(spec: ExcitationSpec) -> tuple[int, int]:
    """(offset, length) of the analysed samples from the start of the injected signal."""
    return spec.measure_start, spec.periods * spec.n_period


def estimate_frf(
    spec: ExcitationSpec, T: float, x: np.ndarray, y: np.ndarray, u: np.ndarray, e: np.ndarray
) -> FrfEstimate:
    """Estimates from the analysed window: injected ``x``, measured ``y``, applied ``u``, ``e``.

    All arrays are the same length, a multiple of one period; see the module table."""
    n = spec.n_period
    arrays = [np.asarray(a, dtype=float) for a in (x, y, u, e)]
    size = arrays[0].size
    if size < n or size % n or any(a.size != size for a in arrays):
        raise ValueError(f"need equal-length arrays of whole periods ({n} samples each)")
    x, y, u, e = arrays
    fs = 1.0 / T
    kw: dict[str, Any] = {
        "fs": fs,
        "window": "boxcar",
        "nperseg": n,
        "noverlap": 0,
        "detrend": False,
    }

    def csd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(signal.csd(a, b, **kw)[1])

    def coh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(signal.coherence(a, b, **kw)[1])

    bins = analysis_bins(spec, T)
    f = np.asarray(signal.csd(x, y, **kw)[0])[bins]
    Sxx = csd(x, x)[bins].real
    Sxy = csd(x, y)[bins]
    Sxu = csd(x, u)[bins]
    cxy = coh(x, y)[bins]
    cxu = coh(x, u)[bins]
    P = Sxy / Sxu
    if spec.injection == "reference":
        Sxe = csd(x, e)[bins]
        S = Sxe / Sxx
        Tr = Sxy / Sxx
        L = Sxy / Sxe
        coh_S = coh(x, e)[bins]
        coh_T = cxy
    else:
        S = Sxu / Sxx
        Tr = 1.0 - S
        L = -csd(x, u - x)[bins] / Sxu
        coh_S = cxu
        coh_T = cxu
    return FrfEstimate(
        f=f,
        P=P,
        S=S,
        T=Tr,
        L=L,
        coh_P=np.minimum(cxy, cxu),
        coh_S=coh_S,
        coh_T=coh_T,
        n_avg=size // n,
    )


# ------------------------------------------------------------------------------------ model
def plant_tf(K: float, Tm: float, T: float) -> control.TransferFunction:
    """ZOH plant :math:`G(z)` from applied command [V] to position [m]."""
    a1, a2, b1, b2 = (float(c) for c in zoh_theta(K, Tm, T))
    return control.tf([b1, b2], [1.0, a1, a2], T)


def pid_tf(g: PIDGains, T: float) -> control.TransferFunction:
    r""":math:`C(z) = k_p + k_iT/(z-1) + k_d/(T_f+T)\,(z-1)/(z-g)` (the servo's PID on the error;
    :mod:`vcmrig.core.control`)."""
    tf_ = g.d_filter_tau
    gd = tf_ / (tf_ + T)
    c = control.tf([g.kp], [1.0], T)
    c = c + control.tf([g.ki * T], [1.0, -1.0], T)
    return c + control.tf([g.kd / (tf_ + T), -g.kd / (tf_ + T)], [1.0, -gd], T)


def _hz(w: float) -> float | None:
    w = float(w)
    return w / (2.0 * math.pi) if math.isfinite(w) else None


def _db(x: float) -> float | None:
    x = float(x)
    return 20.0 * math.log10(x) if math.isfinite(x) and x > 0 else None


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def predicted_metrics(G: control.TransferFunction, C: control.TransferFunction) -> dict[str, Any]:
    """Margins (``control.margin`` of :math:`L = z^{-1}CG`) and the closed-loop −3 dB bandwidth
    (``control.bandwidth`` of :math:`T = L/(1+L)`, reference to position, D on the error)."""
    T = float(G.dt)
    L = C * G * control.tf([1.0], [1.0, 0.0], T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, wpc, wgc = control.margin(L)
    bw = _bandwidth(control.feedback(L, 1))
    return {
        "gain_margin_db": _db(gm),
        "phase_margin_deg": _f(pm),
        "phase_crossover_hz": _hz(wpc),
        "gain_crossover_hz": _hz(wgc),
        "bandwidth_hz": _hz(bw),
    }


def _bandwidth(sys: control.TransferFunction, dbdrop: float = -3.0) -> float:
    """First frequency [rad/s] where |sys| is ``dbdrop`` dB below its DC gain.

    ``control.bandwidth`` (python-control 0.10.2) brackets on the discrete response but refines
    with ``sys(jω)``, i.e. at z = jω rather than z = e^{jωT}; so the crossing is found here on
    ``control.frequency_response`` (dense log grid up to Nyquist, then bisection in dB)."""
    dt = float(sys.dt)
    dc = abs(complex(np.asarray(sys.dcgain()).ravel()[0]))
    if not math.isfinite(dc) or dc == 0.0:
        return math.nan
    level = dc * 10.0 ** (dbdrop / 20.0)
    w = np.geomspace(1e-2, math.pi / dt, 4000)
    mag = np.abs(model_response(sys, w / (2 * math.pi)))
    below = np.nonzero(mag < level)[0]
    if not below.size:
        return math.inf
    lo, hi = float(w[max(below[0] - 1, 0)]), float(w[below[0]])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if abs(model_response(sys, np.array([mid / (2 * math.pi)]))[0]) < level:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def measured_metrics(est: FrfEstimate, min_coherence: float) -> dict[str, Any]:
    """Margins of the measured loop (``control.margin`` on a FrequencyResponseData of L at the
    coherent frequencies) and the first frequency where the measured |T| is 3 dB below its
    low-frequency value (linear interpolation in dB between measured points)."""
    ok = (est.coh_T >= min_coherence) & np.isfinite(est.L)
    out: dict[str, Any] = {
        "gain_margin_db": None,
        "phase_margin_deg": None,
        "phase_crossover_hz": None,
        "gain_crossover_hz": None,
        "bandwidth_hz": None,
        "points": int(np.count_nonzero(ok)),
    }
    if np.count_nonzero(ok) < 3:
        return out
    w = 2.0 * math.pi * est.f[ok]
    frd = control.FrequencyResponseData(est.L[ok], w, smooth=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, wpc, wgc = control.margin(frd)
    out.update(
        gain_margin_db=_db(gm),
        phase_margin_deg=_f(pm),
        phase_crossover_hz=_hz(wpc),
        gain_crossover_hz=_hz(wgc),
    )
    mag = 20.0 * np.log10(np.abs(est.T[ok]))
    ref = mag[0]
    below = np.nonzero(mag < ref - 3.0)[0]
    if below.size and below[0] > 0:
        i = int(below[0])
        f0, f1 = est.f[ok][i - 1], est.f[ok][i]
        m0, m1 = mag[i - 1] - ref, mag[i] - ref
        out["bandwidth_hz"] = float(f0 + (f1 - f0) * (-3.0 - m0) / (m1 - m0))
    return out


def model_response(sys: control.TransferFunction, f: np.ndarray) -> np.ndarray:
    """Complex response of ``sys`` at ``f`` [Hz]."""
    resp = control.frequency_response(sys, 2.0 * math.pi * np.asarray(f, dtype=float))
    return np.asarray(resp.complex).ravel()


def _bode(h: np.ndarray) -> tuple[list[float], list[float]]:
    mag = (20.0 * np.log10(np.abs(h))).tolist()
    ph = np.degrees(np.unwrap(np.angle(h))).tolist()
    return mag, ph


def frf_result(
    spec: ExcitationSpec,
    est: FrfEstimate,
    *,
    T: float,
    gains: PIDGains,
    model: dict[str, float],
    truth: dict[str, float] | None,
    min_coherence: float = 0.9,
) -> dict[str, Any]:
    """The JSON result: measured responses and coherence, the model's responses at the same
    frequencies and on a dense grid, predicted and measured margins/bandwidth, and (on the
    emulator) the deviation of the measured plant from the true G(z) where coherent."""
    G = plant_tf(model["K"], model["Tm"], T)
    C = pid_tf(gains, T)
    L = C * G * control.tf([1.0], [1.0, 0.0], T)
    Tcl = control.feedback(L, 1)
    Scl = control.feedback(control.tf([1.0], [1.0], T), L)
    fd = np.geomspace(max(est.f[0] / 2, 0.5 / (spec.n_period * T)), 0.5 / T * 0.999, 300)
    meas: dict[str, Any] = {"f": est.f.tolist(), "n_avg": est.n_avg}
    for name, h, c in (
        ("P", est.P, est.coh_P),
        ("S", est.S, est.coh_S),
        ("T", est.T, est.coh_T),
        ("L", est.L, est.coh_T),
    ):
        mag, ph = _bode(h)
        meas[name] = {"mag_db": mag, "phase_deg": ph, "coherence": np.asarray(c).tolist()}
    mdl: dict[str, Any] = {"f": fd.tolist(), **model}
    for name, sys in (("P", G), ("S", Scl), ("T", Tcl), ("L", L)):
        mag, ph = _bode(model_response(sys, fd))
        mdl[name] = {"mag_db": mag, "phase_deg": ph}
    out: dict[str, Any] = {
        "excitation": {f: getattr(spec, f) for f in SPEC_FIELDS},
        "T": T,
        "min_coherence": min_coherence,
        "measured": meas,
        "model": mdl,
        "predicted_metrics": predicted_metrics(G, C),
        "measured_metrics": measured_metrics(est, min_coherence),
        "units": {"f": "Hz", "mag_db": "dB (P: m/V)", "phase_deg": "deg"},
    }
    if truth is not None:
        out["truth"] = {**truth, **plant_error(est, plant_tf(truth["K"], truth["Tm"], T),
                                               min_coherence)}  # fmt: skip
    return out


def plant_error(
    est: FrfEstimate, G: control.TransferFunction, min_coherence: float
) -> dict[str, Any]:
    """Largest |dB| and |deg| deviation of the measured plant from ``G`` where coherent."""
    ok = est.coh_P > min_coherence
    h = model_response(G, est.f)
    ratio = est.P / h
    db = np.abs(20.0 * np.log10(np.abs(ratio)))
    deg = np.abs(np.degrees(np.angle(ratio)))
    return {
        "coherent_points": int(np.count_nonzero(ok)),
        "points": int(ok.size),
        "max_error_db": float(db[ok].max()) if np.any(ok) else None,
        "max_error_deg": float(deg[ok].max()) if np.any(ok) else None,
        "coherent_band_hz": [float(est.f[ok].min()), float(est.f[ok].max())]
        if np.any(ok)
        else None,
    }


# ------------------------------------------------------------------------------------ sim
def truth_KTm(s: Settings) -> dict[str, float]:
    """The emulator's K, Tm (from ``[plant]``)."""
    p = s.plant
    K, Tm = physical_to_KTm(p.m, p.b, p.ka, p.kf, p.kbemf)
    return {"K": K, "Tm": Tm}


def nominal_KTm(s: Settings) -> dict[str, float]:
    """The controller's nominal K, Tm (from ``[model]``)."""
    ff = build.nominal_feedforward(s)
    return {"K": ff.K, "Tm": ff.Tm}


def run_frf_sim(
    s: Settings,
    spec: ExcitationSpec,
    *,
    compensation: bool = False,
    min_coherence: float = 0.9,
) -> dict[str, Any]:
    """Run the excitation on the in-process closed loop (plant, servo, estimators) and estimate.

    The compensation is off unless asked (then :math:`T` and :math:`S` include the feedforward
    path; :math:`P` is unaffected). The identified model is the compensation-source estimator's
    last valid estimate, else the nominal one."""
    T = s.rig.T
    spec.validate(T)
    if spec.duration(T) > build.servo_config(s).max_move_duration:
        raise ValueError(f"excitation takes {spec.duration(T):.6g} s, longer than any move")
    plant = build.build_plant(s)
    servo = build.build_servo(s)
    if not compensation:
        servo.set_compensation(inertia=False, viscous=False, coulomb=False)
    src = s.compensation_source()
    ests = [e for e in build.build_estimators(s) if e.name == src]  # the one that gives the model
    k_req = 50
    start = 0.0
    req = MoveRequest(target=start, kind="excitation", excitation=spec, move_id="frf")
    n = k_req + 2 + spec.n_total + int(round(0.2 / T))
    res = run_closed_loop(
        plant,
        servo,
        ests,
        [PlannedMove(k_req, req)],
        n,
        Ka=s.plant.ka,
        Kf=s.plant.kf,
        Kbemf=s.plant.kbemf,
        compensation_source=None,
    )
    started = [ev for ev in res.events if ev.get("type") == "move_started"]
    refused = [ev for ev in res.events if ev.get("type") == "move_request" and not ev["accepted"]]
    if refused:
        raise ValueError(f"excitation refused: {refused[0]['reason']}")
    faults = [ev for ev in res.events if ev.get("type") == "fault"]
    if faults:
        raise ValueError(f"the servo faulted during the excitation: {faults[0]['reason']}")
    k0 = int(started[0]["k"])
    sig = np.concatenate([[0.0], excitation_signal(spec, T)])
    off, length = window(spec)
    # row i of the excitation is used at step k0 + i; signal sample j is row j + 1
    ks = k0 + 1 + off + np.arange(length)
    # command excitation: the one computed at k-1 is applied over [t_k, t_k+1)
    x = res.r[ks] - start if spec.injection == "reference" else sig[ks - k0 - 1]
    est = estimate_frf(spec, T, x, res.y[ks], res.u[ks], res.r[ks] - res.y[ks])
    model, source = nominal_KTm(s), "nominal"
    tr = res.params.get(src) if src is not None else None
    if tr is not None and tr.valid.size and bool(tr.valid[-1]):
        model, source = {"K": float(tr.K[-1]), "Tm": float(tr.Tm[-1])}, f"estimator {src}"
    out = frf_result(
        spec,
        est,
        T=T,
        gains=build.pid_gains(s),
        model=model,
        truth=truth_KTm(s),
        min_coherence=min_coherence,
    )
    out["model"]["source"] = source
    out["source"] = "simulation"
    out["max_abs_u"] = float(np.abs(res.u[ks]).max())
    out["max_abs_error"] = float(np.abs(res.error[ks]).max())
    return out


def plot_frf(result: dict[str, Any], out_dir: Path) -> dict[str, str]:
    """Bode plots (measured points coloured by coherence, model lines) as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    meas, mdl = result["measured"], result["model"]
    for name, title in (
        ("P", "plant P (V -> m)"),
        ("S", "sensitivity S"),
        ("T", "complementary sensitivity T"),
    ):
        fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
        coh = np.asarray(meas[name]["coherence"])
        good = coh >= result["min_coherence"]
        f = np.asarray(meas["f"])
        for ax, key in ((a1, "mag_db"), (a2, "phase_deg")):
            ax.semilogx(mdl["f"], mdl[name][key], "k-", lw=1, label=f"model ({mdl['source']})")
            vals = np.asarray(meas[name][key])
            ax.semilogx(f[good], vals[good], "o", ms=3, label="measured, coherent")
            if np.any(~good):
                ax.semilogx(f[~good], vals[~good], "x", ms=3, color="0.6", label="low coherence")
            ax.grid(True, which="both", alpha=0.3)
        a1.set_ylabel("magnitude [dB]")
        a2.set_ylabel("phase [deg]")
        a2.set_xlabel("frequency [Hz]")
        a1.set_title(title)
        a1.legend(fontsize=8)
        path = out_dir / f"bode_{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files[f"bode_{name}"] = str(path)
    return files
