"""Unit tests of vcmrig.core.estimators (recursion, API, fast paths, the batch, health)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from vcmrig.core.control import PID
from vcmrig.core.estimators import (
    DEFAULT_ESTIMATOR,
    PRESETS,
    EstimatorConfig,
    PIDInstrumentController,
    RecursiveEstimator,
    lifted_theta,
    make_estimator,
    preset_config,
    regression_step,
)
from vcmrig.core.estimators.batch import BatchEstimator
from vcmrig.core.model import physical_to_KTm, zoh_theta
from vcmrig.core.plant import PlantParams
from vcmrig.core.servo import DEFAULT_GAINS

from tests._closed_loop import (
    KA,
    KBEMF,
    KF,
    LoopData,
    T,
    closed_loop,
    open_loop_prbs,
    plant_params,
)

K_TRUE, TM_TRUE = physical_to_KTm(0.5, 5.0, KA, KF, KBEMF)


def _linear(params: PlantParams) -> PlantParams:
    """The same plant without Coulomb friction (an exactly linear system)."""
    return replace(params, coulomb_pos=0.0, coulomb_neg=0.0, breakaway_pos=0.0, breakaway_neg=0.0)


@pytest.fixture(scope="module")
def cl_data() -> LoopData:
    return closed_loop(1200, 3, plant_params("white", 1e-6, 1e-6))


@pytest.fixture(scope="module")
def ol_data() -> LoopData:
    return open_loop_prbs(1200, 3, plant_params("white", 1e-6, 0.0))


@pytest.fixture(scope="module")
def ol_linear() -> LoopData:
    return open_loop_prbs(1200, 1, _linear(plant_params("none", 0.0, 0.0)))


# --------------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("name", ""),
        ("method", "lms"),
        ("lam", 0.0),
        ("lam", 1.5),
        ("lam", math.nan),
        ("p0", -1.0),
        ("prefilter_tau", 0.0),
        ("decimation", 0),
        ("decimation", 2.0),
        ("dual_rate_mode", "fast"),
        ("instrument", "u"),
        ("coulomb", 1),
        ("known_integrator", "yes"),
        ("coulomb_deadband", -1e-3),
        ("motion_gate", -1),
        ("scale", 0.0),
        ("theta0", (1.0, 2.0)),
        ("warmup", -5),
        ("trace_limit", 0.0),
        ("ref_kp", -1.0),
        ("ref_u_max", 0.0),
        ("ref_model_gain", 2.0),
    ],
)
def test_config_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        EstimatorConfig(**{field: value})  # type: ignore[arg-type]


def test_theta0_entries_are_checked() -> None:
    with pytest.raises(ValueError, match=r"theta0\[2\]"):
        EstimatorConfig(theta0=(0.0, 0.5, math.inf, 0.0))


def test_presets_and_overrides() -> None:
    assert set(PRESETS) >= {"default", "rls", "rive_paper"}
    assert PRESETS["default"] is DEFAULT_ESTIMATOR
    cfg = preset_config("default", name="fastlam", lam=0.98, theta0=[-1.8, 0.8, 1e-5, 1e-5])
    assert cfg.name == "fastlam" and cfg.lam == 0.98 and cfg.theta0 == (-1.8, 0.8, 1e-5, 1e-5)
    assert cfg.coulomb == DEFAULT_ESTIMATOR.coulomb
    with pytest.raises(ValueError, match="preset"):
        preset_config("nope")
    with pytest.raises(ValueError, match="bogus"):
        preset_config("rls", bogus=1)
    with pytest.raises(ValueError, match="lam"):
        preset_config("rls", lam=2.0)
    for name, cfg in PRESETS.items():
        est = make_estimator(cfg, T)
        assert est.name == name
        assert est.Ts == pytest.approx(T * cfg.decimation)


def test_default_runs_in_the_fast_kernel_and_copy_gains_match_the_servo() -> None:
    assert make_estimator(DEFAULT_ESTIMATOR, T).uses_fast_path
    assert make_estimator(PRESETS["rls"], T).uses_fast_path
    assert make_estimator(PRESETS["rive_paper"], T).uses_fast_path
    assert not make_estimator(replace(DEFAULT_ESTIMATOR, fast=False), T).uses_fast_path
    assert not make_estimator(PRESETS["rive_reference"], T).uses_fast_path
    c = EstimatorConfig()
    g = DEFAULT_GAINS
    assert (c.ref_kp, c.ref_ki, c.ref_kd, c.ref_d_tau, c.ref_kaw) == (
        g.kp,
        g.ki,
        g.kd,
        g.d_filter_tau,
        g.kaw,
    )


# ------------------------------------------------------------------------------ recursion
def _batch_solution(
    Phi: np.ndarray, Z: np.ndarray, Y: np.ndarray, lam: float, p0: float, theta0: np.ndarray
) -> np.ndarray:
    """theta = (lam^N P0^-1 + sum lam^(N-k) z phi^T)^-1 (lam^N P0^-1 theta0 + sum lam^(N-k) z y)."""
    N, n = Phi.shape
    w = lam ** np.arange(N - 1, -1, -1)
    A = lam**N * np.eye(n) / p0 + (Z * w[:, None]).T @ Phi
    rhs = lam**N * theta0 / p0 + (Z * w[:, None]).T @ Y
    return np.linalg.solve(A, rhs)


@pytest.mark.parametrize("iv", [False, True])
@pytest.mark.parametrize("lam", [1.0, 0.99])
def test_recursion_equals_batch_normal_equations(iv: bool, lam: float) -> None:
    rng = np.random.default_rng(7)
    N, n = 400, 4
    Phi = rng.standard_normal((N, n))
    Z = Phi + 0.3 * rng.standard_normal((N, n)) if iv else Phi
    Y = Phi @ np.array([1.0, -2.0, 0.5, 3.0]) + 0.1 * rng.standard_normal(N)
    p0 = 1e3
    theta0 = np.array([0.1, 0.2, 0.3, 0.4])
    th, P = theta0.copy(), np.eye(n) * p0
    for k in range(N):
        th, P, _ = regression_step(th, P, Phi[k], Z[k], float(Y[k]), lam)
    expected = _batch_solution(Phi, Z, Y, lam, p0, theta0)
    np.testing.assert_allclose(th, expected, rtol=1e-9, atol=1e-12)
    w = lam ** np.arange(N - 1, -1, -1)
    P_batch = np.linalg.inv(lam**N * np.eye(n) / p0 + (Z * w[:, None]).T @ Phi)
    np.testing.assert_allclose(P, P_batch, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("fast", [True, False])
def test_estimator_rls_equals_batch_least_squares(ol_data: LoopData, fast: bool) -> None:
    """The estimator's RLS (P0 -> large) is the batch LS solution of the paper's regression."""
    cfg = EstimatorConfig(method="rls", fast=fast)
    est = make_estimator(cfg, T)
    est.update_many(ol_data.y, ol_data.u)
    ys = ol_data.y * cfg.scale
    u = ol_data.u
    Phi = np.column_stack((-ys[1:-1], -ys[:-2], u[1:-1], u[:-2]))
    exact = _batch_solution(Phi, Phi, ys[2:], 1.0, cfg.p0, np.zeros(4))
    np.testing.assert_allclose(est.theta_internal, exact, rtol=1e-8)
    lstsq = np.linalg.lstsq(Phi, ys[2:], rcond=None)[0]  # the P0 term is negligible
    np.testing.assert_allclose(est.theta_internal, lstsq, rtol=1e-4)


def test_paper_eq8_as_printed_goes_indefinite_the_standard_form_does_not() -> None:
    """Eq. 8 divides the whole numerator by 1 + phi'Pz; the inversion lemma divides the term."""
    rng = np.random.default_rng(1)
    P0 = np.eye(4) * 1e6
    Pp, Ps = P0.copy(), P0.copy()
    phis = rng.standard_normal((20, 4))
    for phi in phis:
        Pz = Pp @ phi
        Pp = (Pp - np.outer(Pz, phi @ Pp)) / (1.0 + phi @ Pz)  # as printed (RLS: z = phi)
        Pz = Ps @ phi
        Ps = Ps - np.outer(Pz, phi @ Ps) / (1.0 + phi @ Pz)  # standard, lam = 1
    assert np.linalg.eigvalsh(0.5 * (Pp + Pp.T)).min() < 0.0
    assert np.linalg.eigvalsh(Ps).min() > 0.0
    np.testing.assert_allclose(Ps, np.linalg.inv(np.eye(4) / 1e6 + phis.T @ phis), rtol=1e-6)


