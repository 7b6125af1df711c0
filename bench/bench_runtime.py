"""Runtime benchmark: real processes, real Zenoh on 127.0.0.1, printed as one table.

Every figure of one run is measured in the same few minutes on the same machine, beside

- a **floor**: the same rig process with ``vcmrig controller --noop`` (answers u = 0 and does
  nothing else): what the transport and the rig's clock cost; the other rows are given as ratios
  of their late share and round trip to it;
- the **reference loop** ``../shared/rtref/run.py`` (if present; ``--no-reference`` skips it): three
  processes of plain zenoh-python, the same machine, the same minute.

Rows (issue targets in brackets):

- 1 kHz rig + controller [<= 0.1 % late, round trip p50 <= 100 us, p99 <= 600 us]
- 2 kHz rig + controller [<= 0.5 %], 5 kHz reported
- 1 kHz rig + controller beside three unpinned CPU hogs, normal scheduling vs
  ``runtime.realtime_priority = 20`` (SCHED_FIFO where permitted) from the start or once late
  (``runtime.fifo_when = "late"``) [reported]
- 1 kHz whole stack: ``vcmrig up`` (three estimators, recorder, API) + 20 WebSocket clients +
  a full-rate ``vcmrig tap`` logger of every key [<= 0.3 %]
- lock-step steps/s: floor, rig + controller [>= 15k], with estimator + adaptation [>= 8k]
- idle CPU of a whole ``vcmrig up`` (spinning loop CPU included) [<= 1.3 CPUs]

"late" = ticks at which the command for the previous sample had not arrived (the rig held the last
one), counted by the rig over the window; back-and-forth 5 mm moves run throughout.

    .venv/bin/python bench/bench_runtime.py [--duration 20] [--json out.json] [--no-reference]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "services"))

from vcmrig.runtime.ops import RigClient  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402

RTREF = ROOT.parent / "shared" / "rtref" / "run.py"
TOKEN = "bench-token-0123456789"


def free_base(n: int = 4) -> int:
    for base in range(23000, 30000, 17):
        ok = True
        for p in range(base, base + n):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free ports")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.lines: list[str] = []
        self.p = subprocess.Popen(
            argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            process_group=0,
        )  # fmt: skip
        # own process group (stop() signals it) but this session: rig and controller must share
        # a session, as under `vcmrig up`; with Linux autogroups each session is a scheduling
        # group of its own and the rig's sched_yield() no longer hands the CPU to the controller
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, pattern: str, timeout: float = 180.0) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            lines = list(self.lines)
            for line in lines[seen:]:
                if rx.search(line):
                    return line
            seen = len(lines)
            if self.p.poll() is not None:
                self._t.join(2)
                for line in self.lines:
                    if rx.search(line):
                        return line
                raise RuntimeError(f"process exited before {pattern!r}:\n" + "\n".join(self.lines))
            time.sleep(0.02)
        raise RuntimeError(f"timeout waiting for {pattern!r}:\n" + "\n".join(self.lines[-30:]))

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()


def load1() -> float:
    return round(os.getloadavg()[0], 2)


def conditions() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        zver = version("eclipse-zenoh")
    except PackageNotFoundError:
        zver = "?"
    return {
        "cpus": os.cpu_count(),
        "loadavg_1m": load1(),
        "python": platform.python_version(),
        "zenoh": zver,
        "kernel": platform.release(),
    }


def vcmrig(role: str, base: int, rig_id: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "vcmrig", role, "--rig-id", rig_id, "--port", str(base), *extra]


def stats_of(client: RigClient) -> dict[str, Any]:
    """The rig's counters (and restart them)."""
    reply = client.request("rig", "stats")
    if not reply.ok:
        raise RuntimeError(f"rig stats request failed: {reply.reason}")
    return reply.data


def arm(client: RigClient, timeout: float = 120.0) -> None:
    """Wait until the rig runs (armed by the controller); reset a fault latched at start-up."""
    deadline = time.monotonic() + timeout
    while True:
        state = client.status("rig").data.get("state")
        if state == "running":
            return
        if state == "fault":
            client.reset()
        if time.monotonic() > deadline:
            raise RuntimeError(f"rig not running after {timeout:g} s (state {state})")
        time.sleep(0.1)


