"""Fixtures of the fault-injection suite: one stack of separate real processes per module."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.faults.faultstack import FaultStack


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()  # type: ignore[attr-defined]
    if rep.when == "call" and rep.failed and "stack" in item.fixturenames:  # type: ignore[attr-defined]
        st = item.funcargs.get("stack")  # type: ignore[attr-defined]
        if st is not None:
            rep.sections.append(("process logs", st.dump()))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultStack]:
    s = FaultStack(tmp_path_factory.mktemp("faults"))
    try:
        s.start()
        yield s
    finally:
        s.stop()
