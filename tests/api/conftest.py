"""Fixtures for the API tests (helpers in apistack.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.api.apistack import Stack


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("stack"))
    try:
        s.start()
        yield s
    finally:
        s.stop()
