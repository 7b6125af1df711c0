"""Sub-commands of the distributed runtime, registered on the ``vcmrig`` parser.

``rig``, ``controller``, ``estimator``: one process each; ``up``: the whole local stack; ``router``:
a Zenoh router; ``tap``: the external logger; ``move``, ``abort``, ``estop``, ``reset``,
``status``: operator requests over the queryables.

Exit codes: 0 success, 1 runtime failure (no reply, refused request, process died), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vcmrig import units
from vcmrig.settings import ConfigError, Settings, load_settings

Handler = Callable[[argparse.Namespace], int]


# ----------------------------------------------------------------------------- settings
def _common(p: argparse.ArgumentParser, *, network: bool = True) -> None:
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--rig-id", help="rig id: keys live under vcmrig/<id>/ (default: rig.id)")
    if network:
        p.add_argument(
            "--mode", choices=("peer", "client"), help="Zenoh mode (default: zenoh.mode)"
        )
        p.add_argument(
            "--connect",
            action="append",
            default=[],
            metavar="ENDPOINT",
            help="extra endpoint to connect to (client mode: the router), e.g. tcp/10.0.0.5:7446",
        )
        p.add_argument("--port", type=int, help="peer-mode base port (default: zenoh.port)")


def overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """CLI flags as settings overrides (section -> key -> value)."""
    over: dict[str, dict[str, Any]] = {}
    if getattr(args, "rig_id", None):
        over.setdefault("rig", {})["id"] = args.rig_id
    if getattr(args, "mode", None):
        over.setdefault("zenoh", {})["mode"] = args.mode
    if getattr(args, "port", None):
        over.setdefault("zenoh", {})["port"] = args.port
    if getattr(args, "lockstep", None):
        over.setdefault("rig", {})["mode"] = "lockstep"
    if getattr(args, "realtime", None):
        over.setdefault("rig", {})["mode"] = "realtime"
    if getattr(args, "rate", None):
        over.setdefault("rig", {})["rate_hz"] = args.rate
    if getattr(args, "seed", None) is not None:
        over.setdefault("rig", {})["seed"] = args.seed
    return over


def settings_of(args: argparse.Namespace) -> Settings:
    return load_settings(args.config, **overrides(args))


def _scenario(args: argparse.Namespace) -> Any:
    if not getattr(args, "scenario", None):
        return None
    from vcmrig.scenario import load_scenario

    return load_scenario(args.scenario)


def _guard(fn: Handler) -> Handler:
    """Turn connection problems into a one-line error and exit code 1."""

    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except ConnectionError as exc:
            print(f"vcmrig {args.command}: {exc}", file=sys.stderr)
            return 1
        except FileNotFoundError as exc:
            raise ConfigError(str(exc)) from exc

    return run


# ----------------------------------------------------------------------------- processes
def _cmd_rig(args: argparse.Namespace) -> int:
    from vcmrig.runtime import rig

    return rig.main(
        settings_of(args),
        zenoh_mode=args.mode,
        connect=args.connect,
        scenario=_scenario(args),
        steps=args.steps,
        record=Path(args.record) if args.record else None,
    )


def _cmd_controller(args: argparse.Namespace) -> int:
    from vcmrig.runtime import controller

    return controller.main(
        settings_of(args),
        zenoh_mode=args.mode,
        connect=args.connect,
        scenario=_scenario(args),
        noop=args.noop,
    )


def _cmd_estimator(args: argparse.Namespace) -> int:
    from vcmrig.runtime import estimator

    return estimator.main(settings_of(args), zenoh_mode=args.mode, connect=args.connect)


def _cmd_router(args: argparse.Namespace) -> int:
    from vcmrig.runtime import router

    return router.main(settings_of(args), listen=args.listen)


def _cmd_tap(args: argparse.Namespace) -> int:
    from vcmrig.runtime import tap

    return tap.main(
        settings_of(args),
        keyexpr=args.keyexpr,
        out=Path(args.out) if args.out else None,
        count=args.count,
        duration=args.duration,
        quiet=args.quiet,
        zenoh_mode=args.mode,
        connect=tuple(args.connect),
    )


def up_roles(*, estimator: bool = True, api: bool = True, rerun: bool = True) -> list[str]:
    """The processes ``vcmrig up`` starts, in start order (docker-compose.yml runs each of them)."""
    roles = ["rig", "controller"]
    if estimator:
        roles.append("estimator")
    if api:
        roles.append("recorder")  # separate from the API: records every move losslessly
        roles.append("api")
    if rerun:
        roles.append("rerun-logger")  # optional live Rerun logging (vcmrig.rerun_logger)
    return roles


def _cmd_up(args: argparse.Namespace) -> int:
    from vcmrig.runtime import supervisor

    settings = settings_of(args)
    rigs = getattr(args, "rigs", None)
    if rigs is not None and rigs < 1:
        raise ConfigError(f"--rigs must be at least 1 (got {rigs})")
    if getattr(args, "router", None):
        settings = settings.model_copy(
            update={"zenoh": settings.zenoh.model_copy(update={"router": args.router})}
        )
    env = {"VCMRIG_ZENOH__MODE": "peer"}
    unset: list[str] = []
    if getattr(args, "secure", False) or settings.zenoh.auth.enabled:
        if rigs is None:
            raise ConfigError(
                "a secured stack (--secure, zenoh.auth.enabled) runs in client mode through a "
                "router: add --rigs N (--rigs 1 for one rig)"
            )
        from vcmrig.runtime import access

        folder = access.credentials_dir(settings)
        made = access.init_credentials(folder)  # keeps existing passwords
        print(f"[up] secured: credentials in {folder} (new: {', '.join(made) or 'none'})")
        settings = settings.model_copy(
            update={
                "zenoh": settings.zenoh.model_copy(
                    update={"auth": settings.zenoh.auth.model_copy(update={"enabled": True})}
                )
            }
        )
        # every child authenticates as its own role, from the one credentials directory
        env.update(
            {
                "VCMRIG_ZENOH__AUTH__ENABLED": "true",
                "VCMRIG_ZENOH__AUTH__CREDENTIALS_DIR": str(folder),
                "VCMRIG_ZENOH__AUTH__USER": "",
                "VCMRIG_ZENOH__AUTH__PASSWORD_FILE": "",
            }
        )
        unset.append(access.PASSWORD_ENV)
    for section, values in overrides(args).items():
        for key, value in values.items():
            env[f"VCMRIG_{section.upper()}__{key.upper()}"] = str(value)
    roles = up_roles(
        estimator=not args.no_estimator,
        api=bool(args.api or (args.api is None and supervisor.api_available())),
        rerun=bool(getattr(args, "rerun", False) or settings.rerun.enabled),
    )
    if rigs is not None:  # a fleet: router + N rig sets + one recorder and API, client mode
        extras = [r for r in roles if r not in ("rig", "controller", "estimator")]
        env.pop("VCMRIG_RIG__ID", None)  # each rig set gets its own id (fleet_ids)
        return supervisor.main(
            settings,
            config=args.config,
            env_overrides=env,
            specs=supervisor.fleet_plan(
                settings, rigs, estimator=not args.no_estimator, extras=extras
            ),
            restart=args.restart,
            unset_env=unset,
        )
    return supervisor.main(
        settings.model_copy(update={"zenoh": settings.zenoh.model_copy(update={"mode": "peer"})}),
        config=args.config,
        env_overrides=env,
        roles=roles,
        restart=args.restart,
    )


# ----------------------------------------------------------------------------- operator
def _client(args: argparse.Namespace, identity: str | None = None) -> Any:
    from vcmrig.runtime.ops import RigClient

    return RigClient.connect(
        settings_of(args),
        zenoh_mode=args.mode,
        connect=args.connect,
        timeout=args.timeout,
        identity=identity,
    )


def _print_reply(reply: Any, as_json: bool) -> int:
    if as_json:
        print(
            json.dumps({"ok": reply.ok, "op": reply.op, "reason": reply.reason, "data": reply.data})
        )
    elif reply.ok:
        print(f"{reply.op}: ok ({reply.reason})" if reply.reason else f"{reply.op}: ok")
    else:
        print(f"{reply.op}: refused: {reply.reason}", file=sys.stderr)
    return 0 if reply.ok else 1


def _fmt_metrics(data: dict[str, Any], system: str) -> str:
    from vcmrig.units import show

    parts = []
    for key, kind in (
        ("max_abs_error", "error"),
        ("rms_error_moving", "error"),
        ("settle_time", "time"),
        ("profile_duration", "time"),
        ("saturated_samples", ""),
        ("late_samples", ""),
    ):
        value = data.get(key)
        if isinstance(value, int | float):
            parts.append(f"{key}={show(value, kind, system)}" if kind else f"{key}={value}")
    return " ".join(parts)


def _cmd_move(args: argparse.Namespace) -> int:
    from vcmrig.runtime import messages as m
    from vcmrig.units import chosen, show

    system = chosen(args, settings_of(args).display.units)
    with _client(args) as client:
        if not args.no_wait:
            client.watch_events()
        reply = client.move(
            args.target,
            profile=args.profile,
            duration=args.duration,
            v_max=args.v_max,
            a_max=args.a_max,
            j_max=args.j_max,
        )
        if not reply.ok or args.no_wait:
            return _print_reply(reply, args.json)
        move_id = reply.data.get("move_id")
        if not args.json:
            print(f"move {move_id} {reply.reason} (target {show(args.target, 'length', system)})")
        ev = client.wait_move(
            str(move_id), timeout=args.wait_timeout, after_k=int(reply.data.get("k", -1))
        )
    if ev is None:
        print(f"move {move_id}: no end event within {args.wait_timeout:g} s", file=sys.stderr)
        return 1
    data = m.event_fields(ev)
    done = isinstance(ev, m.MoveDone)
    if args.json:
        print(json.dumps({"ok": done, "event": ev.kind, "data": data}))
    elif done:
        print(f"move {move_id} done: {ev.message}; {_fmt_metrics(data, system)}")
    else:
        print(f"move {move_id} ended by {ev.kind}: {ev.message}", file=sys.stderr)
    return 0 if isinstance(ev, m.MoveDone) and ev.settled else 1


def _cmd_ramp(args: argparse.Namespace) -> int:
    """Open-loop breakaway ramp; prints the command at the end and the distance moved."""
    from vcmrig.runtime import messages as m
    from vcmrig.units import chosen, show

    system = chosen(args, settings_of(args).display.units)
    direction = 1 if args.direction == "+" else -1
    with _client(args) as client:
        client.watch_events()
        reply = client.open_loop(
            direction, args.ramp_rate, args.u_max, args.travel, u_start=args.u_start
        )
        if not reply.ok:
            return _print_reply(reply, args.json)
        rid = str(reply.data.get("move_id"))
        wait = float(reply.data.get("duration") or 10.0) + 5.0
        ev = client.wait_move(rid, timeout=wait, after_k=int(reply.data.get("k", -1)))
    if not isinstance(ev, m.OpenloopDone):
        why = "no end event" if ev is None else f"{ev.kind}: {ev.message}"
        print(f"ramp {rid}: {why}", file=sys.stderr)
        return 1
    d = m.event_fields(ev)
    if args.json:
        print(json.dumps({"ok": bool(d.get("moved")), "event": ev.kind, "data": d}))
    else:
        moved = float(d.get("y_end", 0.0)) - float(d.get("y0", 0.0))
        print(
            f"ramp {rid}: {d.get('reason')}; u at the end {float(d.get('u_end', 0.0)):+.4f} V, "
            f"moved {show(moved, 'error', system)} in {d.get('samples')} samples (the onset fit "
            "is in POST /api/experiments/friction)"
        )
    return 0 if d.get("moved") else 1


def _simple(op: str) -> Handler:
    def run(args: argparse.Namespace) -> int:
        with _client(args) as client:
            if op == "status":
                reply = client.status(args.role)
                if reply.ok and not args.json:
                    print(json.dumps(reply.data, indent=2, default=str))
                    return 0
            else:
                reply = getattr(client, op)()
        return _print_reply(reply, args.json)

    return run


def _op_common(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--timeout", type=float, default=None, help="reply timeout [s]")
    p.add_argument("--json", action="store_true", help="print the reply as JSON")


def _cmd_alive(args: argparse.Namespace) -> int:
    """Exit 0 when every named role's liveliness token is visible (compose health checks)."""
    with _client(args) as client:
        seen = client.alive()
    missing = sorted(set(args.role) - seen)
    print(json.dumps({"alive": sorted(seen), "missing": missing}))
    return 1 if missing else 0


