"""Throughput, diagnostic and maintenance scripts; each runs as ``python benchmarks/<name>.py`` (index: README.md here)."""