# ----------------------------------------------------------------------------- process CPU
def cpu_ticks(pid: int) -> int:
    """utime + stime of ``pid`` [clock ticks] (0 if gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])


def children_of(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            text = Path(f"/proc/{pid}/task/{tid}/children").read_text()
            out += [int(c) for c in text.split()]
    except OSError:
        pass
    return out


def proc_name(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    args = [a.decode() for a in argv if a]
    if "vcmrig" in args:
        return args[args.index("vcmrig") + 1]
    return Path(args[0]).name if args else "?"


def cpu_shares(pids: list[int], seconds: float) -> dict[str, float]:
    """CPU share of each process over ``seconds`` (1.0 = one CPU)."""
    hz = os.sysconf("SC_CLK_TCK")
    t0 = {p: cpu_ticks(p) for p in pids}
    w0 = time.monotonic()
    time.sleep(seconds)
    wall = time.monotonic() - w0
    return {f"{proc_name(p)}[{p}]": (cpu_ticks(p) - t0[p]) / hz / wall for p in pids}


# ----------------------------------------------------------------------------- real time
def move_loop(client: RigClient, duration: float) -> tuple[int, int]:
    """Back-and-forth 5 mm / 50 ms quintic moves for ``duration`` s: (started, settled)."""
    t_end = time.monotonic() + duration
    target, moves, done = 0.005, 0, 0
    client.watch_events()
    while time.monotonic() < t_end:
        reply = client.move(target, profile="quintic", duration=0.05)
        if reply.ok:
            moves += 1
            ev = client.wait_move(reply.data["move_id"], 2.0, reply.data["k"])
            done += ev is not None and ev.kind == "move_done"
        target = -target
        time.sleep(0.25)
    return moves, done


def summary(st: dict[str, Any], rate: float, duration: float) -> dict[str, Any]:
    ticks = max(1, st["ticks"])
    return {
        "rate_hz": rate,
        "duration_s": duration,
        "ticks": st["ticks"],
        "late_pct": 100.0 * st["held"] / ticks,
        "held": st["held"],
        "late_arrivals": st["late"],
        "missing": st["missing"],
        "overruns": st["overruns"],
        "stalls": st.get("stalls", 0),
        "rtt_p50_us": st["rtt_p50_us"],
        "rtt_p99_us": st["rtt_p99_us"],
        "rtt_max_us": st["rtt_max_us"],
        "affinity": st["affinity"],
        "selftest": st.get("selftest", ""),
    }


def pair_run(rate: float, duration: float, env: dict[str, str], *, noop: bool) -> dict[str, Any]:
    """Rig + controller (``noop``: the floor), no estimator."""
    base = free_base()
    rig_id = f"b{'floor' if noop else 'pair'}{int(rate)}"
    env = {**env, "VCMRIG_COMPENSATION__ADAPTIVE": "false"}
    procs: list[Proc] = []
    try:
        ctl = Proc(vcmrig("controller", base, rig_id, "--rate", str(rate),
                          *(["--noop"] if noop else [])), env)  # fmt: skip
        procs.append(ctl)
        ctl.wait_line(r"^READY controller")
        rig = Proc(vcmrig("rig", base, rig_id, "--rate", str(rate)), env)
        procs.append(rig)
        rig.wait_line(r"^READY rig")
        settings = load_settings(environ={}, rig={"id": rig_id, "rate_hz": rate},
                                 zenoh={"port": base})  # fmt: skip
        with RigClient.connect(settings) as client:
            arm(client)
            time.sleep(1.0)  # warm-up (caches, the rig's self-test)
            arm(client)
            stats_of(client)
            load = load1()
            if noop:
                time.sleep(duration)
                moves = done = 0
            else:
                moves, done = move_loop(client, duration)
            st = stats_of(client)
    finally:
        for p in reversed(procs):
            p.stop()
    return {**summary(st, rate, duration), "moves": moves, "moves_done": done, "load": load,
            "what": "floor (no-op controller)" if noop else "rig + controller"}  # fmt: skip


HOG = """
import time
end = time.monotonic() + {seconds}
while time.monotonic() < end:
    t = time.monotonic()
    while time.monotonic() - t < 0.004 * {duty}:
        pass
    time.sleep(0.004 * (1 - {duty}))
