"""Benchmark scripts: each measures one thing and writes its section of BENCHMARKS.md (benchmarks.report).

Run from the repository root with the repository on PYTHONPATH (``source`` the venv environment, or
``PYTHONPATH=$PWD``), e.g. ``python benchmarks/bench_control_cycle.py``. They import the library and its
test helpers (:mod:`projective_servo.testing`, :mod:`sim_bridge.testing`), never ``test/``.
"""
