"""The scalar estimator kernels (vcmrig.core.estimators.kernels) against the reference
implementation.

Every option set an ``EstimatorConfig`` can reach on the fast path is run through the general
kernel and compared with ``RecursiveEstimator._update_generic`` (``fast=False``); the written-out
default kernel is compared with the general one bit for bit, health events included; splitting a
record into blocks (as the runtime and the in-process simulation do) changes nothing.
"""

from __future__ import annotations

import inspect
import itertools
import math
import struct
from dataclasses import replace

import numpy as np
import pytest
from vcmrig.core.estimators import (
    DEFAULT_ESTIMATOR,
    EXCITATION_VELOCITY,
    PRESETS,
    EstimatorConfig,
    RecursiveEstimator,
    kernels,
    make_estimator,
)
from vcmrig.core.estimators.kernels import (
    STATE_FIELDS,
    KernelParams,
    initial_state,
    run_kernel4,
    select_kernel,
)

from tests._closed_loop import LoopData, T, closed_loop, plant_params


def _record() -> tuple[list[float], list[float], list[float]]:
    """Closed-loop moves, a 250-sample hold (the excitation monitor goes idle), a non-finite
    sample (the history restarts) and more moves."""
    d: LoopData = closed_loop(700, 5, plant_params("white", 1e-6, 1e-6))
    assert d.r is not None
    y, u, r = d.y.tolist(), d.u.tolist(), d.r.tolist()
    k = 380
    hold = 250
    return (
        y[:k] + [y[k - 1]] * hold + [math.nan] + y[k:],
        u[:k] + [u[k - 1]] * hold + [0.5] + u[k:],
        r[:k] + [r[k - 1]] * hold + [r[k - 1]] + r[k:],
    )


@pytest.fixture(scope="module")
def record() -> tuple[list[float], list[float], list[float]]:
    return _record()


def _configs() -> list[tuple[str, EstimatorConfig, bool]]:
    """Every fast-path option set: method, layout (known integrator <=> Coulomb term), prefilter,
    motion gate, integrator-preserving auxiliary model (RIVE only: RLS has none), lam = 1,
    excitation monitor, and with or without r (the friction sign from r or from the model)."""
    out = []
    for method, intl, pf, gate, pres, lam1, exc, with_r in itertools.product(
        ("rls", "rive"), *[(False, True)] * 7
    ):
        if method == "rls" and pres:
            continue
        cfg = EstimatorConfig(
            method=method,
            lam=1.0 if lam1 else 0.995,
            known_integrator=intl,
            coulomb=intl,
            prefilter_tau=0.003 if pf else None,
            motion_gate=5 if gate else 0,
            integrator_preserving=pres,
            excitation_velocity=EXCITATION_VELOCITY if exc else 0.0,
            sign_source="reference" if with_r else "model",
            warmup=30,
        )
        flags = [method, "int" if intl else "free", "pf" * pf, "gate" * gate, "pres" * pres]
        flags += ["lam1" * lam1, "exc" * exc, "r" if with_r else "no_r"]
        out.append(("-".join(f for f in flags if f), cfg, with_r))
    return out


CONFIGS = _configs()


def test_the_option_sets_are_all_distinct_kernel_flag_sets() -> None:
    seen = set()
    for _, cfg, with_r in CONFIGS:
        kp = make_estimator(cfg, T)._kp
        assert kp is not None
        seen.add(
            (
                with_r,
                kp.alpha > 0.0,
                kp.need_sign,
                kp.iv,
                kp.integrator_layout,
                kp.coulomb,
                kp.gate_window > 0,
                kp.preserving and kp.iv,
                kp.lam == 1.0,
                kp.exc_thr > 0.0,
            )
        )
    assert len(seen) == len(CONFIGS) == 192