def test_micrometre_scaling_is_needed(ol_linear: LoopData) -> None:
    """With y in metres and p0 = 1e6 even noise-free RLS fails; in micrometres it is exact."""
    bad = make_estimator(EstimatorConfig(method="rls", scale=1.0), T)
    good = make_estimator(EstimatorConfig(method="rls"), T)
    for est in (bad, good):
        est.update_many(ol_linear.y, ol_linear.u)
    e_bad, e_good = bad.estimate(KA, KF, KBEMF), good.estimate(KA, KF, KBEMF)
    assert abs(e_bad.m / 0.5 - 1.0) > 0.5
    assert e_good.m == pytest.approx(0.5, rel=1e-6)
    assert e_good.b == pytest.approx(5.0, rel=1e-6)


@pytest.mark.parametrize(
    "cfg",
    [
        EstimatorConfig(method="rls"),
        EstimatorConfig(method="rive", integrator_preserving=False),
        EstimatorConfig(method="rive", known_integrator=True),
        EstimatorConfig(method="rive", prefilter_tau=0.005),
        EstimatorConfig(method="rls", known_integrator=True, prefilter_tau=0.002),
        EstimatorConfig(method="rive", instrument="reference", prefilter_tau=0.005),
    ],
    ids=["rls", "rive_paper", "rive_int", "rive_pf", "rls_int_pf", "rive_ref"],
)
def test_noise_free_linear_plant_is_recovered_exactly(cfg: EstimatorConfig) -> None:
    data = closed_loop(1200, 5, _linear(plant_params("none", 0.0, 0.0)))
    est = make_estimator(cfg, T)
    est.update_many(data.y, data.u, data.r)
    e = est.estimate(KA, KF, KBEMF)
    assert e.valid, e.reason
    assert e.m == pytest.approx(0.5, rel=1e-5)
    assert e.b == pytest.approx(5.0, rel=1e-4)
    assert pytest.approx(K_TRUE, rel=1e-6) == e.K


