"""Benchmark suites, one module per subsystem (see groundstation.bench)."""
