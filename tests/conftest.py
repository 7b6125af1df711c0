"""Keep the test process itself off the loop CPU that the stacks under test pin their rig and
controller to (the rig spins there; a busy pytest thread beside it would delay the loop)."""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    from vcmrig.runtime.timing import pin_all_threads, plan_cpus
    from vcmrig.settings import load_settings

    aux = plan_cpus(load_settings(environ={}).runtime, "aux")
    if aux and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, aux)
        pin_all_threads(aux)