def test_prefilter_started_from_rest_is_exact_in_open_loop(ol_linear: LoopData) -> None:
    """u(0) != 0 (PRBS): the filter starts at rest and the start-up transient is not regressed."""
    assert abs(ol_linear.u[0]) > 0.5
    est = make_estimator(EstimatorConfig(method="rls", prefilter_tau=0.005), T)
    est.update_many(ol_linear.y, ol_linear.u)
    assert est.estimate(KA, KF, KBEMF).m == pytest.approx(0.5, rel=1e-6)


# ----------------------------------------------------------------------- fast == generic
@pytest.mark.parametrize(
    "cfg",
    [
        PRESETS["rls"],
        PRESETS["rive_paper"],
        DEFAULT_ESTIMATOR,
        replace(DEFAULT_ESTIMATOR, lam=0.98, warmup=0),
        EstimatorConfig(method="rls", known_integrator=True, coulomb=True, motion_gate=5),
        EstimatorConfig(method="rive", prefilter_tau=0.003, integrator_preserving=True),
    ],
    ids=["rls", "rive_paper", "default", "default_lam98", "rls_gate", "rive_pf"],
)
@pytest.mark.parametrize("closed", [True, False])
def test_fast_kernel_matches_reference_implementation(
    cfg: EstimatorConfig, closed: bool, cl_data: LoopData, ol_data: LoopData
) -> None:
    data = cl_data if closed else ol_data
    y = data.y.copy()
    y[600] = math.nan  # a gap restarts the signal history in both paths
    fast = make_estimator(cfg, T)
    ref = make_estimator(replace(cfg, fast=False), T)
    assert fast.uses_fast_path and not ref.uses_fast_path
    n_fast = fast.update_many(y, data.u, data.r)
    n_ref = ref.update_many(y, data.u, data.r)
    assert n_fast == n_ref == fast.n_updates > 500
    np.testing.assert_allclose(fast.theta_internal, ref.theta_internal, rtol=1e-6)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-5, atol=1e-9 * np.abs(ref.P).max())
    assert fast.health == ref.health
    assert fast.health.rejected_samples == 1


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "generic"])
def test_warmup_waits_for_a_physical_auxiliary_model(cl_data: LoopData, fast: bool) -> None:
    """With ``warmup = 0`` the integrator-preserving auxiliary model is still the zero model
    (``theta0`` = 0) after the first step: switched on then, its output would stay constant, its
    velocity sign 0, and the motion gate would never let a step through again (1 step in 1200
    samples before the warm-up waited).  It takes over once it is physical."""
    cfg = replace(DEFAULT_ESTIMATOR, warmup=0, fast=fast)
    assert cfg.motion_gate > 0
    e = make_estimator(cfg, T)
    n = e.update_many(cl_data.y, cl_data.u, cl_data.r)
    assert n == e.n_updates > 800
    assert e.health.gated_samples > 0 and not e.health.warming_up
    assert e.estimate(KA, KF, KBEMF).m == pytest.approx(0.5, rel=0.02)