"""


POLICIES: dict[str, tuple[dict[str, str], str]] = {
    "normal": ({"VCMRIG_RUNTIME__REALTIME_PRIORITY": "0"}, "normal"),
    "fifo": ({"VCMRIG_RUNTIME__REALTIME_PRIORITY": "20"}, "SCHED_FIFO 20"),
    "fifo_late": (
        {"VCMRIG_RUNTIME__REALTIME_PRIORITY": "20", "VCMRIG_RUNTIME__FIFO_WHEN": "late"},
        "SCHED_FIFO 20 once late",
    ),
}


def loaded_pair_run(duration: float, env: dict[str, str], *, policy: str) -> dict[str, Any]:
    """1 kHz rig + controller beside three unpinned CPU hogs (duty 70-90 %, nice 0: what a
    browser, a build or a test run does to a host); ``policy`` (:data:`POLICIES`): normal
    scheduling, ``runtime.realtime_priority = 20`` (SCHED_FIFO with the window for normal tasks,
    README: Real time) from the start, or from the first late second (``fifo_when = "late"``:
    the figure includes the late second before the switch)."""
    hogs = [
        subprocess.Popen([sys.executable, "-c", HOG.format(seconds=duration + 60, duty=d)])
        for d in (0.9, 0.8, 0.7)
    ]
    try:
        r = pair_run(1000.0, duration, {**env, **POLICIES[policy][0]}, noop=False)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    r["what"] = "rig + controller, 3 CPU hogs, " + POLICIES[policy][1]
    return r


async def _ws_client(url: str, until: float) -> int:
    import websockets

    frames = 0
    async with websockets.connect(url, max_size=None) as ws:
        while time.monotonic() < until:
            try:
                await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            frames += 1
    return frames


def ws_clients(url: str, n: int, seconds: float, out: list[int]) -> threading.Thread:
    async def run() -> None:
        until = time.monotonic() + seconds
        out.extend(await asyncio.gather(*(_ws_client(url, until) for _ in range(n))))

    t = threading.Thread(target=lambda: asyncio.run(run()), daemon=True)
    t.start()
    return t


def start_stack(env: dict[str, str], tmp: Path, rig_id: str, base: int, api_port: int) -> Proc:
    env = {
        **env,
        "VCMRIG_API_TOKEN": TOKEN,
        "VCMRIG_API__PORT": str(api_port),
        "VCMRIG_RECORDER__DATA_DIR": str(tmp / "data"),
        "VCMRIG_RIG__ID": rig_id,
    }
    up = Proc([sys.executable, "-m", "vcmrig", "up", "--api", "--port", str(base)], env)
    up.wait_line(r"READY api", timeout=240)
    up.wait_line(r"READY recorder", timeout=60)
    return up


def stack_run(duration: float, env: dict[str, str], clients: int = 20) -> dict[str, Any]:
    """The whole stack at 1 kHz with WebSocket clients and a full-rate tap logger."""
    base, api_port, rig_id = free_base(), free_port(), "bstack"
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        log_file = tmp / "tap.jsonl"
        procs: list[Proc] = []
        try:
            up = start_stack(env, tmp, rig_id, base, api_port)
            procs.append(up)
            tap = Proc(vcmrig("tap", base, rig_id, "--out", str(log_file)), env)
            procs.append(tap)
            tap.wait_line(r"READY tap")
            settings = load_settings(environ={}, rig={"id": rig_id}, zenoh={"port": base})
            frames: list[int] = []
            url = f"ws://127.0.0.1:{api_port}/ws/telemetry?rate_hz=30"
            with RigClient.connect(settings) as client:
                arm(client)
                ws = ws_clients(url, clients, duration + 4.0, frames)
                time.sleep(3.0)  # clients connected, first parameters out
                arm(client)
                stats_of(client)
                load = load1()
                moves, done = move_loop(client, duration)
                st = stats_of(client)
                ws.join(15)
            tap.stop()
            logged = sum(1 for _ in log_file.open())
        finally:
            for p in reversed(procs):
                p.stop()
    res = summary(st, 1000.0, duration)
    return {**res, "moves": moves, "moves_done": done, "load": load, "ws_clients": clients,
            "ws_frames_per_s": sum(frames) / max(1, len(frames)) / (duration + 4.0),
            "logged_samples": logged, "what": f"whole stack + {clients} WS + tap"}  # fmt: skip


def idle_cpu(env: dict[str, str], seconds: float) -> dict[str, Any]:
    """CPU of an idle ``vcmrig up`` (every process, the spinning loop CPU included)."""
    base, api_port, rig_id = free_base(), free_port(), "bidle"
    with tempfile.TemporaryDirectory() as tmp_s:
        up = start_stack(env, Path(tmp_s), rig_id, base, api_port)
        try:
            time.sleep(3.0)
            pids = [up.p.pid, *children_of(up.p.pid)]
            load = load1()
            shares = cpu_shares(pids, seconds)
        finally:
            up.stop()
    return {"total_cpus": sum(shares.values()), "per_process": shares, "load": load}


# ----------------------------------------------------------------------------- lock-step
def lockstep_run(steps: int, env: dict[str, str], *, mode: str) -> dict[str, Any]:
    """``mode``: floor (no-op controller), pair (no adaptation), adaptive (estimator feeding)."""
    base, rig_id = free_base(), f"bls{mode}"
    env = dict(env)
    if mode != "adaptive":
        env["VCMRIG_COMPENSATION__ADAPTIVE"] = "false"
    procs: list[Proc] = []
    try:
        ctl = Proc(vcmrig("controller", base, rig_id, *(["--noop"] if mode == "floor" else [])),
                   env)  # fmt: skip
        procs.append(ctl)
        ctl.wait_line(r"^READY controller")
        if mode == "adaptive":
            est = Proc(vcmrig("estimator", base, rig_id), env)
            procs.append(est)
            est.wait_line(r"^READY estimator")
        load = load1()
        rig = Proc(vcmrig("rig", base, rig_id, "--lockstep", "--steps", str(steps)), env)
        procs.append(rig)
        rig.wait_line(r"^READY rig")
        named = {"controller": ctl, "rig": rig}
        before = {name: thread_cpu(p.p.pid) for name, p in named.items()}
        line = rig.wait_line(r"^STATS ", timeout=600)
        after = {name: thread_cpu(p.p.pid) for name, p in named.items()}
        stats = json.loads(line[len("STATS ") :])
    finally:
        for p in reversed(procs):
            p.stop()
    n = int(stats.get("steps") or steps)
    cpu = {name: cpu_per_step(before[name], after[name], n) for name in named}
    return {"mode": mode, "steps": steps, "steps_per_s": stats["steps_per_s"], "load": load,
            "cpu_us_per_step": cpu}  # fmt: skip


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds so far of a process (``total``, exited threads included) and of each live
    thread by kind (``python`` = interpreter threads, ``rx``/``tx``/... = Zenoh's pools)."""
    tck = os.sysconf("SC_CLK_TCK")

    def ticks(path: str) -> int:
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])

    out: dict[str, float] = {}
    try:
        out["total"] = ticks(f"/proc/{pid}/stat") / tck
        for task in Path(f"/proc/{pid}/task").iterdir():
            kind = re.sub(r"-\d+$", "", (task / "comm").read_text().strip())
            out[kind] = out.get(kind, 0.0) + ticks(str(task / "stat")) / tck
    except OSError:  # exited meanwhile
        pass
    return out


