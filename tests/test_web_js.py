"""The dashboard's pure JS modules under node: web/test/*.test.mjs (node --test), the FFT module
against numpy/scipy on the same data, and the unit table against :mod:`vcmrig.units`."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import get_window
from vcmrig import units

WEB = Path(__file__).resolve().parents[1] / "web"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="node is not installed (make web needs it)")


def _node_module(script: str, stdin: str = "") -> object:
    """Run an ES-module script with node in web/ and parse its JSON output."""
    assert NODE is not None
    p = subprocess.run(
        [NODE, "--input-type=module", "-e", script],
        cwd=WEB,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_node_unit_tests_pass() -> None:
    assert NODE is not None
    p = subprocess.run(
        [NODE, "--test", "test/"], cwd=WEB, capture_output=True, text=True, timeout=120, check=False
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "# fail 0" in p.stdout


SPECTRUM = """
import { readFileSync } from "node:fs";
import { amplitudeSpectrum } from "./src/js/fft.js";
const { x, dt } = JSON.parse(readFileSync(0, "utf8"));
const s = amplitudeSpectrum(Float64Array.from(x), dt);
console.log(JSON.stringify({ f: Array.from(s.f), amp: Array.from(s.amp), peak: s.peak, df: s.df }));
"""


@pytest.mark.parametrize("n", [1000, 1024, 4999, 8192])
def test_js_spectrum_equals_numpy(n: int) -> None:
    """Hann window, mean removed, one-sided amplitude: the JS module (radix-2, Bluestein for
    other lengths) against numpy.fft.rfft with scipy's periodic Hann window."""
    rng = np.random.default_rng(n)
    dt = 1e-3
    t = np.arange(n) * dt
    x = 2e-6 * np.sin(2 * np.pi * 37.0 * t + 0.3) + 0.5e-6 * rng.standard_normal(n) + 1e-3
    out = _node_module(SPECTRUM, json.dumps({"x": x.tolist(), "dt": dt}))
    assert isinstance(out, dict)
    w = get_window("hann", n)
    spec = np.abs(np.fft.rfft((x - x.mean()) * w)) / w.sum()
    spec[1 : (n + 1) // 2] *= 2.0  # one-sided: every bin but DC and (even n) Nyquist
    f = np.fft.rfftfreq(n, dt)
    np.testing.assert_allclose(out["f"], f, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out["amp"], spec, rtol=1e-7, atol=1e-9 * spec.max())
    assert abs(out["peak"]["f"] - 37.0) <= out["df"]
    assert out["peak"]["amp"] == pytest.approx(2e-6, rel=0.16)  # Hann scalloping <= 1.42 dB


def test_js_unit_table_equals_python() -> None:
    js = _node_module(
        'import { QUANTITIES, SYSTEMS } from "./src/js/units.js";'
        "console.log(JSON.stringify({ QUANTITIES, SYSTEMS }));"
    )
    assert isinstance(js, dict)
    assert js["SYSTEMS"] == list(units.SYSTEMS)
    py = {
        kind: {s: [u, f] for s, (u, f) in systems.items()}
        for kind, systems in units.QUANTITIES.items()
    }
    assert js["QUANTITIES"] == py


def test_python_units() -> None:
    assert units.show(0.005, "length", "mm") == "5 mm"
    assert units.show(1.234e-6, "error", "mm") == "1.234 um"
    assert units.show(1.234e-6, "error", "si") == "1.234e-06 m"
    assert units.show(0.05, "time", "mm") == "50 ms"
    assert units.unit("acceleration", "mm") == "mm/s²"
    assert units.unit("acceleration", "mm", ascii_only=True) == "mm/s^2"
    with pytest.raises(ValueError, match="units must be one of si, mm"):
        units.unit("length", "inch")