def test_per_sample_update_equals_update_many(cl_data: LoopData) -> None:
    a = make_estimator(DEFAULT_ESTIMATOR, T)
    b = make_estimator(DEFAULT_ESTIMATOR, T)
    a.update_many(cl_data.y, cl_data.u, cl_data.r)
    took = [b.update(float(y), float(u), float(r)) for y, u, r in zip(*_cols(cl_data), strict=True)]
    assert sum(took) == b.n_updates == a.n_updates
    np.testing.assert_array_equal(a.theta_internal, b.theta_internal)


def _cols(d: LoopData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    assert d.r is not None
    return d.y, d.u, d.r


def test_estimators_side_by_side_are_independent(cl_data: LoopData) -> None:
    cfgs = [DEFAULT_ESTIMATOR, PRESETS["rls"], PRESETS["rive_paper"], PRESETS["dual_rate"]]
    alone = []
    for c in cfgs:
        e = make_estimator(c, T)
        e.update_many(cl_data.y, cl_data.u, cl_data.r)
        alone.append(e.theta_internal)
    together = [make_estimator(c, T) for c in cfgs]
    for y, u, r in zip(*_cols(cl_data), strict=True):
        for e in together:
            e.update(float(y), float(u), float(r))
    for e, th in zip(together, alone, strict=True):
        np.testing.assert_array_equal(e.theta_internal, th)
    # two instances of the same configuration do not share state either
    x1, x2 = make_estimator(DEFAULT_ESTIMATOR, T), make_estimator(DEFAULT_ESTIMATOR, T)
    x1.update_many(cl_data.y[:600], cl_data.u[:600], cl_data.r[:600])
    assert x2.n_updates == 0 and not np.array_equal(x1.theta_internal, x2.theta_internal)


def test_reset_restores_the_initial_state(cl_data: LoopData) -> None:
    for cfg in (DEFAULT_ESTIMATOR, replace(DEFAULT_ESTIMATOR, fast=False)):
        e = make_estimator(cfg, T)
        first = e.update_many(cl_data.y, cl_data.u, cl_data.r)
        th = e.theta_internal
        e.reset()
        assert e.n_updates == 0 and np.all(e.theta_internal == 0.0)
        np.testing.assert_array_equal(e.P, np.eye(4) * cfg.p0)
        assert e.update_many(cl_data.y, cl_data.u, cl_data.r) == first
        np.testing.assert_array_equal(e.theta_internal, th)


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "generic"])
@pytest.mark.parametrize("preset", ["default", "rls", "rive_paper", "dual_rate", "rive_reference"])
def test_restart_is_a_non_finite_sample_that_is_not_counted(
    cl_data: LoopData, preset: str, fast: bool
) -> None:
    """``restart()`` (a gap in the stream) restarts the histories exactly as a rejected sample
    does, keeps theta and P, and counts nothing as rejected."""
    cfg = replace(PRESETS[preset], fast=fast)
    y, u, r = _cols(cl_data)
    a, b = make_estimator(cfg, T), make_estimator(cfg, T)
    for e in (a, b):
        e.update_many(y[:700], u[:700], r[:700])
    th, P = a.theta_internal, a.P
    a.restart()
    np.testing.assert_array_equal(a.theta_internal, th)
    np.testing.assert_array_equal(a.P, P)
    b.update(math.nan, 0.0, 0.0)
    # samples 710.. after a gap of 10
    na = a.update_many(y[710:], u[710:], r[710:])
    nb = b.update_many(y[710:], u[710:], r[710:])
    assert na == nb > 0
    np.testing.assert_array_equal(a.theta_internal, b.theta_internal)
    assert a.health.rejected_samples == 0 and b.health.rejected_samples == 1


