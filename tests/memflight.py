"""The in-memory flight harness, now :mod:`sitl_stub.inproc` (so bench/ can use it too).

Kept as a thin re-export so tests that ``from memflight import fly_in_memory`` are unchanged.
"""

from __future__ import annotations

from sitl_stub.inproc import HOME, MemFlight, Truth, fly_in_memory

__all__ = ["HOME", "MemFlight", "Truth", "fly_in_memory"]
