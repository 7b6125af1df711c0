"""``vcmrig rerun-logger``: optional live logging of the rig to a Rerun viewer (separate process).

* Subscribes to ``controller/status`` (every sample), ``estimator/params/*`` and ``rig/truth``;
  Zenoh callbacks only append to buffers.
* Every ``1/rerun.rate_hz`` s (10-50 Hz) the buffers are sent with ``rr.send_columns`` (one call
  per entity, never one ``rr.log`` per sample), on the timelines ``k`` and ``t`` (= k T).
* Entity paths mirror the keys: ``/vcmrig/<rig>/controller/status/<field>``,
  ``/vcmrig/<rig>/estimator/params/<name>/<field>``, ``/vcmrig/<rig>/rig/truth/<field>``.
* The blueprint (tracking, error, command, parameters vs truth) is built in code
  (:func:`vcmrig.rerun_support.make_blueprint`).
* Loopback only: it *connects* to a viewer / gRPC server at ``rerun.address`` (refused unless it is
  a loopback address) and never serves anything itself; ``--save`` also writes an .rrd file.
  Analytics are switched off first (``rerun analytics disable``).
* Save-only: with ``--save`` and nothing listening at the address (and no server spawned), no
  gRPC sink is added (``viewer=none`` in the READY line): a gRPC sink to nobody buffers, throttled
  the file to a few samples per second and made ``flush()`` block forever on SIGTERM. Every
  final flush has a timeout (``FLUSH_TIMEOUT_S``), so a viewer that went away cannot hang the exit.
"""

from __future__ import annotations

import logging
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vcmrig.rerun_support import (
    disable_rerun_analytics,
    make_blueprint,
    new_recording,
    rerun_cli,
    send_series,
)
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.session import is_loopback_host
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.rerun_logger")

STATUS_FIELDS = (
    "y",
    "r",
    "error",
    "u",
    "u_pid",
    "u_p",
    "u_i",
    "u_d",
    "u_ff",
    "u_ff_inertia",
    "u_ff_viscous",
    "u_ff_coulomb",
)
PARAM_FIELDS = ("m", "b", "K", "Tm", "coulomb")
FLUSH_TIMEOUT_S = 5.0
TRUTH_FIELDS = ("m", "b", "coulomb", "K", "Tm")


def grpc_url(address: str) -> str:
    """``127.0.0.1:9876`` -> ``rerun+http://127.0.0.1:9876/proxy`` (loopback only)."""
    addr = address.removeprefix("rerun+http://").removeprefix("http://").split("/", 1)[0]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    if not is_loopback_host(host.strip("[]")):
        raise ValueError(f"rerun.address {address!r} is not a loopback address")
    return f"rerun+http://{addr}/proxy"


