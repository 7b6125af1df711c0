"""API and recorder tests (helpers in apistack.py)."""
