"""Checks of an experiment's result against the emulator's truth, one of each for the suites that
run the procedures through the API (tests/api) and the command line (tests/runtime): the same
procedure, so the same bounds."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from vcmrig import frf

#: relative tolerance of the friction fit and the breakaway forces against the truth
FRICTION_REL = 0.10


def assert_friction_matches_truth(res: Mapping[str, Any]) -> None:
    """A friction result (``breakaway`` on): the fitted Coulomb levels each way and ``b``, and the
    breakaway force of the open-loop ramp each way, within :data:`FRICTION_REL` of its truth."""
    fit, truth = res["fit"], res["truth"]
    why = {"fit": fit, "points": res["points"], "disturbed": res["disturbed"]}
    assert fit["coulomb_pos"] == pytest.approx(truth["coulomb_pos"], rel=FRICTION_REL), why
    assert fit["coulomb_neg"] == pytest.approx(truth["coulomb_neg"], rel=FRICTION_REL), why
    assert fit["b"] == pytest.approx(truth["b"], rel=FRICTION_REL), why
    # the paper's breakaway test: open-loop ramps each way (controller state "openloop")
    ba = res["breakaway"]
    assert ba["method"] == "open-loop ramp", ba
    assert ba["pos"]["force"] == pytest.approx(truth["breakaway_pos"], rel=FRICTION_REL), ba
    assert ba["neg"]["force"] == pytest.approx(truth["breakaway_neg"], rel=FRICTION_REL), ba


def assert_frf_matches_truth(res: Mapping[str, Any]) -> None:
    """A live FRF result: the measured plant magnitude is within 1 dB of the emulator's true
    G(z) at 20 or more lines at or above 10 Hz with coherence over 0.9 (Coulomb friction bends
    the lowest lines)."""
    f = np.asarray(res["measured"]["f"])
    coh = np.asarray(res["measured"]["P"]["coherence"])
    truth = res["truth"]
    G = frf.plant_tf(truth["K"], truth["Tm"], res["T"])
    h = frf.model_response(G, f)
    dmag = np.asarray(res["measured"]["P"]["mag_db"]) - 20 * np.log10(np.abs(h))
    ok = (coh > 0.9) & (f >= 10.0)
    assert ok.sum() >= 20
    assert np.abs(dmag[ok]).max() < 1.0