def cpu_per_step(before: dict[str, float], after: dict[str, float], steps: int) -> dict[str, float]:
    """CPU microseconds per lock-step step, by thread kind (10 ms clock ticks: +-0.3 us at 30k)."""
    kinds = set(before) | set(after)
    out = {k: round(1e6 * (after.get(k, 0.0) - before.get(k, 0.0)) / steps, 1) for k in kinds}
    # threads that ended before the second reading (the rig's loop thread): total minus the rest
    rest = out.get("total", 0.0) - sum(v for k, v in out.items() if k != "total")
    if rest >= 0.5:
        out["exited threads"] = round(rest, 1)
    return out


# ----------------------------------------------------------------------------- reference
def reference_run() -> list[dict[str, Any]]:
    """../shared/rtref/run.py (reference suite): its summary lines, parsed."""
    out = subprocess.run([sys.executable, str(RTREF)], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, check=False)  # fmt: skip
    rows = []
    for line in out.stdout.splitlines():
        name = line.split()[0] if line.strip() else ""
        miss = re.search(r"miss=([0-9.]+)%", line)
        lat = re.search(r"loop-lat med=([0-9.]+) p99=([0-9.]+)", line)
        if miss and lat:
            rows.append({"case": name, "late_pct": float(miss.group(1)),
                         "rtt_p50_us": float(lat.group(1)), "rtt_p99_us": float(lat.group(2)),
                         "load": load1()})  # fmt: skip
    return rows


