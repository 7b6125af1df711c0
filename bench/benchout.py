"""Output shared by the benchmarks that print a list of result rows."""

from __future__ import annotations

import json
import os
from typing import Any


def print_rows(rows: list[dict[str, Any]], title: str, *, as_json: bool = False) -> None:
    """The rows as JSON, or as a ``|``-separated table under ``title`` with CPUs and load."""
    if as_json:
        print(json.dumps(rows))
        return
    print(f"{title} ({os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f})")
    cols = list(rows[0])
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