def test_a_gap_spanned_by_the_regression_biases_it_a_restart_does_not() -> None:
    """Samples lost in the middle of a move (a dropped trace block): fed as if contiguous, one
    regression row pairs y(k) with y(k-2) of 20 samples earlier; after ``restart()`` the
    estimate is that of the data without the gap (to the noise)."""
    d = closed_loop(1500, 5, plant_params("white", 1e-6, 1e-6))
    y, u, r = _cols(d)
    keep = np.ones(len(y), bool)
    for g in range(300, len(y) - 100, 250):  # a 20-sample hole every 250 samples, mid-motion
        keep[g : g + 20] = False
    errs = {}
    for how in ("spanned", "restart"):
        e = make_estimator(DEFAULT_ESTIMATOR, T)
        k0 = 0
        for k in range(1, len(y) + 1):
            if k == len(y) or keep[k] != keep[k - 1]:
                if keep[k0]:
                    if how == "restart":
                        e.restart()
                    e.update_many(y[k0:k], u[k0:k], r[k0:k])
                k0 = k
        est = e.estimate(KA, KF, KBEMF)
        errs[how] = abs(est.m - 0.5) / 0.5
    assert errs["restart"] < 0.05, errs
    assert errs["spanned"] > 2 * errs["restart"], errs


# -------------------------------------------------------------------------------- batch
@pytest.mark.parametrize(
    "cfg",
    [
        PRESETS["rls"],
        PRESETS["rive_paper"],
        DEFAULT_ESTIMATOR,
        replace(DEFAULT_ESTIMATOR, motion_gate=0),
        replace(DEFAULT_ESTIMATOR, motion_gate=6, excitation_velocity=0.0),
        replace(PRESETS["rls"], known_integrator=True, coulomb=True, motion_gate=4),
    ],
    ids=["rls", "paper", "def", "def_no_gate", "def_gate6_no_monitor", "rls_gate"],
)
def test_batch_rows_equal_single_estimators_shared_stream(
    cfg: EstimatorConfig, cl_data: LoopData
) -> None:
    lams = np.array([1.0, 0.999, 0.99])
    kp = make_estimator(cfg, T)._kp
    assert kp is not None
    batch = BatchEstimator(kp, 3, lam=lams)
    y = cl_data.y.copy()
    y[500] = math.nan
    for yk, uk, rk in zip(y, cl_data.u, _cols(cl_data)[2], strict=True):
        batch.update(yk, uk, rk)
    theta = batch.theta
    K, Tm = batch.KTm(T)
    for i, lam in enumerate(lams):
        single = make_estimator(replace(cfg, lam=float(lam)), T)
        single.update_many(y, cl_data.u, cl_data.r)
        np.testing.assert_allclose(theta[i], single.theta_internal, rtol=1e-8)
        np.testing.assert_allclose(batch.theta_si[i], single.theta, rtol=1e-8)
        e = single.estimate(KA, KF, KBEMF)
        assert (K[i], Tm[i]) == (pytest.approx(e.K, rel=1e-8), pytest.approx(e.Tm, rel=1e-8))
        np.testing.assert_allclose(batch.P[i], single.P, rtol=1e-5, atol=1e-9 * single.P.max())
        assert batch.n_updates[i] == single.n_updates
        assert batch.rejected[i] == 1
        assert batch.gated[i] == single.health.gated_samples
        assert batch.idle[i] == single.idle_samples
    assert (batch.gated > 0).all() == (cfg.motion_gate > 0)


def test_batch_rows_equal_single_estimators_separate_streams(ol_data: LoopData) -> None:
    other = open_loop_prbs(1200, 11, plant_params("ar1", 1e-6, 1e-6))
    kp = make_estimator(DEFAULT_ESTIMATOR, T)._kp
    assert kp is not None
    batch = BatchEstimator(kp, 2)
    Y = np.column_stack((ol_data.y, other.y))
    U = np.column_stack((ol_data.u, other.u))
    Y[300, 1] = math.inf  # a gap in one stream only
    for k in range(Y.shape[0]):
        batch.update(Y[k], U[k])
    for i in range(2):
        single = make_estimator(DEFAULT_ESTIMATOR, T)
        single.update_many(Y[:, i], U[:, i])
        np.testing.assert_allclose(batch.theta[i], single.theta_internal, rtol=1e-8)
        assert batch.rejected[i] == single.health.rejected_samples == i
        assert batch.gated[i] == single.health.gated_samples > 0  # the default's gate
        assert batch.n_updates[i] == single.n_updates


