"""Rig backends other than the emulator (see :mod:`vcmrig.runtime.backend`)."""
