"""Benchmarks of the column fleet: the bare-Zenoh floor of the lockstep tick, the real
fleet's tick, the paper scenario end to end, the world step, and real time at scale.

Run ``python -m bench`` (``--quick`` for the smallest sizes); see docs/performance.md.
"""