def test_batch_rejects_bad_arguments() -> None:
    kp = make_estimator(DEFAULT_ESTIMATOR, T)._kp
    assert kp is not None
    with pytest.raises(ValueError, match="n must"):
        BatchEstimator(kp, 0)
    with pytest.raises(ValueError, match="lam"):
        BatchEstimator(kp, 3, lam=[1.0, 1.1, 0.9])


# ------------------------------------------------------------------------------- health
@pytest.mark.parametrize("fast", [True, False])
def test_covariance_blowup_resets_p_and_keeps_the_last_good_theta(
    fast: bool, cl_data: LoopData
) -> None:
    cfg = replace(PRESETS["rls"], lam=0.9, fast=fast, trace_limit=4e6 * 1.05)
    est = make_estimator(cfg, T)
    r = _cols(cl_data)[2]
    est.update_many(cl_data.y[:200], cl_data.u[:200], r[:200])
    th_good = est.theta_internal
    # a dwell (no excitation): P grows by 1/lam per sample until the trace limit trips
    for _ in range(400):
        est.update(float(cl_data.y[199]), 0.0, float(r[199]))
    h = est.health
    assert h.blowup_events >= 1 and h.resets == h.blowup_events
    assert "trace" in h.last_event
    assert np.trace(est.P) <= cfg.trace_limit  # type: ignore[operator]
    assert np.isfinite(est.theta_internal).all()
    assert np.abs(est.theta_internal - th_good).max() < 1.0  # parameters not thrown away


@pytest.mark.parametrize("fast", [True, False])
def test_non_finite_results_reset_and_non_finite_inputs_are_skipped(fast: bool) -> None:
    est = make_estimator(replace(PRESETS["rls"], fast=fast), T)
    rng = np.random.default_rng(3)
    for _ in range(50):
        est.update(float(rng.standard_normal()) * 1e-3, float(rng.standard_normal()))
    th = est.theta_internal
    assert not est.update(math.nan, 1.0)
    assert not est.update(1e-3, math.inf)
    assert not est.update(1e-3, 1.0, math.nan)
    assert est.health.rejected_samples == 3
    np.testing.assert_array_equal(est.theta_internal, th)
    for v in (1e300, -1e300, 1e300):  # overflow inside the update
        est.update(v, 1.0)
    h = est.health
    assert h.nan_events + h.singular_events + h.blowup_events >= 1
    assert np.isfinite(est.theta_internal).all() and np.isfinite(est.P).all()
    assert not h.ok or h.resets >= 1


def test_indefinite_rls_covariance_is_detected() -> None:
    """A corrupted (indefinite) RLS covariance triggers a reset to p0 I."""
    for fast in (True, False):
        est = make_estimator(replace(PRESETS["rls"], fast=fast), T)
        rng = np.random.default_rng(4)
        for _ in range(10):
            est.update(float(rng.standard_normal()) * 1e-3, float(rng.standard_normal()))
        if fast:  # P := -I
            est._fs[4:20] = (-np.eye(4)).ravel().tolist()
        else:
            est._P = -np.eye(4)
        for _ in range(3):
            est.update(float(rng.standard_normal()) * 1e-3, float(rng.standard_normal()))
        assert est.health.indefinite_events >= 1, fast


# ------------------------------------------------------------------------------ readouts
def test_estimate_readouts_and_invalid_theta(cl_data: LoopData) -> None:
    est = make_estimator(DEFAULT_ESTIMATOR, T)
    e0 = est.estimate(KA, KF, KBEMF)
    assert not e0.valid and e0.reason  # theta0 = 0: no physical parameters, and says so
    est.update_many(cl_data.y, cl_data.u, cl_data.r)
    e = est.estimate(KA, KF, KBEMF)
    assert e.valid
    th = est.theta
    assert th.shape == (4,) and 1.0 + th[0] + th[1] == pytest.approx(0.0, abs=1e-12)
    structured = zoh_theta(e.K, e.Tm, T)  # same pole and gain; the b1/b2 split is free
    assert th[1] == pytest.approx(structured[1], rel=1e-12)
    assert th[2] + th[3] == pytest.approx(structured[2] + structured[3], rel=1e-9)
    assert est.covariance_diag.shape == (4,)
    assert est.coulomb_volts == pytest.approx(0.3 / (KA * KF), rel=0.1)
    assert math.isnan(make_estimator(PRESETS["rls"], T).coulomb_volts)


