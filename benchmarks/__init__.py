"""Reproducible performance measurements: python -m benchmarks [NAME ...] [--json]."""
