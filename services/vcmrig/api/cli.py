"""``vcmrig api``, ``vcmrig recorder`` and ``vcmrig rerun-logger`` sub-commands."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from vcmrig.settings import Settings, load_settings


def _settings(args: argparse.Namespace) -> Settings:
    return load_settings(args.config)


def _log(role: str) -> None:
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format=f"%(asctime)s {role} %(levelname)s %(message)s",
    )


def _cmd_api(args: argparse.Namespace) -> int:
    from vcmrig.api.auth import AuthConfigError
    from vcmrig.api.main import serve

    _log("api")
    settings = _settings(args)
    try:
        return serve(settings, host=args.host, port=args.port)
    except AuthConfigError as exc:
        print(f"vcmrig api: error: {exc}", file=sys.stderr)
        return 2


def _cmd_recorder(args: argparse.Namespace) -> int:
    from vcmrig.recorder.recorder import run_recorder

    _log("recorder")
    return run_recorder(_settings(args), db_path=args.db)


def _cmd_rerun_logger(args: argparse.Namespace) -> int:
    from vcmrig.rerun_logger import run_logger

    _log("rerun-logger")
    return run_logger(_settings(args), address=args.address, save=args.save)


def add_api_commands(sub: Any) -> None:
    """Register ``api``, ``recorder`` and ``rerun-logger`` on the ``vcmrig`` sub-parsers."""
    p = sub.add_parser("api", help="operator REST + WebSocket service (FastAPI, 127.0.0.1:8000)")
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--host", default=None, help="bind address (default api.host)")
    p.add_argument("--port", type=int, default=None, help="port (default api.port; 0 = any)")
    p.set_defaults(func=_cmd_api)

    p = sub.add_parser("recorder", help="lossless move recorder (Zenoh -> SQLite)")
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--db", default=None, help="SQLite file (default <recorder.data_dir>/db_file)")
    p.set_defaults(func=_cmd_recorder)

    p = sub.add_parser("rerun-logger", help="live logging to a Rerun viewer (loopback only)")
    p.add_argument("--config", help="settings TOML layered over config/vcmrig.toml")
    p.add_argument("--address", default=None, help="viewer gRPC address (default rerun.address)")
    p.add_argument("--save", default=None, help="also write the live stream to this .rrd")
    p.set_defaults(func=_cmd_rerun_logger)

    from vcmrig.api.seqcli import add_sequence_command

    add_sequence_command(sub)
