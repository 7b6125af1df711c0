"""Fault-injection tests (helpers in faultstack.py)."""