def _cmd_conformance(args: argparse.Namespace) -> int:
    """Check the running rig against the protocol (taking the controller's place)."""
    from vcmrig.runtime.conformance import Conformance, report

    settings = settings_of(args)
    with _client(args, identity="conformance") as client:  # in the controller's place
        checks = Conformance(client, settings, args.amplitude).run()
    if args.json:
        print(json.dumps([{"check": c.name, "ok": c.ok, "detail": c.detail} for c in checks]))
    else:
        print(report(checks))
    return 0 if checks and all(c.ok for c in checks) else 1


# ----------------------------------------------------------------------------- experiments
def _json_arg(text: str) -> dict[str, Any]:
    """``--request``: a JSON object, or ``@FILE`` holding one."""
    raw = Path(text[1:]).read_text() if text.startswith("@") else text
    try:
        value = json.loads(raw)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--request: not JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("--request wants a JSON object (the REST body)")
    return value


def _ab_move(text: str) -> dict[str, Any]:
    """``--move TARGET[:DURATION[:PROFILE]]`` of an A/B run."""
    parts = text.split(":")
    if not 1 <= len(parts) <= 3:
        raise argparse.ArgumentTypeError(f"--move wants target[:duration[:profile]], got {text!r}")
    try:
        out: dict[str, Any] = {"target": float(parts[0])}
        if len(parts) > 1 and parts[1]:
            out["duration"] = float(parts[1])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--move {text!r}: {exc}") from exc
    if len(parts) > 2:
        out["profile"] = parts[2]
    return out


