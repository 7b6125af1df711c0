"""Lossless move recorder: a Zenoh subscriber process writing every move sample to SQLite."""
