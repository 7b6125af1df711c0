"""Rerun helpers shared by the live logger and the per-move ``.rrd`` export.

* analytics off: :func:`disable_rerun_analytics` is the equivalent of ``rerun analytics disable``
  (the SDK itself sends nothing; the viewer/CLI read ``$XDG_CONFIG_HOME/rerun/analytics.json``);
* the blueprint in code (tracking, error, command, parameters vs truth);
* columnar logging (``rr.send_columns`` + ``rr.Scalars.columns``) on the timelines ``k``
  (sample index) and ``t`` (rig time ``k*T`` as a duration).

``rerun`` is imported lazily: importing this module costs nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

APPLICATION_ID = "vcmrig"
TIMELINE_K = "k"
TIMELINE_T = "t"

PANELS = ("tracking", "error", "command", "parameters")
PANEL_TITLES = {
    "tracking": "Tracking: reference r and position y [m]",
    "error": "Error r - y [m]",
    "command": "Command u and its parts [V]",
    "parameters": "Parameters per estimator vs emulator truth",
}


def rerun_cli() -> str | None:
    """Path of the ``rerun`` CLI that ships with rerun-sdk (or on PATH)."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.exists():
            return str(candidate)
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"
    if beside.exists():
        return str(beside)
    return shutil.which("rerun")


def analytics_config_path(environ: Mapping[str, str] | None = None) -> Path:
    env = os.environ if environ is None else environ
    base = env.get("XDG_CONFIG_HOME") or str(Path(env.get("HOME", str(Path.home()))) / ".config")
    return Path(base) / "rerun" / "analytics.json"


def analytics_disabled(environ: Mapping[str, str] | None = None) -> bool:
    path = analytics_config_path(environ)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("analytics_enabled") is False


def disable_rerun_analytics(timeout: float = 20.0) -> bool:
    """Opt out of Rerun's usage analytics (``rerun analytics disable``) if not done already.

    Returns True when analytics are (now) disabled. Failure to run the CLI is not fatal.
    """
    if analytics_disabled():
        return True
    cli = rerun_cli()
    if cli is None:
        return False
    try:
        subprocess.run(
            [cli, "analytics", "disable"],
            check=True,
            capture_output=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return analytics_disabled()


def classify(entity: str) -> str | None:
    """Which blueprint panel an entity path belongs to (``None``: not shown by default)."""
    parts = [p for p in entity.strip("/").split("/") if p]
    if not parts:
        return None
    leaf = parts[-1]
    if any(p.startswith("params") or p == "truth" for p in parts[:-1]) or leaf.startswith("truth"):
        return "parameters"
    if leaf in {"error", "e"}:
        return "error"
    if leaf in {"y", "r", "position", "target", "reference"}:
        return "tracking"
    if leaf == "u" or leaf.startswith("u_"):
        return "command"
    return None


def make_blueprint(entities: Iterable[str]) -> rrb.Blueprint:
    """Four stacked time-series views: tracking, error, command, parameters vs truth."""
    import rerun.blueprint as rrb

    groups: dict[str, list[str]] = {p: [] for p in PANELS}
    for entity in entities:
        panel = classify(entity)
        if panel is not None:
            groups[panel].append(entity)
    views = [
        rrb.TimeSeriesView(
            origin="/",
            name=PANEL_TITLES[panel],
            contents=sorted(groups[panel]) or ["$origin/__none__"],
        )
        for panel in PANELS
    ]
    return rrb.Blueprint(
        rrb.Vertical(*views),
        rrb.TimePanel(timeline=TIMELINE_T),
        collapse_panels=True,
    )


def send_series(
    rec: rr.RecordingStream,
    entity: str,
    k: np.ndarray,
    values: np.ndarray,
    period: float,
) -> None:
    """One scalar series as a single column batch (``send_columns``), timelines ``k`` and ``t``."""
    import rerun as rr

    ks = np.asarray(k, dtype=np.int64)
    indexes = [rr.TimeColumn(TIMELINE_K, sequence=ks)]
    if period > 0:
        indexes.append(rr.TimeColumn(TIMELINE_T, duration=ks.astype(np.float64) * period))
    rec.send_columns(
        entity,
        indexes=indexes,
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
    )


def new_recording(recording_id: str) -> rr.RecordingStream:
    import rerun as rr

    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)


def write_rrd(
    path: str | Path,
    recording_id: str,
    series: Sequence[tuple[str, np.ndarray, np.ndarray]],
    period: float,
    properties: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``(entity, k, values)`` series to an ``.rrd`` file with the blueprint."""
    import rerun as rr

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = new_recording(recording_id)
    try:
        rec.save(str(out), default_blueprint=make_blueprint(e for e, _, _ in series))
        if properties:
            rec.log(
                "/move",
                rr.TextDocument(json.dumps(dict(properties), indent=2, default=str)),
                static=True,
            )
        for entity, k, values in series:
            if len(k):
                send_series(rec, entity, k, values, period)
        rec.flush()
    finally:
        rec.disconnect()
    return out


def rrd_stats(path: str | Path, timeout: float = 60.0) -> str:
    """``rerun rrd stats <path>`` output (raises ``CalledProcessError`` if unreadable)."""
    cli = rerun_cli()
    if cli is None:
        raise FileNotFoundError("the rerun CLI (shipped with rerun-sdk) was not found")
    disable_rerun_analytics()
    done = subprocess.run(
        [cli, "rrd", "stats", str(path)],
        check=True,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    return done.stdout