#: experiment flag -> field of the REST body it sets (None: not given)
_EXPERIMENT_FIELDS: dict[str, tuple[str, ...]] = {
    "friction": ("velocities", "distance", "accel", "ramp_rate", "ramp_u_max"),
    "ab": ("compare", "estimator_a", "estimator_b", "repeats"),
    "frf": ("min_coherence",),
}
_EXCITATION_FIELDS = (
    "kind", "injection", "amplitude", "f_lo", "f_hi", "period_samples", "periods",
    "settle_periods", "lines",
)  # fmt: skip


def experiment_request(args: argparse.Namespace) -> dict[str, Any]:
    """The experiment's request from the command line: ``--request`` (the REST body of
    ``POST /api/experiments/<kind>`` or ``/api/sequences``) with the flags given on top,
    validated and completed by the same schema as the API's (one definition of a request)."""
    from pydantic import ValidationError

    from vcmrig.api import schemas

    kind = args.experiment
    body: dict[str, Any] = dict(args.request or {})
    for name in _EXPERIMENT_FIELDS.get(kind, ()):
        value = getattr(args, name, None)
        if value is not None:
            body[name] = value
    if kind == "friction":
        if args.no_breakaway:
            body["breakaway"] = False
        if args.keep_compensation:
            body["compensation_off"] = False
        model: Any = schemas.FrictionExperimentCreate
    elif kind == "ab":
        if args.moves:
            body["moves"] = args.moves
        if args.no_return:
            body["return_to_start"] = False
        model = schemas.ABExperimentCreate
    elif kind == "frf":
        exc = dict(body.get("excitation") or {})
        for name in _EXCITATION_FIELDS:
            value = getattr(args, name, None)
            if value is not None:
                exc[name] = value
        if args.exc_seed is not None:
            exc["seed"] = args.exc_seed
        body["excitation"] = exc
        if args.simulation:
            body["source"] = "simulation"
        if args.compensation:
            body["compensation"] = True
        model = schemas.FrfExperimentCreate
    else:
        from vcmrig.api.seqcli import ApiCallError, request_body

        if args.steps or args.scenario:
            try:
                body.update(request_body(args))
            except ApiCallError as exc:
                raise ConfigError(str(exc)) from exc
        elif args.repeats:
            body["repeats"] = args.repeats
        if args.limit:
            body["limits"] = dict(args.limit)
        model = schemas.SequenceCreate
    try:
        req: dict[str, Any] = model.model_validate(body).model_dump()
    except ValidationError as exc:
        why = "; ".join(
            f"{'.'.join(str(x) for x in e['loc']) or 'request'}: {e['msg']}" for e in exc.errors()
        )
        raise ConfigError(f"{kind} request: {why}") from exc
    if kind == "sequence":
        from vcmrig.experiments.sequence import plan_steps

        try:
            plan_steps(req)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
    return req


