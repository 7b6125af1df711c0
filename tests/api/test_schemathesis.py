"""Schemathesis over the live OpenAPI schema (with the token): no request may cause a 5xx.

Its own stack, because fuzzed writes (e-stop, scenario changes, gains) change the rig.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import hypothesis
import pytest
import schemathesis
from apistack import TOKEN, Stack
from hypothesis import HealthCheck, Phase
from schemathesis.checks import not_a_server_error

pytestmark = pytest.mark.integration

MAX_EXAMPLES = 12


@pytest.fixture(scope="module")
def fuzz_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("fuzz"))
    try:
        s.start()
        yield s
    finally:
        s.stop()


def test_no_server_errors_anywhere(fuzz_stack: Stack, tmp_path: Path) -> None:
    schema = schemathesis.openapi.from_url(f"{fuzz_stack.url}/openapi.json")
    headers = {"Authorization": f"Bearer {TOKEN}"}
    failures: list[str] = []
    n_cases = 0
    statuses: dict[str, set[int]] = {}
    for result in schema.get_all_operations():
        op = result.ok()
        strategy = op.as_strategy()

        @hypothesis.settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            derandomize=True,
            database=None,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @hypothesis.given(case=strategy)
        def run(case: schemathesis.Case) -> None:
            nonlocal n_cases
            n_cases += 1
            response = case.call(base_url=fuzz_stack.url, headers=headers, timeout=20)
            statuses.setdefault(f"{case.method} {op.path}", set()).add(response.status_code)
            if response.status_code >= 500:
                failures.append(
                    f"{case.method} {case.formatted_path} -> {response.status_code}: "
                    f"{response.text[:300]} ({case.as_curl_command()})"
                )
            case.validate_response(response, checks=[not_a_server_error], headers=headers)

        try:
            run()
        except AssertionError as exc:
            failures.append(f"{op.label}: {exc}")
    assert n_cases > 50
    # the fuzzer got through validation and auth to real work, not only 4xx
    assert any(c < 300 for c in statuses.get("POST /api/moves", set())), statuses
    assert any(c < 300 for c in statuses.get("GET /api/profiles/{kind}/preview", set())), statuses
    assert not failures, "\n".join(failures[:10])
