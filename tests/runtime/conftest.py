"""Fixtures for the runtime tests (helpers in rtstack.py): a per-test stack of real processes
whose logs are printed when the test fails."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from vcmrig.settings import Settings

from tests.runtime.rtstack import Stack


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()  # type: ignore[attr-defined]
    setattr(item, f"rep_{rep.when}", rep)


@pytest.fixture
def stack(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Stack]:
    st = Stack(tmp_path)
    try:
        yield st
    finally:
        st.close()
        rep = getattr(request.node, "rep_call", None)
        if rep is None or rep.failed:
            print("\n===== process logs =====\n" + st.dump())


@pytest.fixture
def client_of(stack: Stack) -> Iterator[Callable[..., Any]]:
    """Factory of RigClient sessions (closed at teardown)."""
    from vcmrig.runtime.ops import RigClient

    made: list[RigClient] = []

    def make(settings: Settings | None = None, **kw: Any) -> RigClient:
        c = RigClient.connect(settings or stack.settings(), **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()