async def _run_experiment(stack: Any, kind: str, req: dict[str, Any]) -> dict[str, Any]:
    import asyncio
    import signal
    import time

    from vcmrig.experiments.ab import run_ab
    from vcmrig.experiments.frequency import run_frf
    from vcmrig.experiments.friction import run_friction
    from vcmrig.experiments.sequence import run_sequence

    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGINT, stack.cancel)  # Ctrl-C: cancel, clean up, abort
    try:
        if kind == "friction":
            return await run_friction(stack, req)
        if kind == "ab":
            return await run_ab(stack, req)
        if kind == "frf":
            return await run_frf(stack, req)
        return await run_sequence(stack, req, f"cli-{int(time.time())}")
    finally:
        loop.remove_signal_handler(signal.SIGINT)


def _experiment_summary(kind: str, result: dict[str, Any], system: str) -> str:
    """A few lines of the result (``--json`` prints all of it)."""
    from vcmrig.units import show

    lines: list[str] = []
    if kind == "friction":
        fit = result.get("fit") or {}
        lines.append(
            f"{len(result.get('points') or [])} sweep points; Coulomb "
            f"+ {fit.get('coulomb_pos')} N, - {fit.get('coulomb_neg')} N; "
            f"b {fit.get('b')} N s/m (r2 {fit.get('r2')})"
        )
        for side in ("pos", "neg"):
            b = (result.get("breakaway") or {}).get(side)
            if b:
                lines.append(f"breakaway {side}: {b.get('force', b.get('error'))}")
    elif kind == "ab":
        for name, var in (result.get("variants") or {}).items():
            mean = var.get("mean") or {}
            lines.append(
                f"{name}: {len(var.get('moves') or [])} moves, mean rms error "
                f"{show(mean.get('rms_error'), 'error', system)}, max error "
                f"{show(mean.get('max_error'), 'error', system)}"
            )
        lines.append(f"improvement A/B: {result.get('improvement')}")
    elif kind == "frf":
        pred, meas = result.get("predicted_metrics") or {}, result.get("measured_metrics") or {}
        for key in ("bandwidth_hz", "phase_margin_deg", "gain_margin_db"):
            lines.append(f"{key}: predicted {pred.get(key)}, measured {meas.get(key)}")
    else:
        from vcmrig.api.seqcli import format_statistics

        lines.append(f"{len(result.get('moves') or [])} moves")
        lines.append(format_statistics(result, system))
    return "\n".join(lines)


