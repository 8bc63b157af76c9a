"""The parts of ``benchmarks/storage_bench.py``, one module a group of figures (run the
entry script, not these)."""