@pytest.mark.parametrize(("cfg", "with_r"), [c[1:] for c in CONFIGS], ids=[c[0] for c in CONFIGS])
def test_general_kernel_matches_reference_implementation(
    cfg: EstimatorConfig, with_r: bool, record: tuple[list[float], list[float], list[float]]
) -> None:
    y, u, r = record
    fast = make_estimator(cfg, T)
    ref = make_estimator(replace(cfg, fast=False), T)
    assert fast.uses_fast_path and not ref.uses_fast_path
    kp = fast._kp
    assert kp is not None
    chosen = make_estimator(cfg, T)  # with the kernel select_kernel picks
    general = kernels._kernel_general
    fast._fast = (kp, general, general)  # this one always runs the general kernel
    n_fast = fast.update_many(y, u, r)
    n_ref = ref.update_many(y, u, r)
    assert chosen.update_many(y, u, r) == n_fast
    assert _bits(chosen._fs) == _bits(fast._fs)
    # sign_source="model" drops r before the kernel
    assert (select_kernel(kp, with_r) is general) != kernels.default_kernel_applies(kp, with_r)
    assert n_fast == n_ref == fast.n_updates > 50
    np.testing.assert_allclose(fast.theta_internal, ref.theta_internal, rtol=1e-6)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-5, atol=1e-9 * np.abs(ref.P).max())
    assert fast.health == ref.health
    assert fast.health.rejected_samples == 1
    assert fast.idle_samples == ref.idle_samples
    assert fast.excited == ref.excited
    if cfg.excitation_velocity > 0.0 and not cfg.motion_gate:
        assert fast.idle_samples > 0  # the hold was seen as rest (the gate skips it first)
    if cfg.motion_gate:
        assert fast.health.gated_samples > 0
    assert fast.residual_variance == pytest.approx(ref.residual_variance, rel=1e-6)
    if kp.iv:
        assert not fast.health.warming_up  # the auxiliary model took over from the RLS warm-up


def _bits(st: list[float]) -> list[bytes]:
    return [struct.pack("<d", float(v)) for v in st]


def _run_blocks(
    fn: kernels.KernelFn,
    kp: KernelParams,
    y: list[float],
    u: list[float],
    r: list[float] | None,
    sizes: list[int],
) -> tuple[list[float], list[tuple[str, str]], int]:
    st = initial_state([0.0] * 4, kp.p0, [0.0] * 5)
    events: list[tuple[str, str]] = []
    took = 0
    i = 0
    for n in sizes:
        j = min(i + n, len(y))
        took += int(fn(st, kp, y[i:j], u[i:j], None if r is None else r[i:j], events))
        i = j
    assert i == len(y)
    return st, events, took


def _blocks(n: int, seed: int) -> list[int]:
    rng = np.random.default_rng(seed)
    sizes = [int(v) for v in rng.integers(0, 41, size=n)]  # empty blocks included
    while sum(sizes) < n:
        sizes.append(20)
    return sizes


def _with_trouble(y: list[float], u: list[float]) -> tuple[list[float], list[float]]:
    """The record followed by overflowing samples (non-finite results and resets) and more data."""
    return [*y, 1e300, -1e300, 1e300, 1e-3, -1e-3, *y[:300]], [*u, *[1.0] * 5, *u[:300]]


