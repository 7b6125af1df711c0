"""``vcmrig sequence``: run a live move sequence / cycle test through the operator API.

Sequences are jobs of the API (one recording per move, grouped; ``POST /api/sequences``), so the
command is a small HTTP client of it (stdlib only): it submits the steps (a shipped scenario by
name, a scenario TOML file, or ``--step target:duration[:dwell]``), prints progress, then the
cycle statistics, and exits 0 when the test passed (or had no limits), 1 when it failed, 2 on
a refused request or an unreachable API. Ctrl-C aborts the sequence (and the running move).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.request
from typing import Any

from vcmrig.core.metrics import REPEAT_METRICS
from vcmrig.settings import ConfigError, load_settings
from vcmrig.units import add_argument as add_units_argument
from vcmrig.units import chosen, show


class ApiCallError(RuntimeError):
    """The API refused the request or could not be reached (the message says which)."""


def _call(base: str, token: str, method: str, path: str, body: Any = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base.rstrip("/") + path, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=30) as resp:
            return json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        try:
            detail = json.loads(exc.read()).get("detail")
        except (ValueError, AttributeError):
            detail = exc.reason
        raise ApiCallError(f"{method} {path}: {exc.code} {detail}") from exc
    except (urllib.error.URLError, OSError) as exc:
        raise ApiCallError(f"cannot reach the API at {base}: {exc}") from exc


def _step(text: str) -> dict[str, Any]:
    parts = text.split(":")
    if not 1 <= len(parts) <= 3:
        raise argparse.ArgumentTypeError(f"--step wants target[:duration[:dwell]], got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--step {text!r}: {exc}") from exc
    out: dict[str, Any] = {"target": vals[0]}
    if len(vals) > 1:
        out["duration"] = vals[1]
    if len(vals) > 2:
        out["dwell"] = vals[2]
    return out


def _limit(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or name not in REPEAT_METRICS:
        raise argparse.ArgumentTypeError(
            f"--limit wants METRIC=VALUE with METRIC one of {', '.join(REPEAT_METRICS)}"
        )
    try:
        return name, float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--limit {text!r}: {exc}") from exc


def request_body(args: argparse.Namespace) -> dict[str, Any]:
    """The ``POST /api/sequences`` body of the command line."""
    from vcmrig.scenario import load_scenario

    body: dict[str, Any] = {}
    if args.steps:
        body["steps"] = args.steps
    elif args.scenario and args.scenario.endswith(".toml"):
        try:
            sc = load_scenario(args.scenario)
        except ConfigError as exc:
            raise ApiCallError(str(exc)) from exc
        body["steps"] = [
            {k: v for k, v in {"target": mv.target, "profile": mv.profile,
                               "duration": mv.duration, "v_max": mv.v_max, "a_max": mv.a_max,
                               "dwell": mv.dwell}.items() if v is not None}
            for mv in sc.moves
        ]  # fmt: skip
        body["repeats"] = sc.repeat
    elif args.scenario:
        body["scenario"] = args.scenario
    else:
        raise ApiCallError("give --scenario NAME|FILE.toml or one --step per move")
    if args.repeats:
        body["repeats"] = args.repeats
    if args.limit:
        body["limits"] = dict(args.limit)
    return body


def format_statistics(result: dict[str, Any], system: str = "si") -> str:
    """The statistics table; lengths [m] and times [s] in ``system`` (vcmrig.units: errors in
    um and times in ms for ``mm``)."""
    stats = result.get("statistics") or {}
    units = stats.get("units") or REPEAT_METRICS
    rows = [f"{'metric':<14} {'n':>4} {'mean':>11} {'p95':>11} {'worst':>11} {'limit':>11}  pass"]
    for name, st in (stats.get("overall") or {}).items():
        kind = {"m": "error", "s": "time"}.get(units.get(name, ""))

        def f(v: Any, unit: str = units.get(name, ""), kind: str | None = kind) -> str:
            if v is None:
                return "-"
            return show(v, kind, system) if kind else f"{v:.4g} {unit}"

        verdict = "-" if st.get("passed") is None else f"{st['n_pass']}/{st['n']}"
        rows.append(
            f"{name:<14} {st['n']:>4} {f(st.get('mean')):>11} {f(st.get('p95')):>11} "
            f"{f(st.get('worst')):>11} {f(st.get('limit')):>11}  {verdict}"
        )
    passed = result.get("passed")
    rows.append(
        "no limits given" if passed is None else ("PASSED" if passed else "FAILED (see pass)")
    )
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    s = load_settings(args.config)
    base = args.api or f"http://{s.api.host}:{s.api.port}"
    token = args.token or os.environ.get("VCMRIG_API_TOKEN", "") or s.api.token
    try:
        job = _call(base, token, "POST", "/api/sequences", request_body(args))
        sid = job["id"]
        print(f"sequence {sid} submitted", flush=True)
        last = ""
        try:
            while job["state"] in ("queued", "running"):
                time.sleep(0.2)  # polling interval of the progress display
                job = _call(base, token, "GET", f"/api/sequences/{sid}")
                if job["step"] != last and not args.json:
                    last = job["step"]
                    print(f"  {100 * job['progress']:5.1f} %  {last}", flush=True)
        except KeyboardInterrupt:
            _call(base, token, "POST", f"/api/sequences/{sid}/abort")
            print(f"sequence {sid} aborted", file=sys.stderr)
            return 1
    except ApiCallError as exc:
        print(f"vcmrig sequence: error: {exc}", file=sys.stderr)
        return 2
    result = job.get("result") or {}
    if args.json:
        print(json.dumps({"id": sid, "state": job["state"], "result": result}))
    else:
        moves = result.get("moves") or []
        print(f"sequence {sid}: {job['state']}, {len(moves)} moves", flush=True)
        if job.get("error"):
            print(f"error: {job['error']}")
        print(format_statistics(result, chosen(args, s.display.units)))
    if job["state"] != "done":
        return 1
    return 0 if result.get("passed") in (True, None) else 1


def add_sequence_command(sub: Any) -> None:
    p = sub.add_parser(
        "sequence",
        help="run a live move sequence / cycle test through the API (POST /api/sequences)",
    )
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--api", help="API base URL (default http://<api.host>:<api.port>)")
    p.add_argument("--token", help="API token (default $VCMRIG_API_TOKEN, then api.token)")
    p.add_argument("--scenario", help="a shipped scenario's name, or a scenario .toml file")
    p.add_argument(
        "--step", dest="steps", action="append", type=_step,
        help="one move: target[:duration[:dwell]] [m, s, s]; repeatable",
    )  # fmt: skip
    p.add_argument("--repeats", type=int, help="repeat the steps N times")
    p.add_argument(
        "--limit", action="append", type=_limit,
        help="pass/fail limit METRIC=VALUE (rms_error, max_error, final_error, overshoot [m], "
        "settling_time [s]); repeatable",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the final job as JSON")
    add_units_argument(p)
    p.set_defaults(func=run)
