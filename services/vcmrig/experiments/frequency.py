"""Frequency response on a running stack (one ``excitation`` move) or on the in-process loop,
estimated by :mod:`vcmrig.frf` (see :mod:`vcmrig.experiments`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vcmrig import build
from vcmrig.experiments.capture import json_safe
from vcmrig.experiments.stack import ExperimentError, Stack
from vcmrig.runtime import messages as m

_OFF = {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}


async def run_frf(stack: Stack, req: dict[str, Any]) -> dict[str, Any]:
    """The FRF experiment of request ``req`` (``excitation``, ``source`` live | simulation,
    ``compensation``, ``min_coherence``)."""
    from vcmrig import frf

    s = stack.settings
    T = s.rig.T
    try:
        spec = frf.spec_from_dict(req.get("excitation"), T)
    except (TypeError, ValueError) as exc:
        raise ExperimentError(f"excitation: {exc}") from exc
    min_coh = float(req.get("min_coherence", 0.9))
    comp = bool(req.get("compensation", False))
    if req.get("source", "live") == "simulation":
        stack.report(f"simulating {spec.duration(T):.1f} s of excitation")
        try:
            out = await stack.compute(
                frf.run_frf_sim, s, spec, compensation=comp, min_coherence=min_coh
            )
        except ValueError as exc:
            raise ExperimentError(str(exc)) from exc
        return json_safe(out)
    st = stack.latest_status
    if st is None:
        raise ExperimentError("no controller status received: is the controller running?")
    if st.state != "idle":
        raise ExperimentError(f"the controller is {st.state}, not idle")
    centre = float(st.r)
    saved = await stack.compensation()
    try:
        if not comp:
            await stack.set_compensation(_OFF)
        stack.check()
        params = m.ExcitationParams(**{f: getattr(spec, f) for f in frf.SPEC_FIELDS})
        mid, data, rig, k_start = await stack.excite(centre, params, spec.duration(T))
    finally:
        await stack.restore_compensation(saved)
    stack.report("estimating")
    if not data:
        raise ExperimentError(f"no samples of {mid} captured")
    k0 = k_start if k_start is not None else int(data["k"][0])
    # the Welch estimates and the model overlay take seconds on a loaded host: in a worker
    # process (in a thread they would hold the GIL and starve the API's Zenoh callbacks)
    out = await stack.compute(live_frf, data, rig, spec, centre, s, frf_model(stack), min_coh, k0)
    out["move_id"] = mid
    return json_safe(out)


def frf_model(stack: Stack) -> tuple[dict[str, float], str, dict[str, float] | None]:
    """(K, Tm) of the compensation source's last valid estimate (else nominal), its name, and
    the emulator's truth (None on hardware)."""
    from vcmrig import frf

    s = stack.settings
    params = stack.latest_params
    model, source = frf.nominal_KTm(s), "nominal"
    st = stack.latest_status
    names = [st.params_source] if st is not None and st.params_source else []
    names += [s.compensation_source() or "", *sorted(params)]
    for name in names:
        p = params.get(name)
        if p is not None and p.valid and math.isfinite(p.K) and math.isfinite(p.Tm):
            model, source = {"K": p.K, "Tm": p.Tm}, f"estimator {name}"
            break
    tr = stack.latest_truth
    truth = None if tr is None else {"K": tr.K, "Tm": tr.Tm}
    return model, source, truth


def live_frf(
    data: dict[str, np.ndarray],
    rig: dict[str, np.ndarray],
    spec: Any,
    centre: float,
    s: Any,
    model: tuple[dict[str, float], str, dict[str, float] | None],
    min_coherence: float,
    k0: int,
) -> dict[str, Any]:
    """FRF result from the ``controller/status`` samples of one excitation move.

    ``k0`` is the move's activation step (its ``move_started`` event); signal sample ``j`` is the
    reference at ``k0 + 1 + j`` (CONTRACTS.md). ``y`` and the command the rig really applied
    over ``[t_k, t_k+1)`` come from ``rig/state`` (a late controller command is held by the rig;
    the status ``u`` of ``k - 1`` would then be wrong), ``r`` from ``controller/status``.
    Missing samples in the analysed window are an error (no guessing).
    """
    from vcmrig import frf
    from vcmrig.core.excitation import excitation_signal

    T = s.rig.T
    off, length = frf.window(spec)
    want = k0 + 1 + off + np.arange(length)

    def index(k: np.ndarray, what: str) -> np.ndarray:
        pos = np.searchsorted(k, want)
        if k.size == 0 or pos[-1] >= k.size or not np.array_equal(k[pos], want):
            got = int(np.count_nonzero(np.isin(want, k)))
            raise ExperimentError(
                f"{want.size - got} of {want.size} {what} samples of the analysed window are "
                "missing (subscriber overrun?); repeat the run"
            )
        return pos

    ps = index(data["k"], "controller/status")
    pr = index(rig["k"], "rig/state")
    y = rig["y"][pr]
    u_applied = rig["u"][pr]
    r = data["r"][ps]
    if spec.injection == "reference":
        x = r - centre
    else:
        sig = np.concatenate([[0.0], excitation_signal(spec, T)])
        x = sig[want - k0 - 1]
    est = frf.estimate_frf(spec, T, x, y, u_applied, r - y)
    (mdl, source, truth) = model
    out = frf.frf_result(
        spec,
        est,
        T=T,
        gains=build.pid_gains(s),
        model=mdl,
        truth=truth,
        min_coherence=min_coherence,
    )
    out["model"]["source"] = source
    out["source"] = "live"
    out["max_abs_u"] = float(np.abs(u_applied).max())
    out["max_abs_error"] = float(np.abs(r - y).max())
    out["max_command_age"] = int(data["command_age"][ps].max())
    return out