@pytest.mark.parametrize(
    "cfg",
    [
        DEFAULT_ESTIMATOR,
        replace(DEFAULT_ESTIMATOR, motion_gate=0),
        replace(DEFAULT_ESTIMATOR, lam=1.0, warmup=0),
        # covariance blow-ups: with the gate P never grows past p0 I on this record (the steps
        # are taken in motion only), so they are provoked without it
        replace(DEFAULT_ESTIMATOR, lam=0.9, trace_limit=4e6 * 1.05, motion_gate=0),
    ],
    ids=["default", "no_gate", "lam1_no_warmup", "blowup"],
)
def test_default_kernel_equals_general_kernel_bit_for_bit(
    cfg: EstimatorConfig, record: tuple[list[float], list[float], list[float]]
) -> None:
    y, u = _with_trouble(*record[:2])
    kp = make_estimator(cfg, T)._kp
    assert kp is not None
    assert select_kernel(kp, False) is kernels._kernel_default
    assert select_kernel(kp, True) is kernels._kernel_general  # sign from r: general
    whole = [len(y)]
    a = _run_blocks(kernels._kernel_default, kp, y, u, None, whole)
    b = _run_blocks(kernels._kernel_general, kp, y, u, None, whole)
    assert _bits(a[0]) == _bits(b[0])
    assert a[1] == b[1] and a[2] == b[2]
    kinds = {kind for kind, _ in a[1]}
    assert "nan" in kinds or "singular" in kinds  # the overflow is detected in both
    if cfg.trace_limit is not None:
        assert "blowup" in kinds
    st = dict(zip(STATE_FIELDS, a[0], strict=True))
    assert st["rejected"] == 1 and st["idle"] > 0 and st["gen"] == 1.0
    assert (st["gated"] > 0) == (cfg.motion_gate > 0)


@pytest.mark.parametrize("preset", ["default", "rls", "rive_paper"])
@pytest.mark.parametrize("with_r", [True, False])
def test_blocks_of_any_size_give_the_same_state(
    preset: str, with_r: bool, record: tuple[list[float], list[float], list[float]]
) -> None:
    """One call, blocks of 0..40 samples, or one sample at a time: the same state bit for bit
    (the runtime's estimator and the in-process simulation feed the kernel in trace blocks)."""
    y, u = _with_trouble(*record[:2])
    r = record[2] + record[2][-1:] * 5 + record[2][:300] if with_r else None
    kp = make_estimator(PRESETS[preset], T)._kp
    assert kp is not None
    fn = select_kernel(kp, with_r)
    one = _run_blocks(fn, kp, y, u, r, [len(y)])
    for sizes in (_blocks(len(y), 1), [1] * len(y)):
        other = _run_blocks(fn, kp, y, u, r, sizes)
        assert _bits(other[0]) == _bits(one[0])
        assert other[1] == one[1] and other[2] == one[2]
    st = initial_state([0.0] * 4, kp.p0, [0.0] * 5)
    assert run_kernel4(st, kp, y, u, r, []) == one[2]
    assert _bits(st) == _bits(one[0])


def test_estimator_update_paths_agree(record: tuple[list[float], list[float], list[float]]) -> None:
    """update() per sample, update_many() in blocks and in one call: identical estimators."""
    y, u, r = record
    whole = make_estimator(DEFAULT_ESTIMATOR, T)
    whole.update_many(y, u, r)
    blocks = make_estimator(DEFAULT_ESTIMATOR, T)
    i = 0
    for n in _blocks(len(y), 2):
        blocks.update_many(y[i : i + n], u[i : i + n], r[i : i + n])
        blocks.theta  # noqa: B018 - a read-out between blocks changes nothing
        i += n
    single = make_estimator(DEFAULT_ESTIMATOR, T)
    took = sum(single.update(a, b, c) for a, b, c in zip(y, u, r, strict=True))
    assert took == whole.n_updates == blocks.n_updates == single.n_updates
    for e in (blocks, single):
        np.testing.assert_array_equal(e.theta_internal, whole.theta_internal)
        np.testing.assert_array_equal(e.P, whole.P)
        assert e.health == whole.health and e.idle_samples == whole.idle_samples


def test_no_generated_code() -> None:
    """The kernels are ordinary functions that ruff, mypy, coverage and a debugger read."""
    src = inspect.getsource(kernels)
    assert "exec(" not in src and "compile(" not in src
    for fn in (kernels._kernel_general, kernels._kernel_default):
        assert inspect.getsourcefile(fn) == kernels.__file__
    assert RecursiveEstimator.fast_path_supported(DEFAULT_ESTIMATOR)
