"""Runtime tests: real ``python -m vcmrig`` processes over Zenoh on 127.0.0.1 (helpers in
rtstack.py)."""
