"""Pure numerical core of vcmrig.

Everything below this package depends on numpy only: no zenoh, no FastAPI, no clock, no files.
Time, randomness (``numpy.random.Generator``) and data are passed in by the caller.
"""
