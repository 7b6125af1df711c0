"""Distributed runtime: the rig, controller and estimator as Zenoh processes.

Every key expression is built in :mod:`vcmrig.runtime.keys`, every payload schema and the codec live
in :mod:`vcmrig.runtime.messages`; ``docs/PROTOCOL.md`` documents both for external tools.
"""