def test_integrator_preserving_auxiliary_model(cl_data: LoopData) -> None:
    """The instrument model's integrator root is exactly at z = 1 (1 + a1 + a2 = 0)."""
    est = make_estimator(replace(DEFAULT_ESTIMATOR, known_integrator=False, coulomb=False), T)
    est.update_many(cl_data.y, cl_data.u, cl_data.r)
    est._sync()
    fa1, fa2 = est._theta_fast[:2]
    assert fa1 == -(1.0 + fa2)
    free = est.theta
    assert abs(1.0 + free[0] + free[1]) > 1e-9  # the estimate itself is not constrained


def test_pid_instrument_controller_is_the_servo_pid() -> None:
    copy = PIDInstrumentController(DEFAULT_GAINS, T, 10.0, feedforward=False)
    pid = PID(DEFAULT_GAINS, T, -10.0, 10.0)
    rng = np.random.default_rng(0)
    r_prev = 0.0
    for k in range(200):
        r = 1e-3 * math.sin(k / 20.0)
        y = r + 1e-5 * float(rng.standard_normal())
        if k == 0:
            pid.reset(y)  # the copy starts bumpless on its first sample
        assert copy.step(r, y) == pytest.approx(pid.step(r, y, 0.0, (r - r_prev) / T), rel=1e-12)
        r_prev = r


# ----------------------------------------------------------------------------- dual rate
def test_lifted_theta_satisfies_the_lifted_difference_equation() -> None:
    N = 4
    lt = lifted_theta(K_TRUE, TM_TRUE, T, N)
    pole, h = lt[0], lt[1:]
    assert pole == pytest.approx(math.exp(-N * T / TM_TRUE))
    assert h.sum() == pytest.approx(K_TRUE * N * T * (1.0 - pole), rel=1e-12)
    a1, a2, b1, b2 = zoh_theta(K_TRUE, TM_TRUE, T)
    rng = np.random.default_rng(2)
    u = rng.standard_normal(300)
    y = np.zeros(300)
    for k in range(2, 300):
        y[k] = -a1 * y[k - 1] - a2 * y[k - 2] + b1 * u[k - 1] + b2 * u[k - 2]
    for k in range(2 * N + 2, 300):
        lhs = y[k] - (1.0 + pole) * y[k - N] + pole * y[k - 2 * N]
        assert lhs == pytest.approx(float(h @ u[k - 1 : k - 2 * N - 1 : -1]), abs=1e-15)


@pytest.mark.parametrize("N", [2, 5])
def test_lifted_dual_rate_is_exact_block_mean_is_biased(N: int, ol_linear: LoopData) -> None:
    res = {}
    for mode in ("lifted", "mean"):
        for method in ("rls", "rive"):
            cfg = EstimatorConfig(method=method, decimation=N, dual_rate_mode=mode)  # type: ignore[arg-type]
            est = make_estimator(cfg, T)
            est.update_many(ol_linear.y, ol_linear.u)
            assert est.Ts == pytest.approx(N * T)
            res[mode, method] = est.estimate(KA, KF, KBEMF)
    for method in ("rls", "rive"):
        assert res["lifted", method].m == pytest.approx(0.5, rel=1e-6)
        assert pytest.approx(K_TRUE, rel=1e-6) == res["lifted", method].K
        assert abs(res["mean", method].m / 0.5 - 1.0) > 0.02  # the block mean's built-in bias


def test_theta0_is_used(cl_data: LoopData) -> None:
    th0 = tuple(float(v) for v in zoh_theta(K_TRUE, TM_TRUE, T))
    est = make_estimator(replace(PRESETS["rls"], theta0=th0), T)  # type: ignore[arg-type]
    np.testing.assert_allclose(est.theta, th0, rtol=1e-12)
    e = est.estimate(KA, KF, KBEMF)
    assert e.valid and e.m == pytest.approx(0.5)
    lifted = make_estimator(replace(PRESETS["dual_rate"], theta0=None), T)
    assert lifted.theta.shape == (4,) and np.isnan(lifted.theta).all()
    assert not lifted.estimate(KA, KF, KBEMF).valid


def test_update_many_checks_lengths() -> None:
    est = make_estimator(DEFAULT_ESTIMATOR, T)
    with pytest.raises(ValueError, match="same length"):
        est.update_many([0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="r must"):
        est.update_many([0.0, 1.0], [0.0, 0.0], [0.0])
    assert isinstance(est, RecursiveEstimator)
