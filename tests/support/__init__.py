"""Helpers shared by the suites: :mod:`tests.support.procs` (ports, waits, child processes)."""