def viewer_listening(address: str, timeout: float = 0.5) -> bool:
    """True if something accepts TCP connections at the (loopback) ``address``."""
    addr = grpc_url(address).removeprefix("rerun+http://").removesuffix("/proxy")
    host, _, port = addr.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def spawn_grpc_server(address: str) -> subprocess.Popen[bytes]:
    """Start a headless ``rerun --serve-grpc`` bound to the (loopback) ``address``."""
    grpc_url(address)  # refuses non-loopback
    host, _, port = address.rpartition(":")
    cli = rerun_cli()
    if cli is None:
        raise FileNotFoundError("the rerun CLI (shipped with rerun-sdk) was not found")
    proc = subprocess.Popen(
        [
            cli,
            "--serve-grpc",
            "--bind",
            host.strip("[]") or "127.0.0.1",
            "--port",
            port,
            "--server-memory-limit",
            "512MiB",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    log.info(
        "rerun gRPC server on %s (pid %d): view with `rerun %s`",
        address,
        proc.pid,
        grpc_url(address),
    )
    return proc


class Batcher:
    """Columns per entity, filled from Zenoh threads, flushed with send_columns."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self._lock = threading.Lock()
        self._rows: dict[str, tuple[list[int], list[float]]] = {}
        self.samples = 0
        self.sent_batches = 0
        self.entities: set[str] = set()

    def add(self, entity: str, k: int, value: float) -> None:
        with self._lock:
            ks, vs = self._rows.setdefault(entity, ([], []))
            ks.append(k)
            vs.append(value)

    def on_status(self, payload: bytes) -> None:
        try:
            st = CODEC.decode(payload, m.ControllerStatus)
        except MalformedPayloadError:
            return
        base = self.keys.controller_status
        self.samples += 1
        with self._lock:
            for f in STATUS_FIELDS:
                ks, vs = self._rows.setdefault(f"/{base}/{f}", ([], []))
                ks.append(st.k)
                vs.append(getattr(st, f))

    def on_params(self, payload: bytes) -> None:
        try:
            p = CODEC.decode(payload, m.EstimatorParams)
        except MalformedPayloadError:
            return
        base = self.keys.params(p.name)
        for f in PARAM_FIELDS:
            value = getattr(p, f)
            if np.isfinite(value):
                self.add(f"/{base}/{f}", p.k, value)

    def on_truth(self, payload: bytes) -> None:
        try:
            tr = CODEC.decode(payload, m.RigTruth)
        except MalformedPayloadError:
            return
        for f in TRUTH_FIELDS:
            self.add(f"/{self.keys.truth}/{f}", tr.k, getattr(tr, f))

    def take(self) -> dict[str, tuple[list[int], list[float]]]:
        with self._lock:
            rows, self._rows = self._rows, {}
        return rows


def run_logger(
    settings: Settings,
    *,
    address: str | None = None,
    save: str | None = None,
    duration: float | None = None,
    ready: Callable[[], None] | None = None,
) -> int:
    """Log until SIGINT/SIGTERM (or ``duration`` seconds). Returns the exit code."""
    import rerun as rr
    import zenoh

    from vcmrig.runtime.node import Node, ready_line
    from vcmrig.runtime.session import open_session, plan_session
    from vcmrig.runtime.timing import setup_process

    setup_process("rerun-logger", settings.runtime, realtime=False)  # aux CPUs
    disable_rerun_analytics()
    keys = Keys(settings.rig.id)
    rec = new_recording(f"live-{settings.rig.id}-{int(time.time())}")
    sinks: list[Any] = []
    target = address if address is not None else settings.rerun.address
    server: subprocess.Popen[bytes] | None = None
    save_path = save or settings.rerun.save_path
    if target and settings.rerun.spawn_server:
        server = spawn_grpc_server(target)
    viewer = "none"
    if target:
        if server is not None or not save_path or viewer_listening(target):
            sinks.append(rr.GrpcSink(grpc_url(target)))
            viewer = target
        else:
            log.warning("no Rerun viewer at %s: saving to %s only", target, save_path)
    if save_path:
        Path(save_path).expanduser().parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(Path(save_path).expanduser())))
    if not sinks:
        raise ValueError("nothing to log to: give rerun.address or --save")
    batcher = Batcher(keys)
    status_entities = [f"/{keys.controller_status}/{f}" for f in STATUS_FIELDS]
    rec.set_sinks(*sinks, default_blueprint=make_blueprint(status_entities))
    session = open_session(settings, plan_session(settings, "tap", identity="rerun-logger"))
    node = Node(session, keys, "rerun-logger", settings.runtime.malformed_log_interval_s)
    node.install_signal_handlers()
    subs = []

    def sub(key: str, fn: Callable[[bytes], None]) -> None:
        def _cb(sample: zenoh.Sample) -> None:
            fn(sample.payload.to_bytes())

        subs.append(session.declare_subscriber(key, _cb))

    sub(keys.controller_trace, m.feed_rows(m.ControllerTrace, batcher.on_status))
    sub(keys.params_all, batcher.on_params)
    sub(keys.truth, batcher.on_truth)
    node.announce()
    ready_line("rerun-logger", sinks=len(sinks), viewer=viewer)
    if ready is not None:
        ready()
    period = 1.0 / settings.rerun.rate_hz
    T = settings.rig.T
    t_end = None if duration is None else time.monotonic() + duration
    known: set[str] = set(status_entities)
    try:
        while not node.stop.wait(period):
            rows = batcher.take()
            new = set(rows) - known
            if new:
                known |= new
                rec.send_blueprint(make_blueprint(sorted(known)))
            for entity, (ks, vs) in rows.items():
                send_series(rec, entity, np.asarray(ks), np.asarray(vs), T)
                batcher.sent_batches += 1
            if t_end is not None and time.monotonic() >= t_end:
                break
    finally:
        rows = batcher.take()
        for entity, (ks, vs) in rows.items():
            send_series(rec, entity, np.asarray(ks), np.asarray(vs), T)
        try:
            rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # e.g. "gRPC has been unable to connect": data for it lost
            log.warning("rerun flush: %s", exc)
        rec.disconnect()
        for s in subs:
            s.undeclare()
        node.close()
        session.close()
        if server is not None:
            server.terminate()
            try:
                server.wait(5)
            except subprocess.TimeoutExpired:
                server.kill()
        log.info(
            "rerun logger: %d status samples in %d batches", batcher.samples, batcher.sent_batches
        )
    return 0
