r"""Configuration of the on-line estimators: :class:`EstimatorConfig`, the presets, the default.

The design notes behind the options below and the figures measured on simulated experiments
(bias and scatter of each option, the default's accuracy) are in ``docs/ESTIMATORS.md``; this
docstring says what each option computes, with which equations and units (the regression and
the recursion the options modify, and the dual-rate regression: :mod:`.regression`).

Instruments and options
-----------------------
RIVE replaces ``z`` by noise-free instruments (paper eqs. 9-10):
``z(k) = [-x(k-1), -x(k-2), u(k-1), u(k-2)]`` with the auxiliary model output
``x(k) = z(k)^T theta`` (here with the a-priori estimate :math:`\hat\theta(k-1)`).

* ``instrument="aux"``: the paper's u-driven auxiliary model (consistent in open loop).
* ``instrument="reference"``: the instruments are generated from the reference ``r`` by simulating
  the current model in closed loop with a *copy of the controller* (:class:`InstrumentController`,
  built-in :class:`PIDInstrumentController`); they depend on ``r`` only.  Without ``r``
  (``update(y, u)``) the loop is taken to be open and the measured ``u`` drives the model.  The
  copy simulates a smoothed, always-physical ``(K, Tm)`` model (``ref_model_gain``).
* ``integrator_preserving``: the auxiliary/instrument model uses :math:`a_1 = -(1 + a_2)` so its
  integrator pole stays exactly at ``z = 1``.
* ``known_integrator``: regress in the velocity form
  :math:`\Delta y(k) = a_2 \Delta y(k-1) + b_1 u(k-1) + b_2 u(k-2)` (:math:`a_1 = -(1 + a_2)`
  exactly): one parameter fewer, position offsets and drift drop out.
* ``prefilter_tau`` :math:`T_f` [s]: the first-order low-pass
  :math:`L(q) = (1-\alpha)/(1 - \alpha q^{-1})`, :math:`\alpha = e^{-T/T_f}`, applied identically
  to ``y``, ``u`` (and the instruments); :math:`A (L y) = B (L u) + A L n`, so the input-output
  model is unchanged.  The filter starts "at rest" (``y_f = y(0)``, ``u_f`` from 0), and the first
  ``5 Tf/T`` samples after a (re)start are not regressed.
* ``coulomb``: the plant's Coulomb force ``Fc sign(v)`` is an input disturbance
  :math:`-F_{cv} \operatorname{sign}(v)` [V] (:math:`F_{cv} = F_c/(K_a K_f)`).  A fifth regressor
  :math:`-\tfrac12(s(k-1) + s(k-2))`, :math:`s = \operatorname{sign}(v)` with a dead band, and
  parameter :math:`\theta_5 = (b_1 + b_2) F_{cv}` are added; ``s`` is taken from the reference
  velocity when ``r`` is given and ``sign_source`` allows it, else from the auxiliary model (IV)
  or from ``y`` (RLS).  :attr:`RecursiveEstimator.coulomb_volts` returns :math:`F_{cv}` [V].  (In
  the known-integrator layout the Coulomb parameter is the fourth of four.)
* ``motion_gate`` [samples]: regress only when the velocity sign (the Coulomb regressor's, from
  the same source) has been constant and non-zero for that many samples (at least ``2 N + 1``):
  skips dwells, settling, stick-slip and reversals, where the sign model of the friction is
  wrong.  It is tested before the excitation monitor, so at rest (sign 0) the skipped steps count
  as gated, not idle.  0 (off) in :class:`EstimatorConfig`, 3 in the default.

The default (:data:`DEFAULT_ESTIMATOR`)
--------------------------------------
RIVE, u-driven auxiliary model with integrator-preserving structure, known-integrator regression,
Coulomb term with the friction sign from its own model (``sign_source="model"``), prefilter
``Tf = 5 ms`` (~Tm), ``lam = 0.999`` (memory ~1 s at 1 kHz), motion gate of 3 samples
(``motion_gate = 3``), the excitation monitor on (:data:`EXCITATION_VELOCITY`).  Its accuracy on
simulated experiments, against plain RLS and the paper's RIVE: ``docs/ESTIMATORS.md`` and
``tests/test_estimator_accuracy.py`` (which asserts the bounds).  The presets derived from it
(``rive_reference``, ``dual_rate``) have no gate.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Final, Literal

from vcmrig.core._checks import finite as _finite
from vcmrig.core._checks import integer as _integer
from vcmrig.core._checks import nonnegative as _nonneg
from vcmrig.core._checks import positive as _positive
from vcmrig.core.bounds import BOUNDS
from vcmrig.core.control import DEFAULT_GAINS

__all__ = [
    "DEFAULT_ESTIMATOR",
    "EXCITATION_VELOCITY",
    "PRESETS",
    "EstimatorConfig",
    "preset_config",
]

Method = Literal["rls", "rive"]
Instrument = Literal["aux", "reference"]
DualRateMode = Literal["mean", "lifted"]
SignSource = Literal["reference", "model"]

_METHODS: Final = ("rls", "rive")
_INSTRUMENTS: Final = ("aux", "reference")
_DUAL: Final = ("mean", "lifted")


@dataclass(frozen=True)
class EstimatorConfig:
    """Configuration of one recursive estimator (immutable, validated on construction).

    Attributes
    ----------
    name : str
        Identifier used in telemetry and logs.
    method : {"rls", "rive"}
        Least squares (``z = phi``) or instrumental variables.
    lam : float
        Forgetting factor :math:`\\lambda \\in (0, 1]` [-]; memory ~ ``1/(1-lam)`` regression steps.
    p0 : float
        Initial covariance ``P(0) = p0 I`` in scaled units (> 0).
    prefilter_tau : float or None
        Low-pass prefilter time constant ``Tf`` [s] applied to ``y``, ``u`` and the instruments;
        ``None`` switches it off.
    decimation : int
        ``N >= 1``: regress on every ``N``-th sample, ``Ts = N T``.
    dual_rate_mode : {"mean", "lifted"}
        Use of the fast-rate input when ``N > 1`` (block mean or exact lifted regression).
    integrator_preserving : bool
        Auxiliary/instrument model with :math:`a_1 = -(1 + a_2)` (integrator pole exactly at 1).
    known_integrator : bool
        Regress in the velocity form with :math:`a_1 = -(1 + a_2)` imposed (3 parameters + the
        optional Coulomb term); single rate and block-mean decimation.
    instrument : {"aux", "reference"}
        RIVE instrument: u-driven auxiliary model, or reference-driven closed-loop copy.
    coulomb : bool
        Estimate a Coulomb-friction input term as a fifth parameter.
    coulomb_deadband : float
        Velocity [m/s] below which ``sign(v)`` counts as 0 for the Coulomb regressor.
    motion_gate : int
        Regress only after the velocity sign has been constant and non-zero for this many
        samples (at least ``2 N + 1``); 0 = off.
    scale : float
        Internal position scale (1e6: micrometres).
    theta0 : tuple of 4 float or None
        Initial ``[a1, a2, b1, b2]`` (SI, at ``Ts``); ``None`` = zeros (the paper's advice).
    warmup : int
        Number of initial regression steps run as RLS to bootstrap the instrument model (RIVE);
        with ``integrator_preserving`` the warm-up lasts until that model is also physical
        (``0 < a2 < 1``, ``b1 + b2 > 0``).  At the switch ``theta`` and ``P`` are kept and the
        instrument model is anchored on the data.
    trace_limit : float or None
        Covariance blow-up limit on ``trace(P)``; ``None`` = ``100 * n * p0``.
    ref_kp, ref_ki, ref_kd : float
        Gains of the built-in controller copy [V/m, V/(m s), V s/m] (``instrument="reference"``);
        defaults = ``vcmrig.core.control.DEFAULT_GAINS``; set them to the servo's gains.
    ref_d_tau : float
        Derivative filter time constant of the controller copy [s].
    ref_kaw : float
        Back-calculation anti-windup gain of the controller copy [1/s].
    ref_feedforward : bool
        The controller copy adds the model feedforward :math:`(T_m/K) a_r + v_r / K`.
    ref_u_max : float
        Saturation of the controller copy [V].
    ref_model_gain : float
        Smoothing gain in (0, 1] of the copy's ``(log K, log Tm)`` model per regression step.
    fast : bool
        Allow the hand-unrolled fast path (:mod:`vcmrig.core.estimators.kernels`) when the
        configuration is supported by it.
    excitation_velocity : float
        Excitation monitor [m/s]: regression steps are taken only while the RMS velocity of the
        (prefiltered) ``y`` over ``excitation_window`` exceeded this within the last
        ``excitation_hold`` samples; otherwise the estimate and ``P`` stay at their last excited
        values (no forgetting at rest: a dead zone on the excitation).  0 = off.
    excitation_hold : int
        Samples [-] the estimator keeps learning after the motion stopped (settling).
    excitation_window : float
        Time constant [s] of the velocity-energy smoother of the monitor.
    sign_source : {"reference", "model"}
        Where the velocity sign of the Coulomb regressor comes from when ``r`` is given:
        the reference velocity, or (``"model"``) always the auxiliary model / ``y`` as without
        ``r``.  In closed loop without feedforward the axis lags the reference, so the reference
        sign is wrong at every move end: measured on ``bench/bench_ident.py`` it put the default's
        m off by +7 % and b by up to 34 % on PID-only records, the model sign by < 0.3 % / 1 %.
        Reference-driven instruments (``instrument="reference"``) always see ``r``; with
        ``"model"`` and ``ref_feedforward`` off (a PID-only loop) their Coulomb regressor takes
        the sign of the copy's closed-loop output (``rive_reference`` on PID-only records: m
        +7 % with the reference sign, < 1 % with the copy's, bench_ident).
    """

    name: str = "default"
    method: Method = "rive"
    lam: float = 1.0
    p0: float = 1e6
    prefilter_tau: float | None = None
    decimation: int = 1
    dual_rate_mode: DualRateMode = "lifted"
    integrator_preserving: bool = True
    known_integrator: bool = False
    instrument: Instrument = "aux"
    coulomb: bool = False
    coulomb_deadband: float = 1e-3
    motion_gate: int = 0
    scale: float = 1e6
    theta0: tuple[float, float, float, float] | None = None
    warmup: int = 50
    trace_limit: float | None = None
    ref_kp: float = DEFAULT_GAINS.kp
    ref_ki: float = DEFAULT_GAINS.ki
    ref_kd: float = DEFAULT_GAINS.kd
    ref_d_tau: float = DEFAULT_GAINS.d_filter_tau
    ref_kaw: float = DEFAULT_GAINS.kaw
    ref_feedforward: bool = True
    ref_u_max: float = 10.0
    ref_model_gain: float = 0.05
    fast: bool = True
    excitation_velocity: float = 0.0
    excitation_hold: int = 100
    excitation_window: float = 0.01
    sign_source: SignSource = "reference"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {self.method!r}")
        BOUNDS["lam"].check("lam", self.lam)  # vcmrig.core.bounds
        BOUNDS["p0"].check("p0", self.p0)
        if self.prefilter_tau is not None:
            BOUNDS["prefilter_tau"].check("prefilter_tau", self.prefilter_tau)
        _integer("decimation", self.decimation, 1)
        BOUNDS["decimation"].check("decimation", self.decimation)
        if self.dual_rate_mode not in _DUAL:
            raise ValueError(f"dual_rate_mode must be one of {_DUAL}, got {self.dual_rate_mode!r}")
        if self.instrument not in _INSTRUMENTS:
            raise ValueError(f"instrument must be one of {_INSTRUMENTS}, got {self.instrument!r}")
        for flag in (
            "integrator_preserving",
            "known_integrator",
            "coulomb",
            "ref_feedforward",
            "fast",
        ):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(f"{flag} must be a bool, got {getattr(self, flag)!r}")
        _nonneg("coulomb_deadband", self.coulomb_deadband)
        _integer("motion_gate", self.motion_gate, 0)
        BOUNDS["estimator_scale"].check("scale", self.scale)
        if self.theta0 is not None:
            if len(self.theta0) != 4:
                raise ValueError(f"theta0 must have 4 elements, got {self.theta0!r}")
            for i, v in enumerate(self.theta0):
                _finite(f"theta0[{i}]", v)
        _integer("warmup", self.warmup, 0)
        if self.trace_limit is not None:
            _positive("trace_limit", self.trace_limit)
        for gain in ("ref_kp", "ref_ki", "ref_kd", "ref_d_tau", "ref_kaw"):
            _nonneg(gain, getattr(self, gain))
        _positive("ref_u_max", self.ref_u_max)
        if _positive("ref_model_gain", self.ref_model_gain) > 1.0:
            raise ValueError(f"ref_model_gain must be in (0, 1], got {self.ref_model_gain!r}")
        if self.sign_source not in ("reference", "model"):
            raise ValueError(
                f"sign_source must be 'reference' or 'model', got {self.sign_source!r}"
            )
        _nonneg("excitation_velocity", self.excitation_velocity)
        _integer("excitation_hold", self.excitation_hold, 0)
        _positive("excitation_window", self.excitation_window)

    @property
    def n_params(self) -> int:
        """Regression parameters: 4 (3 with a known integrator; ``2N + 1`` lifted), +1 Coulomb."""
        extra = 1 if self.coulomb else 0
        if self.lifted:
            return 2 * self.decimation + 1 + extra
        return (3 if self.known_integrator else 4) + extra

    @property
    def lifted(self) -> bool:
        """True when the exact lifted dual-rate regression is used."""
        return self.decimation > 1 and self.dual_rate_mode == "lifted"


#: Excitation monitor threshold of the shipped presets [m/s]: 5 mm/s of RMS velocity over 10 ms
#: (5 um per sample at 1 kHz, ~3.5x the sample-to-sample noise of 1 um white noise, 12x in
#: energy), held for 100 samples after the motion stopped.
EXCITATION_VELOCITY: Final = 5e-3

#: The chosen default (see "The default" in the module docstring and
#: ``tests/test_estimator_accuracy.py``): RIVE with the integrator-preserving auxiliary model,
#: known-integrator regression, Coulomb term with the friction sign from its model, a 5 ms
#: prefilter, the excitation monitor and a 3-sample motion gate; runs in the written-out fast
#: kernel.  The gate (issue 12) takes out the rows around stops and reversals (settling,
#: stick-slip), where the Coulomb sign model is wrong: on the family of ``tests/ident_family.py``
#: (10 seeds per cell) b on ``dwell_100ms`` went from 14.6 / 17.3 % median / worst off (truth
#: inside +-2 sigma in 0 of 10 runs) to 0.3 / 0.7 % (10 of 10), at some cost elsewhere (b worst
#: 5.9 % instead of 2.3 % on ``heavy_fast_2um_x2``; ``docs/ESTIMATORS.md``).
DEFAULT_ESTIMATOR: Final = EstimatorConfig(
    name="default",
    method="rive",
    lam=0.999,
    instrument="aux",
    integrator_preserving=True,
    known_integrator=True,
    coulomb=True,
    prefilter_tau=0.005,
    excitation_velocity=EXCITATION_VELOCITY,
    sign_source="model",
    motion_gate=3,
)

#: Named presets (``config/vcmrig.toml`` ``[[estimators]] preset = ...``).
PRESETS: Final[dict[str, EstimatorConfig]] = {
    "default": DEFAULT_ESTIMATOR,
    # the biased baseline: plain RLS of the paper's regression
    "rls": EstimatorConfig(
        name="rls", method="rls", lam=0.999, excitation_velocity=EXCITATION_VELOCITY
    ),
    # the paper's RIVE: u-driven auxiliary model, free integrator, no prefilter, no friction term
    "rive_paper": EstimatorConfig(
        name="rive_paper",
        method="rive",
        lam=0.999,
        instrument="aux",
        integrator_preserving=False,
        excitation_velocity=EXCITATION_VELOCITY,
    ),
    # closed-loop instruments from the reference through a copy of the servo's PID (no motion
    # gate: the default's gate was measured on the default only)
    "rive_reference": replace(
        DEFAULT_ESTIMATOR, name="rive_reference", instrument="reference", motion_gate=0
    ),
    # exact lifted dual-rate regression, Ts = 5 T (no motion gate: at N = 5 it would be an
    # 11-sample window, never measured)
    "dual_rate": replace(
        DEFAULT_ESTIMATOR,
        name="dual_rate",
        decimation=5,
        dual_rate_mode="lifted",
        known_integrator=False,
        motion_gate=0,
    ),
}


def preset_config(preset: str, name: str | None = None, **overrides: Any) -> EstimatorConfig:
    """Build a configuration from a named preset plus field overrides.

    Parameters
    ----------
    preset : str
        Key of :data:`PRESETS`.
    name : str, optional
        Estimator name (default: the preset's).
    **overrides
        Any :class:`EstimatorConfig` field.

    Raises
    ------
    ValueError
        Unknown preset or field, or an invalid value (the message names the field).
    """
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    known = set(EstimatorConfig.__dataclass_fields__)
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown estimator field(s): {', '.join(unknown)}")
    if "theta0" in overrides and overrides["theta0"] is not None:
        overrides["theta0"] = tuple(overrides["theta0"])
    cfg = replace(PRESETS[preset], **overrides)
    return cfg if name is None else replace(cfg, name=name)