def _cmd_experiment(args: argparse.Namespace) -> int:
    """Run an experiment procedure (vcmrig.experiments) against the running stack over Zenoh,
    without the API; print the result (``--json``: all of it)."""
    import asyncio

    from vcmrig.experiments.stack import Cancelled, ExperimentError
    from vcmrig.experiments.zenoh_stack import ZenohStack
    from vcmrig.units import chosen

    kind = args.experiment
    settings = settings_of(args)
    req = experiment_request(args)

    def progress(step: str, fraction: float | None) -> None:
        if not args.json:
            head = "      " if fraction is None else f"{100 * fraction:5.1f}%"
            print(f"  {head} {step}", file=sys.stderr, flush=True)

    with _client(args) as client, ZenohStack(client, settings, on_report=progress) as stack:
        if not stack.wait_status(args.wait_status):
            print(
                f"vcmrig experiment {kind}: no controller/trace within {args.wait_status:g} s "
                "(is the controller running? `vcmrig up`)",
                file=sys.stderr,
            )
            return 1
        try:
            result = asyncio.run(_run_experiment(stack, kind, req))
        except Cancelled:
            client.abort()
            print(f"vcmrig experiment {kind}: cancelled (move aborted)", file=sys.stderr)
            return 130
        except ExperimentError as exc:
            if args.json:
                print(json.dumps({"kind": kind, "ok": False, "error": str(exc), "request": req}))
            print(f"vcmrig experiment {kind}: failed: {exc}", file=sys.stderr)
            return 1
    if args.out:
        Path(args.out).write_text(json.dumps({"kind": kind, "request": req, "result": result}))
    passed = result.get("passed") if kind == "sequence" else None
    if args.json:
        print(json.dumps({"kind": kind, "ok": passed is not False, "request": req,
                          "result": result}))  # fmt: skip
    else:
        print(f"{kind}: done")
        print(_experiment_summary(kind, result, chosen(args, settings.display.units)))
    return 1 if passed is False else 0


