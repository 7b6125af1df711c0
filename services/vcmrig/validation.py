"""Pydantic fields built from the ONE physical bounds table (:mod:`vcmrig.core.bounds`).

``settings.py``, ``scenario.py`` and ``api/schemas.py`` take their ``ge``/``le`` from here, so a
bound is written once for every layer.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from vcmrig.core.bounds import bound


def describe(key: str, description: str | None) -> str:
    b = bound(key)
    text = f"{description} " if description else f"{b.what.capitalize()} "
    return f"{text}(within {b.describe()})."


def bounded(key: str, default: Any = ..., description: str | None = None, **kw: Any) -> Any:
    """A pydantic ``Field`` with ``ge``/``le`` from bound ``key`` (``...``: required)."""
    b = bound(key)
    return Field(default, ge=b.lo, le=b.hi, description=describe(key, description), **kw)