#: rtref's lock-step cases beside ours: rig and controller on one CPU, blocking recv / callbacks
#: with a full-rate logger (the issue's 12.4-15.4k and 8.2-9.0k)
RTREF_LOCKSTEP = ("lock_block_recv_pin_same_cpu", "lock_cb_cb_pin_same_cpu_logger")


def reference_lockstep() -> list[dict[str, Any]]:
    """``run.py lockstep`` for :data:`RTREF_LOCKSTEP`: steps/s per case."""
    out = subprocess.run([sys.executable, str(RTREF), "lockstep", *RTREF_LOCKSTEP],
                         capture_output=True, text=True, timeout=300, cwd=ROOT,
                         check=False)  # fmt: skip
    rows = []
    for line in out.stdout.splitlines():
        sps = re.search(r"steps/s=([0-9.]+)", line)
        if sps:
            rows.append({"case": line.split()[0], "steps_per_s": float(sps.group(1)),
                         "load": load1()})  # fmt: skip
    return rows


# ----------------------------------------------------------------------------- table
def verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if b > 0 else ("1.00x" if a == 0 else "inf")


def print_table(out: dict[str, Any]) -> None:
    print()
    print("| case | late % | held/ticks | rtt p50 us | rtt p99 us | vs floor (late, p50) | "
          "target | load 1m |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    floors = {r["rate_hz"]: r for r in out["realtime"] if r["what"].startswith("floor")}
    targets = {(1000.0, "rig + controller"): 0.1, (2000.0, "rig + controller"): 0.5}
    for r in out["realtime"]:
        fl = floors.get(r["rate_hz"])
        vs = "-"
        if fl is not None and r is not fl:
            late_x = ratio(r["late_pct"], fl["late_pct"])
            vs = f"{late_x}, {ratio(r['rtt_p50_us'], fl['rtt_p50_us'])}"
        goal = targets.get((r["rate_hz"], r["what"]))
        if r["what"].startswith("whole"):
            goal = 0.3
        tgt = "-"
        if goal is not None:
            ok = r["late_pct"] <= goal
            if r["rate_hz"] == 1000.0 and r["what"] == "rig + controller":
                ok = ok and r["rtt_p50_us"] <= 100 and r["rtt_p99_us"] <= 600
                tgt = f"<= {goal} %, p50 <= 100, p99 <= 600: {verdict(ok)}"
            else:
                tgt = f"<= {goal} %: {verdict(ok)}"
        name = f"{r['rate_hz'] / 1000:g} kHz {r['what']}"
        late, held = f"{r['late_pct']:.3f}", f"{r['held']}/{r['ticks']}"
        p50, p99 = f"{r['rtt_p50_us']:.0f}", f"{r['rtt_p99_us']:.0f}"
        cells = [name, late, held, p50, p99, vs, tgt, str(r["load"])]
        print("| " + " | ".join(cells) + " |")
    for r in out.get("reference", []):
        print(f"| rtref {r['case']} | {r['late_pct']:.2f} | - | {r['rtt_p50_us']:.0f} | "
              f"{r['rtt_p99_us']:.0f} | - | (reference loop) | {r['load']} |")  # fmt: skip
    ls = {r["mode"]: r for r in out["lockstep"]}
    if ls:
        print()
        print("| lock-step | steps/s | vs floor | target | load 1m |")
        print("|---|---|---|---|---|")
        goals = {"floor": None, "pair": 15000, "adaptive": 8000}
        fl = ls.get("floor")
        for mode, r in ls.items():
            g = goals[mode]
            tgt = "-" if g is None else f">= {g}: {verdict(r['steps_per_s'] >= g)}"
            vs = (
                "-" if fl is None or mode == "floor" else ratio(r["steps_per_s"], fl["steps_per_s"])
            )
            label = {"floor": "floor (no-op controller)", "pair": "rig + controller",
                     "adaptive": "with estimator + adaptation"}[mode]  # fmt: skip
            print(f"| {label} | {r['steps_per_s']:.0f} | {vs} | {tgt} | {r['load']} |")
        print()
        print("CPU per lock-step step [us] (both processes on the loop CPU; 'python' = the")
        print(
            "interpreter's threads, rx/tx/acc/app/net = Zenoh's; 'total' includes exited threads):"
        )
        for mode, r in ls.items():
            for proc, kinds in r.get("cpu_us_per_step", {}).items():
                top = sorted(kinds.items(), key=lambda kv: -kv[1])
                parts = ", ".join(f"{k} {v:g}" for k, v in top if v >= 0.5 and k != "total")
                print(f"  {mode:9s} {proc:10s} total {kinds.get('total', 0.0):6.1f}: {parts}")
        for r in out.get("reference_lockstep", []):
            vs = "-" if fl is None else ratio(r["steps_per_s"], fl["steps_per_s"])
            print(f"| rtref {r['case']} | {r['steps_per_s']:.0f} | {vs} | (reference loop) | "
                  f"{r['load']} |")  # fmt: skip
    idle = out.get("idle")
    if idle:
        print()
        tot = idle["total_cpus"]
        print(f"idle `vcmrig up` CPU: {tot:.2f} CPUs (target <= 1.3: {verdict(tot <= 1.3)}), "
              f"load {idle['load']}")  # fmt: skip
        for name, share in sorted(idle["per_process"].items(), key=lambda kv: -kv[1]):
            print(f"  {name:32s} {share:6.3f}")
    st = [r for r in out["realtime"] if r["what"].startswith("whole")]
    for r in st:
        print(f"whole stack: {r['ws_clients']} WebSocket clients at "
              f"{r['ws_frames_per_s']:.1f} frames/s each, tap logged {r['logged_samples']} "
              f"samples, {r['moves_done']}/{r['moves']} moves settled")  # fmt: skip
    print("conditions:", json.dumps(out["conditions_before"]), "-> load",
          out["conditions_after"]["loadavg_1m"])  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="real-time run length [s]")
    ap.add_argument("--steps", type=int, default=30000, help="lock-step samples")
    ap.add_argument("--rates", default="1000,2000,5000", help="rig + controller rates [Hz]")
    ap.add_argument("--no-stack", action="store_true", help="skip the whole-stack and idle rows")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the lock-step rows")
    ap.add_argument("--no-reference", action="store_true", help="skip ../shared/rtref")
    ap.add_argument("--no-loaded", action="store_true",
                    help="skip the rows beside three CPU hogs (normal vs SCHED_FIFO)")  # fmt: skip
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args()
    env = dict(os.environ)
    env.pop("VCMRIG_CONFIG", None)
    env["PYTHONUNBUFFERED"] = "1"
    out: dict[str, Any] = {"conditions_before": conditions(), "realtime": [], "lockstep": []}
    for rate in [float(r) for r in args.rates.split(",") if r]:
        for noop in (True, False):
            r = pair_run(rate, args.duration, env, noop=noop)
            out["realtime"].append(r)
            print(f"{rate:5.0f} Hz {r['what']}: late {r['late_pct']:.3f} % ({r['held']}/"
                  f"{r['ticks']}), rtt p50 {r['rtt_p50_us']:.0f} us p99 {r['rtt_p99_us']:.0f} us, "
                  f"stalls {r['stalls']}, load {r['load']}", flush=True)  # fmt: skip
    if not args.no_loaded:
        for policy in POLICIES:
            r = loaded_pair_run(args.duration, env, policy=policy)
            out["realtime"].append(r)
            print(f"1000 Hz {r['what']}: late {r['late_pct']:.3f} % ({r['held']}/{r['ticks']}), "
                  f"rtt p50 {r['rtt_p50_us']:.0f} us, load {r['load']}", flush=True)  # fmt: skip
    if not args.no_reference and RTREF.exists():
        out["reference"] = reference_run()
        for r in out["reference"]:
            print(f"rtref {r['case']}: late {r['late_pct']:.2f} %", flush=True)
    if not args.no_stack:
        r = stack_run(args.duration, env)
        out["realtime"].append(r)
        print(f"whole stack: late {r['late_pct']:.3f} %, load {r['load']}", flush=True)
        out["idle"] = idle_cpu(env, 10.0)
        print(f"idle stack: {out['idle']['total_cpus']:.2f} CPUs", flush=True)
    if not args.no_lockstep:
        for mode in ("floor", "pair", "adaptive"):
            r = lockstep_run(args.steps, env, mode=mode)
            out["lockstep"].append(r)
            print(f"lock-step {mode}: {r['steps_per_s']:.0f} steps/s", flush=True)
        if not args.no_reference and RTREF.exists():
            out["reference_lockstep"] = reference_lockstep()
            for r in out["reference_lockstep"]:
                print(f"rtref {r['case']}: {r['steps_per_s']:.0f} steps/s", flush=True)
    out["conditions_after"] = conditions()
    print_table(out)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