def _cmd_credentials(args: argparse.Namespace) -> int:
    """``vcmrig credentials init [DIR]`` / ``vcmrig credentials acl``: a secured deployment's
    passwords, the router's dictionary and access-control policy (passwords are never printed)."""
    from vcmrig.runtime import access
    from vcmrig.settings import DEFAULT_CONFIG_DIR

    if args.action == "acl":
        print(json.dumps(access.acl_config(), indent=2))
        return 0
    settings = settings_of(args)
    folder = Path(args.dir).expanduser().resolve() if args.dir else access.credentials_dir(settings)
    made = access.init_credentials(folder, rotate=args.rotate)
    dictionary = args.zenohd_dictionary or str(folder / access.DICTIONARY)
    zenohd = folder / access.ZENOHD_CONFIG
    base = DEFAULT_CONFIG_DIR / "zenoh" / "router-docker.json5"
    zenohd.write_text(access.zenohd_config(base, dictionary) + "\n")
    kept = [who for who in access.IDENTITIES if who not in made]
    print(f"credentials in {folder} (mode 0700, files 0600)")
    print(f"  new passwords: {', '.join(made) or '-'}; kept: {', '.join(kept) or '-'}")
    print(f"  router: {access.DICTIONARY} (user:password lines), {access.ZENOHD_CONFIG} "
          f"(eclipse/zenoh router; its dictionary at {dictionary})")  # fmt: skip
    print(f"  use: [zenoh.auth] enabled = true, credentials_dir = {str(folder)!r}")
    return 0


