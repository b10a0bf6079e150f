"""Rerunnable performance benchmarks: ``python -m benchmarks.run [--quick]``."""
