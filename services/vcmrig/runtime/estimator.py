"""``vcmrig estimator``: on-line estimators on the rig/state stream, never on the control path.

The Zenoh callbacks only append ``rig/state`` samples (k, y, u) and ``controller/status``
references r(k) to buffers; the main thread (on the auxiliary CPUs) runs every configured
estimator on each sample in order, with ``r(k)`` when the controller publishes it (closed-loop
instruments), and publishes ``estimator/params/<name>`` after each sample k with
``(k + 1) % N == 0``, ``N = rate_hz / params_rate_hz`` -- the same instants as ``vcmrig simulate``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Literal

from vcmrig import build
from vcmrig.core.estimators import RecursiveEstimator, make_estimator, preset_config
from vcmrig.runtime import messages as m
from vcmrig.runtime.history import History, capacity, serve_history
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC
from vcmrig.runtime.node import Node, ready_line, setup_logging
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.runtime.timing import setup_process
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.runtime.estimator")
REF_LAG = 50  # process a sample without its reference once this many newer samples are queued
REF_WAIT_S = 0.05


def health_text(est: RecursiveEstimator) -> str:
    h = est.health
    if h.warming_up:
        return "warmup"
    if h.ok:
        return "ok"
    return f"reset: {h.last_event}" if h.last_event else "reset"


class EstimatorProcess:
    """Buffers filled by callbacks, drained by :meth:`run` on the main thread."""

    def __init__(self, node: Node, settings: Settings) -> None:
        self.node = node
        self.s = settings
        self.T = settings.rig.T
        p = settings.plant
        self.Ka, self.Kf, self.Kbemf = p.ka, p.kf, p.kbemf
        rt = settings.runtime
        self.N = max(1, round(settings.rig.rate_hz / rt.params_rate_hz))
        self.delay = rt.lockstep_params_delay
        # the reference of every sample comes in controller/trace blocks: wait for it (bounded)
        self.use_wait = True
        self.ref_lag = max(REF_LAG, 3 * rt.trace_block)
        self.ref_wait_s = max(REF_WAIT_S, 3 * rt.trace_block * settings.rig.T)
        self.ests: list[RecursiveEstimator] = build.build_estimators(settings)
        self._states: deque[tuple[int, float, float, int, int]] = deque()
        self._refs: dict[int, float] = {}
        self._wake = threading.Event()
        self._ops: deque[Callable[[], None]] = deque()
        self.controller_alive = False
        self.epoch: int | None = None
        self.last_k = -1
        self.last_r: float | None = None
        self.samples = self.gaps = self.published = 0
        self._waiting_since = 0.0
        self._pubs: dict[str, Any] = {}
        self._hists: dict[str, History] = {}  # per estimator, for <params key>/history
        self._hist_len = capacity(rt.history_s, rt.params_rate_hz)
        self._idle_since: dict[str, int] = {}
        keys = node.keys
        # every sample, in blocks (never on the loop's critical path)
        node.subscribe(keys.rig_trace, m.RigTrace, self._on_rig_trace)
        node.subscribe(keys.controller_trace, m.ControllerTrace, self._on_controller_trace)
        node.watch_alive("controller", self._on_controller_alive)
        node.serve(keys.request("estimator", "config"), m.EstimatorConfigRequest, self._req_config)
        node.serve(keys.request("estimator", "status"), m.Empty, self._req_status)

    # ------------------------------------------------------------------ callbacks (zenoh threads)
    def _on_rig_trace(self, tr: m.RigTrace) -> None:
        for st in tr.rows:
            self._on_state(st)

    def _on_controller_trace(self, tr: m.ControllerTrace) -> None:
        for st in tr.rows:
            self._on_status(st)

    def _on_state(self, st: m.RigState) -> None:
        self._states.append((st.k, st.y, st.u, st.epoch, st.flags))
        self._wake.set()

    def _on_status(self, cs: m.ControllerStatus) -> None:
        self._refs[cs.k] = cs.r
        self._wake.set()

    def _on_controller_alive(self, alive: bool) -> None:
        self.controller_alive = alive
        self._wake.set()

    # ------------------------------------------------------------------ main thread
    def _pub(self, name: str) -> Any:
        pub = self._pubs.get(name)
        if pub is None:
            key = self.node.keys.params(name)
            pub = self._pubs[name] = self.node.publisher(key, m.EstimatorParams)
            if self._hist_len:
                self._hists[name] = History(self._hist_len)
                serve_history(self.node, key, self._hists[name])
        return pub

    def run(self) -> None:
        stop = self.node.stop
        while not stop.is_set():
            self._wake.wait(0.01)
            self._wake.clear()
            while self._ops:
                self._ops.popleft()()
            self.drain()

    def drain(self) -> None:
        """Feed the buffered samples to the estimators, in order, and publish every N samples.

        Runs of samples between two publications go to each estimator in one ``update_many``
        call (the same arithmetic as one ``update`` per sample, a fraction of the Python cost)."""
        states, refs = self._states, self._refs
        ys: list[float] = []
        us: list[float] = []
        rs: list[float] = []
        try:
            while states:
                k, y, u, epoch, _flags = states[0]
                r = refs.pop(k, None)
                if r is None and self.use_wait and self.controller_alive:
                    now = time.monotonic()
                    if states[-1][0] - k < self.ref_lag:
                        if not self._waiting_since:
                            self._waiting_since = now
                        if now - self._waiting_since < self.ref_wait_s:
                            return  # the reference for k is probably on its way
                self._waiting_since = 0.0
                states.popleft()
                if epoch != self.epoch:
                    self._feed(ys, us, rs)
                    if self.epoch is not None:
                        log.info("new rig run (epoch %d): estimators reset", epoch)
                        for est in self.ests:
                            est.reset()
                        self._idle_since.clear()
                    self.epoch = epoch
                    self.last_k = k - 1
                if k <= self.last_k:
                    continue  # duplicate (a lock-step re-offer)
                if k != self.last_k + 1:  # samples lost (a dropped block): no regression
                    self.gaps += 1  # row may span the gap (tests/test_estimators.py: m +24 %)
                    self._feed(ys, us, rs)
                    for est in self.ests:
                        est.restart()
                self.last_k = k
                if r is None:
                    r = self.last_r
                else:
                    self.last_r = r
                if r is None:  # no reference yet: open-loop sample
                    self._feed(ys, us, rs)
                    for est in self.ests:
                        est.update(y, u, None)
                    self.samples += 1
                else:
                    ys.append(y)
                    us.append(u)
                    rs.append(r)
                if (k + 1) % self.N == 0:
                    self._feed(ys, us, rs)
                    self.publish(k)
        finally:
            self._feed(ys, us, rs)
        if len(refs) > 4 * self.ref_lag:
            cut = self.last_k
            for old in [kk for kk in list(refs) if kk <= cut]:  # the callback inserts meanwhile
                del refs[old]

    def _feed(self, ys: list[float], us: list[float], rs: list[float]) -> None:
        """Give the collected run of samples to every estimator and empty the lists."""
        if not ys:
            return
        for est in self.ests:
            est.update_many(ys, us, rs)
        self.samples += len(ys)
        ys.clear()
        us.clear()
        rs.clear()

    def _excitation(self, est: RecursiveEstimator, k: int) -> tuple[bool, str, int]:
        """(excited, reason, first sample of the rest period) of one estimator at sample k."""
        if est.excited:
            self._idle_since.pop(est.name, None)
            return True, "", -1
        since = self._idle_since.setdefault(est.name, k)
        v = est.cfg.excitation_velocity
        return (
            False,
            f"at rest since k = {since} (|v| < {v * 1e3:g} mm/s): "
            "holding the last excited estimate",
            since,
        )

    def publish(self, k: int) -> None:
        for est in self.ests:
            e = est.estimate(self.Ka, self.Kf, self.Kbemf)
            cv = est.coulomb_volts
            theta = [float(x) for x in est.theta]
            excited, why, idle_k = self._excitation(est, k)
            sd = est.sigma(self.Ka, self.Kf, self.Kbemf)
            msg = m.EstimatorParams(
                name=est.name,
                k=k,
                t=k * self.T,
                theta=theta,
                Ts=est.Ts,
                K=e.K,
                Tm=e.Tm,
                m=e.m,
                b=e.b,
                coulomb=cv * self.Ka * self.Kf if math.isfinite(cv) else math.nan,
                coulomb_volts=cv,
                cov_diag=[float(x) for x in est.covariance_diag],
                valid=bool(e.valid),
                reason=e.reason,
                health=health_text(est),
                updates=est.n_updates,
                apply_k=k + 1 + self.delay,
                excited=excited,
                excitation=why,
                idle_k=idle_k,
                sigma_K=sd["K"],
                sigma_Tm=sd["Tm"],
                sigma_m=sd["m"],
                sigma_b=sd["b"],
                sigma_coulomb=sd["coulomb_force"],
            )
            data = CODEC.encode(msg)
            self._pub(est.name).put(data)
            hist = self._hists.get(est.name)
            if hist is not None and self.epoch is not None:
                hist.add(self.epoch, k, k, data)
        self.published += 1

    # ------------------------------------------------------------------ requests
    def _in_main(self, fn: Callable[[], m.Reply]) -> m.Reply:
        out: list[m.Reply] = []
        done = threading.Event()

        def job() -> None:
            try:
                out.append(fn())
            except (ValueError, TypeError) as exc:
                out.append(m.refuse("config", str(exc), code="invalid"))
            done.set()

        self._ops.append(job)
        self._wake.set()
        if not done.wait(2.0):
            return m.refuse(
                "config", "estimator loop did not pick the request up", code="unavailable"
            )
        return out[0]

    def _req_config(self, req: m.EstimatorConfigRequest) -> m.Reply:
        def apply() -> m.Reply:
            names = [e.name for e in self.ests]
            if req.name and req.name not in names:
                if req.preset is None:
                    return m.refuse(
                        "config",
                        f"unknown estimator {req.name!r}; running: {names}",
                        code="unknown",
                    )
                cfg = preset_config(req.preset, name=req.name, **req.fields)
                self.ests.append(make_estimator(cfg, self.T))
                return m.ok("config", f"estimator {req.name} added", name=req.name)
            targets = [e for e in self.ests if not req.name or e.name == req.name]
            if req.remove:
                self.ests = [e for e in self.ests if e not in targets]
                return m.ok("config", "removed", names=[e.name for e in targets])
            changed = []
            for est in targets:
                if req.preset is not None or req.fields:
                    if req.preset is not None:
                        cfg = preset_config(req.preset, name=est.name, **req.fields)
                    else:
                        fields: dict[str, Any] = dict(req.fields)
                        cfg = dataclasses.replace(est.cfg, **fields)
                    self.ests[self.ests.index(est)] = make_estimator(cfg, self.T)
                elif req.reset:
                    est.reset()
                changed.append(est.name)
            return m.ok("config", "applied", names=changed)

        reply = self._in_main(apply)
        if reply.ok:
            self.node.event(
                "config", f"estimator config: {reply.reason}", k=self.last_k, changes=reply.data
            )
        return reply

    def _req_status(self, _req: m.Empty) -> m.Reply:
        ests = []
        for est in list(self.ests):
            e = est.estimate(self.Ka, self.Kf, self.Kbemf)
            ests.append(
                {
                    "name": est.name,
                    "config": dataclasses.asdict(est.cfg),
                    "K": e.K,
                    "Tm": e.Tm,
                    "m": e.m,
                    "b": e.b,
                    "valid": bool(e.valid),
                    "health": health_text(est),
                    "updates": est.n_updates,
                    "excited": est.excited,
                    "sigma": est.sigma(self.Ka, self.Kf, self.Kbemf),
                }
            )
        return m.ok(
            "status",
            k=self.last_k,
            samples=self.samples,
            gaps=self.gaps,
            backlog=len(self._states),
            published=self.published,
            params_every=self.N,
            estimators=ests,
            malformed=self.node.malformed.total,
        )


def main(
    settings: Settings,
    *,
    zenoh_mode: Literal["peer", "client"] | None = None,
    connect: Sequence[str] = (),
) -> int:
    """Run the estimators until SIGINT/SIGTERM."""
    setup_logging("estimator")
    report = setup_process("estimator", settings.runtime)
    plan = plan_session(settings, "estimator", mode=zenoh_mode, connect=connect)
    keys = Keys(settings.rig.id)
    with open_session(settings, plan) as session:
        node = Node(session, keys, "estimator", settings.runtime.malformed_log_interval_s)
        node.install_signal_handlers()
        proc = EstimatorProcess(node, settings)
        node.announce()
        report.repin()
        names = ",".join(e.name for e in proc.ests)
        log.info(
            "estimator %s: %s; estimators %s every %d samples",
            keys.rig_id,
            plan.describe(),
            names,
            proc.N,
        )
        log.info("timing: %s", report.describe())
        ready_line("estimator", rig=keys.rig_id, estimators=names, pid=os.getpid())
        try:
            proc.run()
        finally:
            node.close()
    return 0