# ----------------------------------------------------------------------------- registration
def add_runtime_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    """Register the runtime sub-commands on ``vcmrig``'s sub-parser action."""
    p = sub.add_parser("rig", help="rig emulator process (owns the sample clock)")
    _common(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lockstep", action="store_true", help="advance only when each command arrives")
    g.add_argument("--realtime", action="store_true", help="own the clock (default)")
    p.add_argument("--rate", type=float, help="sample rate [Hz] (default: rig.rate_hz)")
    p.add_argument("--seed", type=int, help="noise seed (default: rig.seed)")
    p.add_argument("--scenario", help="scenario (name or path): overrides + plant schedule")
    p.add_argument("--steps", type=int, help="stop after this many samples")
    p.add_argument("--record", help="write every published sample (k,t,y,u,flags) to this CSV")
    p.set_defaults(func=_guard(_cmd_rig))

    p = sub.add_parser("controller", help="real-time controller process")
    _common(p)
    p.add_argument("--rate", type=float, help="sample rate [Hz] (must match the rig)")
    p.add_argument("--scenario", help="scenario: issue its moves at the planned samples")
    p.add_argument(
        "--noop",
        action="store_true",
        help="answer every sample with u = 0 and do nothing else (the bench's transport floor)",
    )
    p.set_defaults(func=_guard(_cmd_controller))

    p = sub.add_parser("estimator", help="on-line estimator process")
    _common(p)
    p.add_argument("--rate", type=float, help="sample rate [Hz] (must match the rig)")
    p.set_defaults(func=_guard(_cmd_estimator))

    p = sub.add_parser("up", help="start and supervise rig, controller, estimator on loopback")
    _common(p, network=False)
    p.add_argument("--port", type=int, help="peer-mode base port (default: zenoh.port)")
    p.add_argument("--lockstep", action="store_true", help="run the rig in lock-step mode")
    p.add_argument("--rate", type=float, help="sample rate [Hz]")
    p.add_argument("--no-estimator", action="store_true", help="do not start the estimator")
    p.add_argument("--api", action=argparse.BooleanOptionalAction, default=None,
                   help="start the API too (default: when installed)")  # fmt: skip
    p.add_argument("--restart", action="store_true", help="restart children that die")
    p.add_argument("--rerun", action="store_true",
                   help="also start the Rerun live logger (rerun.address)")  # fmt: skip
    p.add_argument("--rigs", type=int, metavar="N",
                   help="a fleet: a router and N rig sets (ids from --rig-id: rig1..rigN) in "
                   "client mode, one recorder and API for all")  # fmt: skip
    p.add_argument("--router", metavar="ENDPOINT",
                   help="with --rigs: the router's endpoint (default: zenoh.router)")  # fmt: skip
    p.add_argument("--secure", action="store_true",
                   help="with --rigs: user/password per process and the router's access control "
                   "(zenoh.auth; credentials created in zenoh.auth.credentials_dir)")  # fmt: skip
    p.set_defaults(func=_guard(_cmd_up))

    p = sub.add_parser("router", help="Zenoh router (zenoh-python, router mode)")
    _common(p, network=False)
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen endpoint (default: zenoh.router)")  # fmt: skip
    p.set_defaults(func=_guard(_cmd_router))

    p = sub.add_parser(
        "credentials", help="secured deployment: passwords per identity, router dictionary, ACL"
    )
    p.add_argument("action", choices=("init", "acl"),
                   help="init: write the credentials; acl: print the access control")  # fmt: skip
    p.add_argument("dir", nargs="?", help="directory (default: zenoh.auth.credentials_dir)")
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--rotate", action="store_true", help="new passwords for every identity")
    p.add_argument("--zenohd-dictionary", metavar="PATH",
                   help="the dictionary's path as zenohd sees it (zenohd.json5)")  # fmt: skip
    p.set_defaults(func=_guard(_cmd_credentials))

    p = sub.add_parser("tap", help="external logger: print or record decoded samples")
    _common(p)
    p.add_argument("keyexpr", nargs="?", help="key expression (default: vcmrig/<rig>/**)")
    p.add_argument("--out", help="write JSON Lines to this file instead of stdout")
    p.add_argument("--count", type=int, help="stop after this many samples")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--quiet", action="store_true", help="count only (summary at exit)")
    p.set_defaults(func=_guard(_cmd_tap))

    p = sub.add_parser("move", help="start a point-to-point move and report its metrics")
    _op_common(p)
    p.add_argument("--target", type=float, required=True, help="target position [m]")
    p.add_argument("--profile", choices=("cubic", "quintic", "trapezoid", "scurve"))
    p.add_argument("--duration", type=float, help="move time [s]")
    # the limits as everywhere (wire, REST API, profiles, scenarios): v_max -> --v-max
    p.add_argument("--v-max", type=float, help="velocity limit [m/s] (instead of --duration)")
    p.add_argument("--a-max", type=float, help="acceleration limit [m/s^2]")
    p.add_argument("--j-max", type=float, help="jerk limit [m/s^3] (scurve)")
    p.add_argument("--no-wait", action="store_true", help="return once the move is accepted")
    p.add_argument("--wait-timeout", type=float, default=30.0, help="wait for the end [s]")
    units.add_argument(p)
    p.set_defaults(func=_guard(_cmd_move))

    p = sub.add_parser(
        "ramp", help="open-loop command ramp from rest until the axis moves (breakaway test)"
    )
    _op_common(p)
    p.add_argument("--direction", choices=("+", "-"), default="+", help="ramp direction")
    # dest: not "rate", which the shared settings code reads as the rig's sample rate [Hz]
    p.add_argument("--rate", dest="ramp_rate", type=float, default=0.5, help="ramp rate [V/s]")
    p.add_argument("--u-max", type=float, default=1.0, help="largest command [V]")
    p.add_argument("--u-start", type=float, default=0.0, help="command at the start [V]")
    p.add_argument("--travel", type=float, default=30e-6, help="stop after moving this far [m]")
    units.add_argument(p)
    p.set_defaults(func=_guard(_cmd_ramp))

    for op, text in (
        ("abort", "stop the active move (decelerate) and clear the queue"),
        ("estop", "e-stop: rig output forced to zero and controller stopped, latched"),
        ("reset", "clear latched faults (rig watchdog/e-stop, controller faults)"),
    ):
        p = sub.add_parser(op, help=text)
        _op_common(p)
        p.set_defaults(func=_guard(_simple(op)))

    _add_experiment_commands(sub)

    p = sub.add_parser("alive", help="exit 0 if the roles' liveliness tokens are visible")
    _op_common(p)
    roles = ("rig", "controller", "estimator", "api", "recorder", "rerun-logger")
    p.add_argument("--role", action="append", required=True, choices=roles)
    p.set_defaults(func=_guard(_cmd_alive))

    p = sub.add_parser(
        "conformance",
        help="check a running rig (any backend) against the protocol; no controller may run",
    )
    _op_common(p)
    p.add_argument("--amplitude", type=float, default=0.02, help="test command amplitude [V]")
    p.set_defaults(func=_guard(_cmd_conformance))

    p = sub.add_parser("status", help="status of a runtime process (JSON)")
    _op_common(p)
    p.add_argument(
        "--role", default="controller", choices=("controller", "rig", "estimator", "recorder")
    )
    p.set_defaults(func=_guard(_simple("status")))


def _add_experiment_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    """``vcmrig experiment friction|ab|frf|sequence``: the API's experiments, run by this
    process over Zenoh (no API needed); requests as the REST bodies (``--request``)."""
    from vcmrig.api.seqcli import _limit, _step

    p = sub.add_parser(
        "experiment",
        help="run an experiment (friction, ab, frf, sequence) on the running stack over Zenoh",
    )
    kinds = p.add_subparsers(dest="experiment", metavar="KIND", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        _op_common(q)
        q.add_argument("--request", type=_json_arg, metavar="JSON|@FILE",
                       help="the REST body (POST /api/experiments/<kind>, /api/sequences); "
                       "flags given override its fields")  # fmt: skip
        q.add_argument("--out", help="also write {kind, request, result} as JSON to this file")
        q.add_argument(
            "--wait-status",
            type=float,
            default=10.0,
            help="wait this long for the controller's first trace block [s]",
        )
        units.add_argument(q)
        q.set_defaults(func=_guard(_cmd_experiment))

    q = kinds.add_parser("friction", help="breakaway ramps both ways + constant-velocity sweep")
    common(q)
    q.add_argument("--velocities", type=float, nargs="+", metavar="V", help="sweep speeds [m/s]")
    q.add_argument("--distance", type=float, help="travel of each sweep run [m]")
    q.add_argument("--accel", type=float, help="acceleration of the sweep runs [m/s^2]")
    q.add_argument("--no-breakaway", action="store_true", help="skip the open-loop ramps")
    q.add_argument("--keep-compensation", action="store_true",
                   help="leave the compensation on during the runs")  # fmt: skip
    # dests not "rate": the shared settings code reads args.rate as the rig's sample rate
    q.add_argument("--ramp-rate", dest="ramp_rate", type=float, help="breakaway ramp [V/s]")
    q.add_argument("--ramp-u-max", dest="ramp_u_max", type=float, help="largest ramp command [V]")

    q = kinds.add_parser("ab", help="the same moves twice: compensation, estimators, feedforward")
    common(q)
    q.add_argument(
        "--move",
        dest="moves",
        action="append",
        type=_ab_move,
        metavar="TARGET[:DURATION[:PROFILE]]",
        help="one move [m, s]; repeatable",
    )
    q.add_argument("--compare", choices=("compensation", "estimator", "feedforward"))
    q.add_argument("--estimator-a", dest="estimator_a")
    q.add_argument("--estimator-b", dest="estimator_b")
    q.add_argument("--repeats", type=int, help="run the moves this many times per variant")
    q.add_argument("--no-return", action="store_true", help="no move back to the start first")

    q = kinds.add_parser("frf", help="frequency response: one excitation move, Bode of P, S, T")
    common(q)
    q.add_argument("--simulation", action="store_true", help="on the in-process loop instead")
    q.add_argument("--kind", choices=("multisine", "sweep", "prbs"))
    q.add_argument("--injection", choices=("reference", "command"))
    q.add_argument("--amplitude", type=float, help="[m] (reference) or [V] (command)")
    q.add_argument("--f-lo", dest="f_lo", type=float, help="[Hz]")
    q.add_argument("--f-hi", dest="f_hi", type=float, help="[Hz]")
    q.add_argument("--period", dest="period_samples", type=int, help="samples per period")
    q.add_argument("--periods", type=int, help="measured periods")
    q.add_argument("--settle-periods", dest="settle_periods", type=int)
    q.add_argument("--lines", type=int, help="multisine lines (0 = every bin)")
    # dest not "seed": the shared settings code reads args.seed as the rig's noise seed
    q.add_argument("--seed", dest="exc_seed", type=int, help="seed of random phases")
    q.add_argument("--compensation", action="store_true", help="keep the feedforward on")
    q.add_argument("--min-coherence", dest="min_coherence", type=float)

    q = kinds.add_parser("sequence", help="a live move sequence / cycle test (one row per move)")
    common(q)
    q.add_argument("--scenario", help="a shipped scenario's name, or a scenario .toml file")
    q.add_argument("--step", dest="steps", action="append", type=_step,
                   help="one move: target[:duration[:dwell]] [m, s, s]; repeatable")  # fmt: skip
    q.add_argument("--repeats", type=int, help="repeat the steps N times")
    q.add_argument("--limit", action="append", type=_limit,
                   help="pass/fail limit METRIC=VALUE (rms_error, max_error, final_error, "
                   "overshoot [m], settling_time [s]); repeatable")  # fmt: skip
