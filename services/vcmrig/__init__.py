"""vcmrig: a distributed test rig for high-performance voice coil manipulators."""

__version__ = "0.1.0"
