"""``vcmrig`` command line.

Offline tools (``simulate``, ``identify``, ``paper``) live here; the distributed runtime
(``rig``, ``controller``, ``estimator``, ``up``, ``router``, ``tap``, ``move``, ``estop``,
``reset``)
and the operator service (``api``, ``recorder``, ``rerun-logger``) register their own sub-commands.

Exit codes: 0 success, 1 runtime failure, 2 bad input (arguments, config, CSV).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vcmrig import __version__, units
from vcmrig.settings import ConfigError, load_settings

EXIT_BAD_INPUT = 2


def _cmd_simulate(args: argparse.Namespace) -> int:
    from vcmrig.scenario import list_scenarios, load_scenario
    from vcmrig.simulate import run_scenario, write_outputs
    from vcmrig.units import chosen, factor, show, unit

    if args.list:
        for name in list_scenarios():
            print(f"{name:20s} {load_scenario(name).scenario.description}")
        return 0
    settings = load_settings(args.config)
    scenario = load_scenario(args.scenario)
    run = run_scenario(settings, scenario)
    out = Path(args.out)
    files = write_outputs(run, out, plots=not args.no_plots)
    summary = run.summary()
    summary["files"] = files
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    agg = summary["aggregate"]
    system = chosen(args, settings.display.units)
    length, error, time = (
        unit(kind, system, ascii_only=True) for kind in ("length", "error", "time")
    )
    fl, fe, ft = (factor(kind, system) for kind in ("length", "error", "time"))
    print(f"scenario {scenario.name}: {summary['samples']} samples at {summary['rate_hz']:g} Hz")
    print(
        f"{'move':>4} {'target ' + length:>10} {'rms ' + error:>9} {'max ' + error:>9} "
        f"{'settle ' + time:>10} {'final ' + error:>9}"
    )
    for m in summary["moves"]:
        st = m.get("settling_time")
        print(
            f"{m['index']:4d} {m['target'] * fl:10.4g} {m['rms_error'] * fe:9.4g} "
            f"{m['max_error'] * fe:9.4g} {'-' if st is None else f'{st * ft:10.4g}':>10} "
            f"{m['final_error'] * fe:9.4g}"
        )
    rms_mean = agg["rms_error_mean"]
    if rms_mean is not None:
        print(
            f"mean RMS tracking error {show(rms_mean, 'error', system)} over {agg['moves']} moves"
        )
    t = summary["truth"]
    for name, e in summary["estimates"].items():
        if e is None:
            continue
        print(
            f"estimator {name:12s} m={e['m']} kg ({e['m_error_pct']} %)  "
            f"b={e['b']} N s/m ({e['b_error_pct']} %)  [truth m={t['m']:.4g} b={t['b']:.4g}]"
        )
    for key, path in files.items():
        print(f"wrote {key}: {path}")
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from vcmrig.identify import identify_file

    settings = load_settings(args.config)
    res = identify_file(
        args.file,
        method=args.method,
        lam=args.lam,
        Ka=settings.plant.ka if args.ka is None else args.ka,
        Kf=settings.plant.kf if args.kf is None else args.kf,
        Kbemf=settings.plant.kbemf if args.kbemf is None else args.kbemf,
        columns=args.columns,
    )
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(
            f"{res['file']}: {res['samples']} samples, T = {res['T']:.6g} s, method {res['method']}"
        )
        print("theta: a1={a1} a2={a2} b1={b1} b2={b2}".format(**res))
        print("K = {K} m/(V s), Tm = {Tm} s, m = {m} kg, b = {b} N s/m".format(**res))
        sd = res.get("sigma") or {}
        print(
            "one sigma: K {K}, Tm {Tm}, m {m}, b {b}".format(
                **{k: sd.get(k) for k in ("K", "Tm", "m", "b")}
            )
        )
        if not res["valid"]:
            print(f"no physical parameters: {res['reason']}")
        for n in res["notes"]:
            print(f"note: {n}")
    return 0 if res["valid"] else 1


def _cmd_paper(args: argparse.Namespace) -> int:
    from vcmrig.paper import regenerate

    settings = load_settings(args.config)
    report = regenerate(settings, Path(args.out), quick=args.quick)
    print(report.table)
    for path in report.files:
        print(f"wrote {path}")
    return 0


def _cmd_frf(args: argparse.Namespace) -> int:
    from vcmrig.frf import plot_frf, run_frf_sim, spec_from_dict

    settings = load_settings(args.config)
    fields = {
        k: getattr(args, k)
        for k in ("kind", "injection", "amplitude", "f_lo", "f_hi", "periods", "lines", "seed")
        if getattr(args, k) is not None
    }
    if args.period is not None:
        fields["period_samples"] = args.period
    spec = spec_from_dict(fields, settings.rig.T)
    result = run_frf_sim(settings, spec, compensation=args.compensation)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = {} if args.no_plots else plot_frf(result, out)
    (out / "frf.json").write_text(json.dumps(result))
    files["json"] = str(out / "frf.json")
    if args.json:
        print(json.dumps({**result, "files": files}))
        return 0
    pred, meas, tr = result["predicted_metrics"], result["measured_metrics"], result["truth"]

    def fmt(x: float | None, unit: str) -> str:
        return "-" if x is None else f"{x:.2f} {unit}"

    print(
        f"FRF {spec.kind} ({spec.injection}) {spec.f_lo:g}-{spec.f_hi:g} Hz, "
        f"{spec.periods} periods of {spec.n_period} samples; model: {result['model']['source']}"
    )
    print(f"{'':22s} {'predicted':>12s} {'measured':>12s}")
    for key, unit, label in (
        ("bandwidth_hz", "Hz", "bandwidth (-3 dB)"),
        ("gain_crossover_hz", "Hz", "gain crossover"),
        ("phase_margin_deg", "deg", "phase margin"),
        ("gain_margin_db", "dB", "gain margin"),
    ):
        print(f"{label:22s} {fmt(pred[key], unit):>12s} {fmt(meas[key], unit):>12s}")
    if tr.get("max_error_db") is not None:
        print(
            f"plant vs true G(z) where coherence > {result['min_coherence']:g}: "
            f"{tr['max_error_db']:.2f} dB / {tr['max_error_deg']:.2f} deg "
            f"({tr['coherent_points']}/{tr['points']} points)"
        )
    for path in files.values():
        print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vcmrig",
        description="Voice coil manipulator test rig: RIVE identification, adaptive compensation.",
    )
    parser.add_argument("--version", action="version", version=f"vcmrig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("simulate", help="in-process closed loop (no Zenoh): metrics, CSV, plots")
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument(
        "--scenario", default="default", help="scenario name in config/scenarios or a path"
    )
    p.add_argument(
        "--out", default="out/simulate", help="output directory (CSV, PNG, summary.json)"
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    units.add_argument(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("identify", help="offline identification from a CSV with t,u,y[,r]")
    p.add_argument("file", help="CSV: t [s], u [V] applied over [t_k, t_k+1), y [m] at t_k, r [m]")
    p.add_argument(
        "--method",
        default="default",
        help="default (= clriv, offline closed-loop refined IV) | online (the on-line default) "
        "| rls | rive | any core preset",
    )
    p.add_argument(
        "--columns",
        default=None,
        help="column mapping NAME=COLUMN[,...] for t,u,y,r (e.g. u=cmd,y=pos); the API's export "
        "(state.u, state.y, status.r) is recognised without it",
    )
    p.add_argument("--lambda", dest="lam", type=float, default=None, help="forgetting factor (0,1]")
    p.add_argument("--ka", type=float, default=None, help="amplifier gain [A/V] (default: config)")
    p.add_argument("--kf", type=float, default=None, help="force constant [N/A] (default: config)")
    p.add_argument("--kbemf", type=float, default=None, help="back-emf constant [V s/m]")
    p.add_argument("--config", help="settings TOML (drive constants)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_identify)

    p = sub.add_parser("paper", help="regenerate the paper's results as figures and a table")
    p.add_argument("--out", default="out/paper", help="output directory")
    p.add_argument("--config", help="settings TOML")
    p.add_argument("--quick", action="store_true", help="fewer seeds (for tests)")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser(
        "frf", help="frequency response on the in-process loop: Bode of P, S, T; margins"
    )
    p.add_argument("--config", help="settings TOML")
    p.add_argument("--kind", choices=["multisine", "sweep", "prbs"], default=None)
    p.add_argument("--injection", choices=["reference", "command"], default=None)
    p.add_argument("--amplitude", type=float, default=None, help="[m] (reference) or [V]")
    p.add_argument("--f-lo", dest="f_lo", type=float, default=None, help="[Hz]")
    p.add_argument("--f-hi", dest="f_hi", type=float, default=None, help="[Hz]")
    p.add_argument("--period", type=int, default=None, help="samples per period")
    p.add_argument("--periods", type=int, default=None, help="measured periods")
    p.add_argument("--lines", type=int, default=None, help="multisine lines (0 = every bin)")
    p.add_argument("--seed", type=int, default=None, help="seed of random phases")
    p.add_argument("--compensation", action="store_true", help="keep the feedforward on")
    p.add_argument("--out", default="out/frf", help="output directory (frf.json, bode_*.png)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_frf)

    for hook in _extension_hooks():
        hook(sub)
    return parser


def _extension_hooks() -> list[Callable[[Any], None]]:
    hooks: list[Callable[[Any], None]] = []
    try:
        from vcmrig.runtime.cli import add_runtime_commands
    except ImportError as exc:  # the runtime package is optional at development time
        if "vcmrig.runtime" not in str(exc):
            raise
    else:
        hooks.append(add_runtime_commands)
    try:
        from vcmrig.api.cli import add_api_commands
    except ImportError as exc:
        if "vcmrig.api" not in str(exc):
            raise
    else:
        hooks.append(add_api_commands)
    from vcmrig.configuration.cli import add_config_commands

    hooks.append(add_config_commands)
    return hooks


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    from vcmrig.csvio import CsvFormatError

    try:
        return int(args.func(args))
    except (ConfigError, CsvFormatError) as exc:
        print(f"vcmrig {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as exc:
        print(f"vcmrig {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ConnectionError as exc:  # e.g. the router refused this process's credentials
        print(f"vcmrig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
