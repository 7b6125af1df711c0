"""Operator service: FastAPI REST + WebSocket (``vcmrig api``); see docs/API.md."""
