"""Dashboard tests in chromium through Playwright (helpers in browserkit.py)."""
