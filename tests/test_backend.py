"""The rig-adapter contract (vcmrig.runtime.backend) and the template backend's physics."""

from __future__ import annotations

import numpy as np
import pytest
from vcmrig.core.model import zoh_theta
from vcmrig.core.plant import VoiceCoilPlant
from vcmrig.runtime.backend import BackendError, RigBackend, load_backend
from vcmrig.runtime.backends.template import IdealAxis
from vcmrig.settings import load_settings, with_overrides


def test_the_emulator_and_the_template_meet_the_contract() -> None:
    s = load_settings(environ={})
    assert isinstance(IdealAxis(s), RigBackend)
    from vcmrig import build

    assert isinstance(build.build_plant(s), RigBackend) and isinstance(
        build.build_plant(s), VoiceCoilPlant
    )
    got = load_backend("vcmrig.runtime.backends.template:IdealAxis", s)
    assert isinstance(got, IdealAxis)


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("template", "package.module:Class"),
        ("vcmrig.nosuch:X", "cannot import"),
        ("vcmrig.runtime.backends.template:Nope", "has no Nope"),
        ("vcmrig.settings:Settings", "construction failed"),
        ("vcmrig.runtime.backend:BackendError", "lacks measure"),
    ],
)
def test_a_bad_backend_is_refused_with_the_reason(spec: str, why: str) -> None:
    with pytest.raises(BackendError, match=why):
        load_backend(spec, load_settings(environ={}))


def test_the_settings_refuse_a_malformed_backend() -> None:
    with pytest.raises(ValueError, match="backend"):
        load_settings(environ={"VCMRIG_RIG__BACKEND": "rm -rf /"})


def test_the_template_axis_is_the_exact_zoh_model() -> None:
    """Without quantisation the template follows y(k) = -a1 y(k-1) - a2 y(k-2) + b1 u(k-1) +
    b2 u(k-2) of G(z) for its K, Tm (paper eq. (2)), to rounding."""
    s = with_overrides(load_settings(environ={}), plant={"encoder_resolution": 0.0})
    axis = IdealAxis(s)
    a1, a2, b1, b2 = zoh_theta(axis.K, axis.Tm, axis.T)
    rng = np.random.default_rng(4)
    u = rng.uniform(-0.05, 0.05, 400)
    y = np.zeros(u.size + 1)
    for k in range(u.size):
        y[k] = axis.measure()
        axis.advance(float(u[k]))
    y[-1] = axis.measure()
    pred = -a1 * y[1:-1] - a2 * y[:-2] + b1 * u[1:] + b2 * u[:-1]
    assert np.allclose(y[2:], pred, rtol=0.0, atol=1e-12 + 1e-9 * np.max(np.abs(y)))
    assert not axis.at_end_stop
