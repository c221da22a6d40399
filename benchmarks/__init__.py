"""Throughput, diagnostic and experiment scripts; each runs as ``python benchmarks/<name>.py`` (see README.md)."""
