"""Display units: the one choice (SI or mm/ms) of the CLI's human output and of the dashboard.

Two systems: ``si`` (m, s, m/s, m/s², m/s³) and ``mm`` (positions in mm, tracking errors in µm,
durations and time constants in ms, velocities in mm/s, accelerations in mm/s², jerks in mm/s³).
The default is ``[display] units`` in config/vcmrig.toml (``si``); ``--units si|mm`` chooses per
command, the dashboard's toggle per browser. Only presentation changes: the API, every wire
message, the CSV exports and ``--json`` output stay SI. Quantities without a length or a
duration in them (V, kg, N, N s/m, m/(V s), Hz) are shown the same in both.

``web/src/js/units.js`` holds the same table for the dashboard; ``tests/test_web_js.py``
checks that the two agree.
"""

from __future__ import annotations

import argparse
import math
from typing import Final, Literal

System = Literal["si", "mm"]
SYSTEMS: Final[tuple[System, ...]] = ("si", "mm")

#: quantity kind -> system -> (unit label, factor from SI: shown = SI value * factor)
QUANTITIES: Final[dict[str, dict[str, tuple[str, float]]]] = {
    "length": {"si": ("m", 1.0), "mm": ("mm", 1e3)},
    "error": {"si": ("m", 1.0), "mm": ("µm", 1e6)},
    "time": {"si": ("s", 1.0), "mm": ("ms", 1e3)},
    "velocity": {"si": ("m/s", 1.0), "mm": ("mm/s", 1e3)},
    "acceleration": {"si": ("m/s²", 1.0), "mm": ("mm/s²", 1e3)},
    "jerk": {"si": ("m/s³", 1.0), "mm": ("mm/s³", 1e3)},
}

_ASCII: Final = str.maketrans({"µ": "u", "²": "^2", "³": "^3"})


def check_system(system: str) -> System:
    if system not in SYSTEMS:
        raise ValueError(f"units must be one of {', '.join(SYSTEMS)}, got {system!r}")
    return system


def unit(kind: str, system: str, *, ascii_only: bool = False) -> str:
    """The unit label of a quantity kind in a system (``ascii_only``: µ -> u, ² -> ^2)."""
    label = QUANTITIES[kind][check_system(system)][0]
    return label.translate(_ASCII) if ascii_only else label


def factor(kind: str, system: str) -> float:
    return QUANTITIES[kind][check_system(system)][1]


def show(value: float | None, kind: str, system: str, *, digits: int = 4) -> str:
    """``value`` [SI] as text in ``system`` with its unit, ``digits`` significant digits
    (ASCII unit labels: this is for terminals)."""
    label = unit(kind, system, ascii_only=True)
    if value is None or not math.isfinite(value):
        return f"- {label}"
    return f"{value * factor(kind, system):.{digits}g} {label}"


def add_argument(parser: argparse.ArgumentParser) -> None:
    """``--units si|mm`` on a command that prints positions, velocities or durations."""
    parser.add_argument(
        "--units",
        choices=SYSTEMS,
        default=None,
        help="units of the printed figures: si (m, s) or mm (mm, um errors, ms, mm/s); "
        "default: [display] units (si). --json output is always SI",
    )


def chosen(args: argparse.Namespace, default: str) -> System:
    """The ``--units`` choice, else ``default`` (``settings.display.units``)."""
    return check_system(getattr(args, "units", None) or default)


def table() -> dict[str, dict[str, dict[str, float | str]]]:
    """The table as JSON (``GET /api/display``)."""
    return {
        kind: {s: {"unit": label, "factor": f} for s, (label, f) in systems.items()}
        for kind, systems in QUANTITIES.items()
    }
